"""Fossen's 6-DoF model of a marine craft (Kormushev et al., "Robot Learning for Persistent Autonomy"
§4, eq. 6; Fossen 2011, "Handbook of Marine Craft Hydrodynamics and Motion Control", ch. 2-7):

    eta' = J(eta) nu,
    M_RB nu' + M_A nu_r' + C_RB(nu) nu + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = B tau,

with eta = [x y z phi theta psi] (NED, Euler angles ZYX), nu = [u v w p q r] (body), nu_r = nu - nu_c
the velocity relative to an ocean current that is constant in NED (Fossen 2011, §10.3, eq. 10.1-10.3
and ch. 6): nu_c = [R^T v_c; 0], so nu_c' = [-S(omega) R^T v_c; 0] with omega = nu[3:] (the current
turns in the body frame when the vehicle turns) and nu_r' = nu' - nu_c'. Solved for nu',

    (M_RB + M_A) nu' = B tau - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g(eta) + M_A nu_c',

so a neutrally buoyant vehicle at rest relative to the water drifts exactly with the current even
while it turns (tests/test_physics.py). Coriolis
matrices are Fossen's skew-symmetric parametrisation of a symmetric mass matrix (Theorem 3.2,
eq. 3.46), so nu^T C(nu) nu = 0; damping is linear plus quadratic (diagonal); g is the hydrostatic
restoring vector of weight, buoyancy and their centres (eq. 4.6).
"""

from __future__ import annotations

import jax.numpy as jnp

from vjax.auv.params import VehicleParams, rigid_body_mass_matrix, skew
from vjax.numerics import matmul


def rotation_matrix(phi, theta, psi):
    """R_b^n = Rz(psi) Ry(theta) Rx(phi), ``(3, 3)``."""
    cf, sf, ct, st, cp, sp = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta), jnp.cos(psi), jnp.sin(psi)
    return jnp.array([
        [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
        [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
        [-st, ct * sf, ct * cf],
    ])


def euler_rate_matrix(phi, theta):
    """T(Theta): Euler-angle rates from body angular velocity (singular at theta = +-pi/2)."""
    cf, sf, ct, tt = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.tan(theta)
    return jnp.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def kinematics_matrix(eta):
    """J(eta) ``(6, 6)`` = blockdiag(R, T)."""
    r = rotation_matrix(eta[3], eta[4], eta[5])
    t = euler_rate_matrix(eta[3], eta[4])
    zero = jnp.zeros((3, 3), eta.dtype)
    return jnp.block([[r, zero], [zero, t]])


def coriolis_matrix(mass, nu):
    """C(nu) for a symmetric mass matrix ``(6, 6)`` in skew-symmetric form (Fossen 2011, eq. 3.46)."""
    a = matmul(mass[:3, :3], nu[:3]) + matmul(mass[:3, 3:], nu[3:])
    b = matmul(mass[3:, :3], nu[:3]) + matmul(mass[3:, 3:], nu[3:])
    zero = jnp.zeros((3, 3), nu.dtype)
    return jnp.block([[zero, -skew(a)], [-skew(a), -skew(b)]])


def damping_matrix(params: VehicleParams, nu_r):
    """D(nu_r) = diag(linear) + diag(quadratic * |nu_r|)."""
    return jnp.diag(params.linear_damping + params.quadratic_damping * jnp.abs(nu_r))


def restoring_components(params: VehicleParams, phi, theta) -> list:
    """The six components of g(eta) (Fossen 2011, eq. 4.6) for roll ``phi`` and pitch ``theta`` of any
    common shape: weight W at the centre of gravity, buoyancy B at the centre of buoyancy."""
    w, b = params.weight_n, params.buoyancy_n
    xg, yg, zg = params.cog_m
    xb, yb, zb = params.cob_m
    sf, cf, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta)
    return [
        (w - b) * st,
        -(w - b) * ct * sf,
        -(w - b) * ct * cf,
        -(yg * w - yb * b) * ct * cf + (zg * w - zb * b) * ct * sf,
        (zg * w - zb * b) * st + (xg * w - xb * b) * ct * cf,
        -(xg * w - xb * b) * ct * sf - (yg * w - yb * b) * st,
    ]


def restoring_forces(params: VehicleParams, eta):
    """g(eta) ``(6, ...)`` for ``eta (6, ...)``."""
    return jnp.stack(restoring_components(params, eta[3], eta[4]))


def body_acceleration(params: VehicleParams, eta, nu, force, current_ned=None, mass_inverse=None,
                      restoring: bool = True):
    """nu' ``(6,)`` from eq. 6 in Fossen's relative-motion form (module docstring) given the generalised
    force ``force = B tau`` ``(6,)`` [N, N m], the pose ``eta (6,)`` and the body velocity ``nu (6,)``.

    Args:
      current_ned: optional ``(3,)`` ocean current, constant in NED [m/s]; None or zeros: still water.
      mass_inverse: optional precomputed (M_RB + M_A)^-1 (rollouts compute it once).
      restoring: include g(eta) (off for the free-body checks).
    """
    m_rb = rigid_body_mass_matrix(params)
    if mass_inverse is None:
        mass_inverse = jnp.linalg.inv(m_rb + params.added_mass)
    if current_ned is None:
        nu_r = nu
        current_term = 0.0
    else:
        r = rotation_matrix(eta[3], eta[4], eta[5])
        current_body = matmul(r.T, jnp.asarray(current_ned, nu.dtype))  # R^T v_c
        zero = jnp.zeros(3, nu.dtype)
        nu_r = nu - jnp.concatenate([current_body, zero])
        nu_c_dot = jnp.concatenate([-jnp.cross(nu[3:], current_body), zero])  # -S(omega) R^T v_c
        current_term = matmul(params.added_mass, nu_c_dot)  # M_A nu_c' moved to the right-hand side
    total = (force - matmul(coriolis_matrix(m_rb, nu), nu) - matmul(coriolis_matrix(params.added_mass, nu_r), nu_r)
             - matmul(damping_matrix(params, nu_r), nu_r) + current_term)
    if restoring:
        total = total - restoring_forces(params, eta)
    return matmul(mass_inverse, total)


def kinetic_energy(params: VehicleParams, nu):
    """1/2 nu^T (M_RB + M_A) nu [J]."""
    return 0.5 * matmul(nu, matmul(rigid_body_mass_matrix(params) + params.added_mass, nu))


def mass_inverse(params: VehicleParams):
    """(M_RB + M_A)^-1 ``(6, 6)``."""
    return jnp.linalg.inv(rigid_body_mass_matrix(params) + params.added_mass)

