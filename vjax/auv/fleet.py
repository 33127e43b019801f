"""A fleet step: the same Fossen model (:mod:`vjax.auv.fossen`, eq. 6 of the persistent-autonomy
chapter) for N vehicles at once, in structure-of-arrays layout and written out component by component.

``vmap`` of the matrix form builds 6 x 6 matrices per vehicle and lowers their products to batched
matrix-vector calls, each reading and writing the whole fleet: many kernels per step, memory-bound.
Here every quantity is a length-N array and every matrix product is expanded into scalar
multiply-adds with the (constant) parameters, skipping the entries that are exactly zero, so that
XLA fuses a whole step into a few elementwise kernels. Semi-implicit Euler with the exact thruster
lag and health scaling the lagged thrust (the integrator of
:func:`vjax.auv.integrators.semi_implicit_euler_step`), or classical RK4 of the whole state
(:func:`vjax.auv.integrators.rk4_step`), and an optional ocean current constant in NED,
entered as in :func:`vjax.auv.fossen.body_acceleration` (Fossen 2011 §10.3: C_A, D on nu_r = nu - nu_c,
plus M_A nu_c' with nu_c' = [-omega x R^T v_c; 0]). Results agree with the matrix form to rounding,
with and without current (tests/test_fleet.py, tests/test_physics.py).

Layout: ``eta (6, N)``, ``nu (6, N)``, ``thrust (5, N)``, ``command (5, N)``, ``health (5, N)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vjax.auv.fossen import restoring_components
from vjax.auv.params import INTEGRATORS, VehicleParams, rigid_body_mass_matrix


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


def ned_to_body_components(trig, vector) -> list:
    """R_b^n^T ``vector`` component-wise (NED to body), same ``trig`` as :func:`body_to_ned_components`."""
    sf, cf, st, ct, sp, cp = trig
    x, y, z = vector
    return [
        cp * ct * x + sp * ct * y - st * z,
        (-sp * cf + cp * st * sf) * x + (cp * cf + sf * st * sp) * y + ct * sf * z,
        (sp * sf + cp * cf * st) * x + (-cp * sf + st * sp * cf) * y + ct * cf * z,
    ]


def concrete_current(current_ned) -> tuple[float, float, float] | None:
    """A concrete ocean current ``(3,)`` [m/s] in NED as three floats, or None for still water (None or
    all zeros); raises ``TypeError`` for a traced value and ``ValueError`` for a wrong shape or NaN."""
    if current_ned is None:
        return None
    try:
        value = np.asarray(current_ned, dtype=float)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError) as error:
        raise TypeError("current_ned must be concrete (3 numbers, compiled in as constants) for the fleet "
                        "step, got a traced value; use the matrix form (vjax.auv.integrators) for a traced "
                        "current") from error
    if value.shape != (3,) or not np.all(np.isfinite(value)):
        raise ValueError(f"current_ned must be 3 finite numbers (north, east, down) [m/s], got {current_ned!r}")
    return None if not np.any(value) else tuple(float(x) for x in value)


def fleet_constants(params: VehicleParams) -> tuple[VehicleParams, np.ndarray, np.ndarray]:
    """Concrete ``params`` as Python floats (weakly typed: they take the state's dtype, and a Pallas
    kernel can close over them), M_RB and (M_RB + M_A)^-1 as NumPy arrays."""
    arrays = jax.tree.map(lambda x: np.asarray(x, dtype=float), params)
    with jax.ensure_compile_time_eval():
        m_rb = np.asarray(rigid_body_mass_matrix(jax.tree.map(jnp.asarray, params)), dtype=float)
    constants = jax.tree.map(lambda x: x.tolist(), arrays)
    return constants, m_rb, np.linalg.inv(m_rb + arrays.added_mass)


def make_component_step(params: VehicleParams, dt: float, current_ned=None, integrator: str = "semi_implicit_euler"):
    """Return ``step(eta, nu, thrust, command, health) -> (eta, nu, thrust)`` over *lists* of arrays
    (6, 6, 5, 5 and 5 components, each of one common shape, e.g. ``(N,)``): the form that both the
    XLA fleet step and the Pallas kernels of :mod:`vjax.auv.fused` run. ``health`` entries may be floats;
    they are the health of this step (a failure can start at any step) and scale the lagged thrust.

    ``params`` and ``current_ned`` (optional ``(3,)`` ocean current constant in NED [m/s]; None: still
    water) must be concrete (their numbers are compiled in as constants). ``integrator``:
    ``"semi_implicit_euler"`` (velocity first, then the pose with the new velocity, the lag exact: the
    step of :func:`vjax.auv.integrators.semi_implicit_euler_step`) or ``"rk4"`` (classical RK4 of the
    whole 17-component state with the command held, the lag integrated by RK4 as well: the step of
    :func:`vjax.auv.integrators.rk4_step`; four evaluations of the dynamics)."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    current = concrete_current(current_ned)
    p, m_rb, inverse = fleet_constants(params)
    m_a = np.asarray(p.added_mass)
    configuration = np.asarray(p.configuration)
    tau = p.thruster_time_constant_s
    blend = float(1.0 - np.exp(-dt / tau)) if tau > 0 else 1.0

    def angles(e):
        return (jnp.sin(e[3]), jnp.cos(e[3]), jnp.sin(e[4]), jnp.cos(e[4]), jnp.sin(e[5]), jnp.cos(e[5]))

    def acceleration(e, v, f, health, trig):
        """nu' (6 components), Fossen's eq. 6 with the current (the matrix form's body_acceleration)."""
        restoring = restoring_components(p, e[3], e[4])
        force = _matvec(configuration, [health[i] * f[i] for i in range(5)])  # B (health * lagged thrust)
        c_rb = _coriolis_times_velocity(m_rb, v)
        relative = v
        if current is not None:
            current_body = ned_to_body_components(trig, current)  # R^T v_c
            relative = [v[i] - current_body[i] for i in range(3)] + v[3:]  # nu_r
        c_a = _coriolis_times_velocity(m_a, relative)
        total = [force[i] - c_rb[i] - c_a[i]
                 - (p.linear_damping[i] + p.quadratic_damping[i] * jnp.abs(relative[i])) * relative[i]
                 - restoring[i] for i in range(6)]
        if current is not None:  # + M_A nu_c', nu_c' = [-omega x R^T v_c; 0]
            current_term = _matvec(m_a[:, :3], [-x for x in _cross(v[3:], current_body)])
            total = [t + c if np.any(m_a[i, :3]) else t for i, (t, c) in enumerate(zip(total, current_term))]
        return _matvec(inverse, total)

    def pose_rate(trig, v):
        """eta' = J(eta) nu (6 components), J from ``trig`` of eta."""
        sf, cf, st, ct = trig[:4]
        tt = st / ct
        linear = body_to_ned_components(trig, v[:3])
        return linear + [v[3] + sf * tt * v[4] + cf * tt * v[5], cf * v[4] - sf * v[5], (sf * v[4] + cf * v[5]) / ct]

    def euler(eta, nu, thrust, command, health):
        e, v, f = list(eta), list(nu), list(thrust)
        trig = angles(e)
        a = acceleration(e, v, f, health, trig)
        v = [v[i] + dt * a[i] for i in range(6)]
        e = [e[i] + dt * d for i, d in enumerate(pose_rate(trig, v))]
        target = [jnp.clip(command[i], p.thrust_min_n[i], p.thrust_max_n[i]) for i in range(5)]
        f = [f[i] + blend * (target[i] - f[i]) for i in range(5)]
        return e, v, f

    def rk4(eta, nu, thrust, command, health):
        target = [jnp.clip(command[i], p.thrust_min_n[i], p.thrust_max_n[i]) for i in range(5)]
        lag = max(tau, 1e-6)

        def rate(s):
            e, v, f = s[:6], s[6:12], s[12:]
            trig = angles(e)
            return pose_rate(trig, v) + acceleration(e, v, f, health, trig) + [(t - x) / lag for t, x in
                                                                                zip(target, f)]

        s = list(eta) + list(nu) + list(thrust)
        k1 = rate(s)
        k2 = rate([x + (dt / 2) * k for x, k in zip(s, k1)])
        k3 = rate([x + (dt / 2) * k for x, k in zip(s, k2)])
        k4 = rate([x + dt * k for x, k in zip(s, k3)])
        new = [x + dt / 6 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip(s, k1, k2, k3, k4)]
        return new[:6], new[6:12], new[12:]

    return euler if integrator == "semi_implicit_euler" else rk4


