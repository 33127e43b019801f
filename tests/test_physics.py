"""Physics of issue 10: the ocean current in Fossen's relative-motion form, a thruster that breaks
mid-run (health scales the lagged thrust), the yaw wrap of the state-dependent policy, the restoring
moments (small-angle roll and pitch periods) and the convergence order of semi-implicit Euler.

Oracles: analytic results, the NumPy Fossen model of benchmarks/numpy_baselines.py (written from
Fossen 2011, solved for nu_r' rather than nu'), finite differences, and the component (fleet) form."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.numpy_baselines import fossen_derivative_numpy, fossen_step_numpy, numpy_vehicle_params
from vjax.auv import fossen, integrators, thrusters
from vjax.auv.fleet import make_fleet_step, simulate_fleet
from vjax.auv.params import GRAVITY, cola2_params, geometric_added_mass_params
from vjax.policy.fourier import FourierPolicy, features, policy_output, policy_output_components

pytestmark = pytest.mark.usefixtures("x64")
F64 = jnp.float64
MAKERS = [cola2_params, geometric_added_mass_params]
CURRENT = 0.59  # [m/s], the magnitude of the check


@functools.partial(jax.jit, static_argnames=("config",))
def _rollout(params, state, command, health, current, config):
    """Constant command and health; params and current traced, so one compilation per config."""
    states, _ = integrators.simulate(params, state, integrators.constant_command(command), None, health, config,
                                     current_ned=current)
    return states


def rollout(params, eta0, nu0, dt, steps, method="rk4", command=None, health=None, current=None):
    config = integrators.SimulationConfig(dt=dt, num_steps=steps, integrator=method)
    command = jnp.zeros(5, F64) if command is None else jnp.asarray(command, F64)
    health = jnp.ones(5, F64) if health is None else jnp.asarray(health, F64)
    current = jnp.zeros(3, F64) if current is None else jnp.asarray(current, F64)
    return _rollout(params, integrators.initial_state(eta0, nu0, F64), command, health, current, config)


def neutral(params):
    """Weight = buoyancy, centre of buoyancy at the centre of gravity: g(eta) = 0."""
    return params.replace(buoyancy_n=params.weight_n, cob_m=jnp.zeros(3, F64))


def random_current(rng):
    c = rng.normal(size=3)
    return CURRENT * c / np.linalg.norm(c)


# --- ocean current ----------------------------------------------------------------------------------


@pytest.mark.parametrize("make", MAKERS)
@pytest.mark.parametrize("yaw_damping", [True, False])
def test_neutral_vehicle_at_rest_in_the_water_drifts_with_the_current_while_it_turns(make, yaw_damping):
    """nu_r = [0, 0, 0, 0, 0, 0.5] initially: no hydrodynamic force acts on the relative translation,
    so the vehicle moves with the water, p(t) = p0 + v_c t, whatever it turns (Fossen 2011, §10.3).
    The old form (M_A nu' instead of M_A nu_r') left the current's path by 0.7 m in 30 s."""
    params = neutral(make(F64))
    if not yaw_damping:  # keep turning at 0.5 rad/s for the whole 30 s (15 rad)
        params = params.replace(linear_damping=params.linear_damping.at[3:].set(0.0),
                                quadratic_damping=params.quadratic_damping.at[3:].set(0.0))
    current = jnp.array([0.59 * np.cos(0.7), 0.59 * np.sin(0.7), 0.05], F64)
    eta0 = jnp.array([1.0, -2.0, 3.0, 0.0, 0.0, 0.3], F64)
    nu0 = jnp.concatenate([fossen.rotation_matrix(0.0, 0.0, 0.3).T @ current, jnp.array([0.0, 0.0, 0.5], F64)])
    dt, steps = 0.01, 3000
    states = rollout(params, eta0, nu0, dt, steps, current=current)
    t = dt * jnp.arange(1, steps + 1)
    error = jnp.linalg.norm(states.eta[:, :3] - (eta0[:3] + t[:, None] * current), axis=1)
    assert float(jnp.max(error)) < 1e-6
    turned = float(states.eta[-1, 5] - eta0[5])
    assert turned > (14.9 if not yaw_damping else 0.5)  # it really turns: the current rotates in the body frame


