"""A fleet step: the same Fossen model (:mod:`vjax.auv.fossen`, eq. 6 of the persistent-autonomy
chapter) for N vehicles at once, in structure-of-arrays layout and written out component by component.

``vmap`` of the matrix form builds 6 x 6 matrices per vehicle and lowers their products to batched
matrix-vector calls, each reading and writing the whole fleet: many kernels per step, memory-bound.
Here every quantity is a length-N array and every matrix product is expanded into scalar
multiply-adds with the (constant) parameters, skipping the entries that are exactly zero, so that
XLA fuses a whole step into a few elementwise kernels. Semi-implicit Euler with the exact thruster
lag (the integrator of :func:`vjax.auv.integrators.semi_implicit_euler_step`), no ocean current.
Results agree with the matrix form to rounding (tests/test_fleet.py).

Layout: ``eta (6, N)``, ``nu (6, N)``, ``thrust (5, N)``, ``command (5, N)``, ``health (5, N)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vjax.auv.fossen import restoring_components
from vjax.auv.params import VehicleParams, rigid_body_mass_matrix


def _matvec(matrix: np.ndarray, vector):
    """Expanded ``matrix @ vector`` for a concrete matrix and a list of arrays; zero entries skipped."""
    out = []
    for row in matrix:
        terms = [float(c) * v for c, v in zip(row, vector) if c != 0.0]
        out.append(sum(terms[1:], terms[0]) if terms else jnp.zeros_like(vector[0]))
    return out


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _coriolis_times_velocity(mass: np.ndarray, nu):
    """C(nu) nu for Fossen's skew-symmetric C of ``mass`` (eq. 3.46): [-a x nu2; -a x nu1 - b x nu2]."""
    m_nu = _matvec(mass, nu)
    a, b = m_nu[:3], m_nu[3:]
    top = [-x for x in _cross(a, nu[3:])]
    bottom = [-x - y for x, y in zip(_cross(a, nu[:3]), _cross(b, nu[3:]))]
    return top + bottom


def body_to_ned_components(trig, vector) -> list:
    """R_b^n ``vector`` component-wise (the rotation of :func:`vjax.auv.fossen.rotation_matrix`), with
    ``trig = (sin phi, cos phi, sin theta, cos theta, sin psi, cos psi)`` and ``vector`` 3 arrays."""
    sf, cf, st, ct, sp, cp = trig
    x, y, z = vector
    return [
        cp * ct * x + (-sp * cf + cp * st * sf) * y + (sp * sf + cp * cf * st) * z,
        sp * ct * x + (cp * cf + sf * st * sp) * y + (-cp * sf + st * sp * cf) * z,
        -st * x + ct * sf * y + ct * cf * z,
    ]


def fleet_constants(params: VehicleParams) -> tuple[VehicleParams, np.ndarray, np.ndarray]:
    """Concrete ``params`` as Python floats (weakly typed: they take the state's dtype, and a Pallas
    kernel can close over them), M_RB and (M_RB + M_A)^-1 as NumPy arrays."""
    arrays = jax.tree.map(lambda x: np.asarray(x, dtype=float), params)
    with jax.ensure_compile_time_eval():
        m_rb = np.asarray(rigid_body_mass_matrix(jax.tree.map(jnp.asarray, params)), dtype=float)
    constants = jax.tree.map(lambda x: x.tolist(), arrays)
    return constants, m_rb, np.linalg.inv(m_rb + arrays.added_mass)


def make_component_step(params: VehicleParams, dt: float):
    """Return ``step(eta, nu, thrust, command, health) -> (eta, nu, thrust)`` over *lists* of arrays
    (6, 6, 5, 5 and 5 components, each of one common shape, e.g. ``(N,)``): the form that both the
    XLA fleet step and the Pallas kernels of :mod:`vjax.auv.fused` run. ``health`` entries may be floats.

    ``params`` must be concrete (its numbers are compiled in as constants)."""
    p, m_rb, inverse = fleet_constants(params)
    m_a = np.asarray(p.added_mass)
    configuration = np.asarray(p.configuration)
    tau = p.thruster_time_constant_s
    blend = float(1.0 - np.exp(-dt / tau)) if tau > 0 else 1.0

    def step(eta, nu, thrust, command, health):
        e, v, f = list(eta), list(nu), list(thrust)
        restoring = restoring_components(p, e[3], e[4])
        sf, cf, st, ct = jnp.sin(e[3]), jnp.cos(e[3]), jnp.sin(e[4]), jnp.cos(e[4])
        force = _matvec(configuration, f)
        c_rb = _coriolis_times_velocity(m_rb, v)
        c_a = _coriolis_times_velocity(m_a, v)
        total = [force[i] - c_rb[i] - c_a[i] - (p.linear_damping[i] + p.quadratic_damping[i] * jnp.abs(v[i])) * v[i]
                 - restoring[i] for i in range(6)]
        acceleration = _matvec(inverse, total)
        v = [v[i] + dt * acceleration[i] for i in range(6)]
        tt = st / ct
        linear = body_to_ned_components((sf, cf, st, ct, jnp.sin(e[5]), jnp.cos(e[5])), v[:3])
        angular = [v[3] + sf * tt * v[4] + cf * tt * v[5], cf * v[4] - sf * v[5], (sf * v[4] + cf * v[5]) / ct]
        e = [e[i] + dt * d for i, d in enumerate(linear + angular)]
        delivered = [health[i] * jnp.clip(command[i], p.thrust_min_n[i], p.thrust_max_n[i]) for i in range(5)]
        f = [f[i] + blend * (delivered[i] - f[i]) for i in range(5)]
        return e, v, f

    return step


def make_fleet_step(params: VehicleParams, dt: float):
    """Return ``step(eta, nu, thrust, command, health) -> (eta, nu, thrust)`` for the fleet in the
    ``(6, N)`` / ``(5, N)`` layout. ``params`` must be concrete."""
    component_step = make_component_step(params, dt)

    def step(eta, nu, thrust, command, health):
        e, v, f = component_step(list(eta), list(nu), list(thrust), list(command), list(health))
        return jnp.stack(e), jnp.stack(v), jnp.stack(f)

    return step


def simulate_fleet(params: VehicleParams, eta, nu, thrust, command, health, dt: float, num_steps: int,
                   unroll: int = 1):
    """``num_steps`` fleet steps under constant commands in one ``lax.scan``; returns the final state."""
    step = make_fleet_step(params, dt)

    def body(carry, _):
        return step(*carry, command, health), None

    (eta, nu, thrust), _ = jax.lax.scan(body, (eta, nu, thrust), None, length=num_steps, unroll=unroll)
    return eta, nu, thrust