def make_fleet_step(params: VehicleParams, dt: float, current_ned=None, integrator: str = "semi_implicit_euler"):
    """Return ``step(eta, nu, thrust, command, health) -> (eta, nu, thrust)`` for the fleet in the
    ``(6, N)`` / ``(5, N)`` layout. ``params`` and ``current_ned`` (optional ``(3,)`` [m/s]) must be concrete;
    ``integrator`` as :func:`make_component_step`."""
    component_step = make_component_step(params, dt, current_ned, integrator)

    def step(eta, nu, thrust, command, health):
        e, v, f = component_step(list(eta), list(nu), list(thrust), list(command), list(health))
        return jnp.stack(e), jnp.stack(v), jnp.stack(f)

    return step


def simulate_fleet(params: VehicleParams, eta, nu, thrust, command, health, dt: float, num_steps: int,
                   unroll: int = 1, current_ned=None, integrator: str = "semi_implicit_euler"):
    """``num_steps`` fleet steps under constant commands and health in one ``lax.scan``, in an optional
    concrete ocean current ``current_ned (3,)`` [m/s] constant in NED; returns the final state."""
    step = make_fleet_step(params, dt, current_ned, integrator)

    def body(carry, _):
        return step(*carry, command, health), None

    (eta, nu, thrust), _ = jax.lax.scan(body, (eta, nu, thrust), None, length=num_steps, unroll=unroll)
    return eta, nu, thrust