@pytest.mark.parametrize("make", MAKERS)
def test_body_acceleration_with_current_equals_the_numpy_model(make):
    """vjax's nu' against the NumPy model (a different solve: for nu_r', with nu_c' = (R S(omega))^T v_c)
    over random states and 0.59 m/s currents; the old form was off by up to 13 % / 28 %."""
    params = make(F64).replace(cog_m=jnp.array([0.01, -0.02, 0.03], F64))
    p = numpy_vehicle_params(params)
    rng = np.random.default_rng(0)
    inverse = fossen.mass_inverse(params)
    accel = jax.jit(lambda e, v, f, c: fossen.body_acceleration(params, e, v, f, c, inverse))
    still = 0.0
    for _ in range(40):
        eta = np.concatenate([rng.normal(size=3), rng.uniform(-0.6, 0.6, 2), rng.uniform(-np.pi, np.pi, 1)])
        nu = np.concatenate([rng.normal(scale=0.5, size=3), rng.normal(scale=0.6, size=3)])
        thrust, health, current = rng.uniform(-100, 95, 5), rng.uniform(0, 1, 5), random_current(rng)
        _, expected, _ = fossen_derivative_numpy(p, eta, nu, thrust, np.zeros(5), health, current)
        delivered = thrusters.delivered_thrust(jnp.asarray(thrust), jnp.asarray(health))
        force = thrusters.generalised_force(params, delivered)
        got = np.asarray(accel(jnp.asarray(eta), jnp.asarray(nu), force, jnp.asarray(current)))
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10 * np.abs(expected).max())
        _, no_current, _ = fossen_derivative_numpy(p, eta, nu, thrust, np.zeros(5), health)
        still = max(still, np.abs(no_current - expected).max() / np.abs(expected).max())
    assert still > 0.05  # the current matters at these states


def test_current_rate_in_the_body_frame_is_the_derivative_of_r_transpose_v_c():
    """The kinematic identity behind nu_c': d/dt (R^T v_c) = -omega x R^T v_c, by central differences
    of R(Theta(t))^T v_c along Theta' = T(Theta) omega."""
    rng = np.random.default_rng(1)
    for _ in range(10):
        angles = np.array([*rng.uniform(-0.6, 0.6, 2), rng.uniform(-np.pi, np.pi)])
        omega, current = rng.normal(size=3), random_current(rng)
        rate = np.asarray(fossen.euler_rate_matrix(angles[0], angles[1])) @ omega
        h = 1e-6
        ahead, behind = (np.asarray(fossen.rotation_matrix(*(angles + s * h * rate))).T @ current for s in (1, -1))
        r = np.asarray(fossen.rotation_matrix(*angles))
        np.testing.assert_allclose((ahead - behind) / (2 * h), -np.cross(omega, r.T @ current), atol=1e-8)


@pytest.mark.parametrize("make", MAKERS)
def test_fleet_form_with_current_equals_the_matrix_form(make):
    params = make(F64).replace(cog_m=jnp.array([0.01, -0.02, 0.03], F64))
    n, steps, dt = 5, 30, 0.05
    eta = 0.3 * jax.random.normal(jax.random.key(0), (n, 6), F64)
    nu = 0.4 * jax.random.normal(jax.random.key(1), (n, 6), F64)
    thrust = 60 * jax.random.uniform(jax.random.key(2), (n, 5), F64, -1, 1)
    command = 80 * jax.random.uniform(jax.random.key(3), (n, 5), F64, -1.5, 1.5)
    health = jax.random.uniform(jax.random.key(4), (n, 5), F64)
    current = random_current(np.random.default_rng(2))
    config = integrators.SimulationConfig(dt=dt, num_steps=steps)

    def reference(e, v, f, c, h):
        states, _ = integrators.simulate(params, integrators.VehicleState(eta=e, nu=v, thrust=f),
                                         integrators.constant_command(c), None, h, config, current_ned=current)
        return states.eta[-1], states.nu[-1], states.thrust[-1]

    expected = jax.jit(jax.vmap(reference))(eta, nu, thrust, command, health)
    got = jax.jit(lambda *a: simulate_fleet(params, *a, dt, steps, current_ned=current))(
        eta.T, nu.T, thrust.T, command.T, health.T)
    for a, b in zip(got, expected):
        np.testing.assert_allclose(np.asarray(a).T, b, rtol=1e-10, atol=1e-10)
    # and one step against the NumPy model with current (which the current changes)
    p = numpy_vehicle_params(params)
    one = jax.jit(make_fleet_step(params, dt, current))(eta.T, nu.T, thrust.T, command.T, health.T)
    for i in range(n):
        inputs = [np.asarray(x[i]) for x in (eta, nu, thrust, command, health)]
        e, v, f = fossen_step_numpy(p, *inputs, dt, current_ned=current)
        for a, b in zip(one, (e, v, f)):
            np.testing.assert_allclose(np.asarray(a)[:, i], b, rtol=1e-10, atol=1e-10)
        assert np.abs(fossen_step_numpy(p, *inputs, dt)[1] - v).max() > 1e-3


def test_fleet_current_must_be_three_concrete_numbers():
    params = cola2_params(F64)
    zeros = [jnp.zeros((6, 2), F64)] * 2 + [jnp.zeros((5, 2), F64)] * 3
    with pytest.raises(ValueError, match="current_ned"):
        simulate_fleet(params, *zeros, 0.1, 2, current_ned=(0.5, 0.0))
    with pytest.raises(ValueError, match="current_ned"):
        simulate_fleet(params, *zeros, 0.1, 2, current_ned=(0.5, np.nan, 0.0))
    with pytest.raises(TypeError, match="current_ned must be concrete"):
        jax.jit(lambda c: simulate_fleet(params, *zeros, 0.1, 2, current_ned=c))(jnp.zeros(3, F64))


# --- a thruster that breaks mid-run -----------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("dt",))
def applied_acceleration(params, etas, nus, dt):
    """M^-1 B f_k recovered from a semi-implicit Euler trajectory: (nu_{k+1} - nu_k) / dt minus the
    acceleration with no thrust at (eta_k, nu_k). Independent of what the lag state means."""
    free = jax.vmap(lambda e, v: fossen.body_acceleration(params, e, v, jnp.zeros(6, F64)))(etas[:-1], nus[:-1])
    return (nus[1:] - nus[:-1]) / dt - free


@functools.partial(jax.jit, static_argnames=("dt",))
def matrix_run(params, commands, healths, dt):
    """Semi-implicit Euler with a health per step ``(K, 5)``; returns etas, nus ``(K + 1, 6)``."""
    config = integrators.SimulationConfig(dt=dt, num_steps=1)

    def body(state, inputs):
        new = integrators.step(params, state, *inputs, config)
        return new, (new.eta, new.nu)

    start = integrators.initial_state(jnp.array([0.0, 0, 0, 0.05, -0.03, 0.2], F64), jnp.zeros(6, F64), F64)
    _, (etas, nus) = jax.lax.scan(body, start, (commands, healths))
    return jnp.concatenate([start.eta[None], etas]), jnp.concatenate([start.nu[None], nus])


def fleet_run(params, commands, healths, dt):
    step = jax.jit(make_fleet_step(params, dt))
    eta = jnp.array([[0.0, 0, 0, 0.05, -0.03, 0.2]], F64).T
    nu, thrust = jnp.zeros((6, 1), F64), jnp.zeros((5, 1), F64)
    etas, nus = [eta[:, 0]], [nu[:, 0]]
    for c, h in zip(commands, healths):
        eta, nu, thrust = step(eta, nu, thrust, c[:, None], h[:, None])
        etas.append(eta[:, 0])
        nus.append(nu[:, 0])
    return jnp.stack(etas), jnp.stack(nus)


@pytest.mark.parametrize("run", [matrix_run, fleet_run], ids=["matrix", "fleet"])
def test_a_thruster_broken_mid_run_delivers_nothing_from_that_step_on(run):
    params = cola2_params(F64)
    dt, steps, fail = 0.1, 40, 15
    commands = jnp.tile(jnp.array([0.0, -80.0, 0, 0, 0], F64), (steps, 1))  # only thruster 2 works
    healths = jnp.ones((steps, 5), F64).at[fail:, 1].set(0.0)
    etas, nus = run(params, commands, healths, dt)
    applied = applied_acceleration(params, etas, nus, dt)
    assert float(jnp.max(jnp.abs(applied[fail - 1]))) > 0.1  # it pushed the step before
    np.testing.assert_allclose(applied[fail:], 0.0, atol=1e-11)  # exactly nothing from the failure on
    # the NumPy model of the same run (health after the lag) agrees with the trajectory
    p = numpy_vehicle_params(params)
    e, v, f = np.asarray(etas[0]), np.zeros(6), np.zeros(5)
    for k in range(steps):
        e, v, f = fossen_step_numpy(p, e, v, f, np.asarray(commands[k]), np.asarray(healths[k]), dt)
    np.testing.assert_allclose(etas[-1], e, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(nus[-1], v, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("run", [matrix_run, fleet_run], ids=["matrix", "fleet"])
def test_partial_health_gives_that_fraction_of_the_healthy_force_at_every_step(run):
    """Health 1 -> 0.7 at step 10 on every thruster: from that step on the force is 0.7 x the healthy
    run's (the lag state, the motors' thrust, is the same in both), before it the same."""
    params = cola2_params(F64)
    dt, steps, switch = 0.1, 40, 10
    rng = np.random.default_rng(3)
    commands = jnp.asarray(rng.uniform(-90, 90, (steps, 5)), F64)
    healthy = jnp.ones((steps, 5), F64)
    partial = healthy.at[switch:].set(0.7)
    force_healthy = applied_acceleration(params, *run(params, commands, healthy, dt), dt)
    force_partial = applied_acceleration(params, *run(params, commands, partial, dt), dt)
    np.testing.assert_allclose(force_partial[:switch], force_healthy[:switch], atol=1e-11)
    np.testing.assert_allclose(force_partial[switch:], 0.7 * force_healthy[switch:], rtol=1e-9, atol=1e-11)
    assert float(jnp.min(jnp.max(jnp.abs(force_healthy[switch:]), axis=1))) > 0.05


def test_rk4_derivative_takes_no_force_from_a_broken_thruster():
    """In the continuous model (RK4) too: with health 0 the thruster's lag state adds nothing to nu'."""
    params = cola2_params(F64)
    state = integrators.VehicleState(eta=jnp.array([0.0, 0, 0, 0.1, 0.05, 1.0], F64),
                                     nu=jnp.array([0.2, 0.1, 0, 0.1, 0, 0.3], F64),
                                     thrust=jnp.array([-80.0, -60, 20, 30, 50], F64))
    inverse = fossen.mass_inverse(params)
    health = jnp.array([1.0, 0.0, 1, 1, 1], F64)
    broken = integrators.derivative(params, state, jnp.zeros(5, F64), health, None, inverse)
    without = integrators.derivative(params, state.replace(thrust=state.thrust.at[1].set(0.0)), jnp.zeros(5, F64),
                                     health, None, inverse)
    np.testing.assert_allclose(broken.nu, without.nu, atol=1e-14)
    np.testing.assert_allclose(broken.thrust[1], (0.0 - -60.0) / 0.1)  # the motor's own lag still runs


# --- yaw wrap of the state-dependent policy ---------------------------------------------------------


def test_state_policy_is_two_pi_periodic_in_yaw_in_both_forms():
    policy = FourierPolicy(kind="state", num_outputs=3)
    assert policy.angle_variables == (2,)
    rng = np.random.default_rng(4)
    # small weights so that the outputs are not clipped to +-1 (the comparison would be trivial)
    thetas = 0.15 * rng.normal(size=(4, policy.num_parameters))
    matrix = jax.jit(lambda t, o: policy_output(policy, t, o, 3.0))
    component = jax.jit(lambda t, o: jnp.stack(policy_output_components(policy, list(t), list(o), 3.0)))
    for theta in thetas:
        obs = np.array([rng.uniform(-2, 5), rng.uniform(-3, 3), rng.uniform(-3.0, 3.0), *rng.uniform(-1, 1, 2)])
        base = np.asarray(matrix(theta, obs))
        assert np.all(np.abs(base) < 1)
        for k in range(-3, 4):
            shifted = obs.copy()
            shifted[2] += 2 * np.pi * k
            np.testing.assert_allclose(matrix(theta, shifted), base, rtol=0, atol=1e-12)
            np.testing.assert_allclose(component(theta, shifted), base, rtol=0, atol=1e-12)
        # on [-pi, pi) the features are the chapter's: cos(pi c chi), chi = (psi + pi) / (2 pi)
        chi = (obs[2] + np.pi) / (2 * np.pi)
        phi = np.asarray(features(policy, obs + np.array([0, 0, 6 * np.pi, 0, 0]), 0.0))
        np.testing.assert_allclose(phi[1 + 2 * 3:1 + 3 * 3], np.cos(np.pi * chi * np.arange(1, 4)), atol=1e-12)


def test_policy_angle_variables_are_validated_and_optional():
    assert FourierPolicy(kind="state", state_low=(0.0, 0.0), state_high=(1.0, 2.0)).angle_variables == ()
    plain = FourierPolicy(kind="state", num_outputs=1, angle_variables=())
    theta = jnp.ones(plain.num_parameters, F64) * 0.05
    obs = jnp.array([0.0, 0.0, 1.0, 0.0, 0.0], F64)
    turned = obs.at[2].add(2 * jnp.pi)
    # without the wrap psi is clipped to the box (the behaviour before issue 10): not periodic
    assert float(jnp.abs(policy_output(plain, theta, obs, 0.0) - policy_output(plain, theta, turned, 0.0))[0]) > 1e-3
    with pytest.raises(ValueError, match="angle_variables"):
        FourierPolicy(kind="state", angle_variables=(5,))
    with pytest.raises(TypeError, match="angle_variables"):
        FourierPolicy(kind="state", angle_variables=("yaw",))


# --- restoring forces: small-angle roll and pitch periods -------------------------------------------


@pytest.mark.parametrize("make", MAKERS)
@pytest.mark.parametrize("axis", [3, 4], ids=["roll", "pitch"])
@pytest.mark.parametrize("bg", [0.04, 0.1])
def test_small_angle_roll_and_pitch_period_with_the_centre_of_gravity_below_buoyancy(make, axis, bg):
    """Neutral buoyancy, CB a distance BG above the CG (body frame at the CG), no damping: the restoring
    moment of g(eta) is -W BG sin(angle), so omega^2 = W BG / (I + A) (I_xx + A_pp in roll,
    I_yy + A_qq in pitch; Fossen 2011, ch. 4)."""
    base = make(F64)
    params = base.replace(buoyancy_n=base.weight_n, cob_m=jnp.array([0.0, 0.0, -bg], F64),
                          linear_damping=jnp.zeros(6, F64), quadratic_damping=jnp.zeros(6, F64))
    inertia = float(params.inertia_kgm2[axis - 3, axis - 3] + params.added_mass[axis, axis])
    expected = 2 * np.pi / np.sqrt(float(params.mass_kg) * GRAVITY * bg / inertia)
    amplitude, dt, steps = 0.02, 0.01, 3300  # 33 s: at least 4.5 periods (the longest, 7.1 s) for every case
    states = rollout(params, jnp.zeros(6, F64).at[axis].set(amplitude), jnp.zeros(6, F64), dt, steps)
    angle = np.concatenate([[amplitude], np.asarray(states.eta[:, axis])])
    t = dt * np.arange(steps + 1)
    up = np.nonzero((angle[:-1] < 0) & (angle[1:] >= 0))[0]
    crossings = t[up] - angle[up] * dt / (angle[up + 1] - angle[up])  # linear interpolation
    assert len(crossings) >= 4
    period = float(np.mean(np.diff(crossings)))
    assert period == pytest.approx(expected, rel=2e-3)
    # the motion stays in that one degree of freedom (no coupling at the body origin = CG)
    others = [i for i in range(6) if i != axis]
    assert float(jnp.max(jnp.abs(states.eta[:, others]))) < 1e-12
    assert float(jnp.max(jnp.abs(states.eta[:, axis]))) == pytest.approx(amplitude, rel=1e-3)  # undamped


# --- semi-implicit Euler converges at first order ---------------------------------------------------


def test_semi_implicit_euler_converges_at_first_order():
    """Against a fine RK4 reference, the error at t = 2 s halves as dt halves (thrust, lag, partial
    health, restoring and current on; linear damping only: |nu| in the quadratic term is not smooth)."""
    params = geometric_added_mass_params(F64).replace(quadratic_damping=jnp.zeros(6, F64))
    eta0 = jnp.array([0.0, 0.0, 1.0, 0.2, -0.1, 0.3], F64)
    nu0 = jnp.array([0.3, 0.1, -0.1, 0.2, -0.2, 0.4], F64)
    command = jnp.array([-40.0, -20.0, 30.0, 10.0, 25.0], F64)
    health = jnp.array([1.0, 0.7, 1.0, 1.0, 0.5], F64)
    current = jnp.array([0.3, -0.2, 0.05], F64)
    state = integrators.initial_state(eta0, nu0, F64)

    @functools.partial(jax.jit, static_argnames=("method",))
    def final(method, duration, n):  # dt and the number of steps traced: one compilation per method
        step = integrators.rk4_step if method == "rk4" else integrators.semi_implicit_euler_step
        end = jax.lax.fori_loop(0, n, lambda _, s: step(params, s, command, health, duration / n, current), state)
        return jnp.concatenate([end.eta, end.nu])

    reference = final("rk4", 2.0, 2000)
    errors = [float(jnp.linalg.norm(final("semi_implicit_euler", 2.0, n) - reference)) for n in (50, 100, 200, 400)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 0.8) & (orders < 1.2)), (errors, orders)
    assert errors[-1] > 1e-6  # far above the reference's own error (RK4 at 1 ms: about 1e-13)
