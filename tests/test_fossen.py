"""Physics of the Girona 500 Fossen model: invariants, analytic results, an independent simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv import controller, fossen, integrators, thrusters
from vjax.auv.params import cola2_params, geometric_added_mass_params, validate_health, validate_params
from vjax.policy.fourier import FourierPolicy

pytestmark = pytest.mark.usefixtures("x64")
F64 = jnp.float64


def free_body(params, eta0, nu0, dt, steps, method="rk4", command=None, health=None, restoring=True):
    config = integrators.SimulationConfig(dt=dt, num_steps=steps, integrator=method, restoring=restoring)
    command = jnp.zeros(5, F64) if command is None else jnp.asarray(command, F64)
    health = jnp.ones(5, F64) if health is None else jnp.asarray(health, F64)
    state = integrators.initial_state(eta0, nu0, F64)
    states, _ = jax.jit(lambda s: integrators.simulate(params, s, integrators.constant_command(command), None,
                                                       health, config))(state)
    return states


def no_dissipation(params):
    return params.replace(linear_damping=jnp.zeros(6, F64), quadratic_damping=jnp.zeros(6, F64))


@pytest.mark.parametrize("make", [cola2_params, geometric_added_mass_params])
def test_kinetic_energy_is_conserved_without_damping_forcing_or_restoring(make):
    params = no_dissipation(make(F64))
    nu0 = jnp.array([0.3, -0.2, 0.1, 0.4, -0.3, 0.5], F64)
    states = free_body(params, jnp.zeros(6, F64), nu0, 0.005, 2000, restoring=False)
    energy = jax.vmap(lambda nu: fossen.kinetic_energy(params, nu))(states.nu)
    e0 = fossen.kinetic_energy(params, nu0)
    assert float(jnp.max(jnp.abs(energy - e0)) / e0) < 1e-9
    assert float(jnp.linalg.norm(states.nu[-1] - nu0)) > 0.05  # the motion is not trivial


def test_coriolis_is_skew_symmetric():
    params = geometric_added_mass_params(F64)
    nu = jnp.array([0.5, -0.1, 0.2, 0.3, 0.7, -0.4], F64)
    for m in (jnp.eye(6, dtype=F64) * 3 + 0.1, params.added_mass):
        c = fossen.coriolis_matrix(m, nu)
        np.testing.assert_allclose(c, -c.T, atol=1e-12)


def test_free_rigid_body_agrees_with_mujoco():
    mujoco = pytest.importorskip("mujoco")
    params = no_dissipation(cola2_params(F64)).replace(added_mass=jnp.zeros((6, 6), F64))
    xml = """<mujoco><option gravity="0 0 0" integrator="RK4" timestep="0.001"/>
      <worldbody><body name="auv"><freejoint/>
      <inertial pos="0 0 0" mass="180" diaginertia="34.2 48.1 40.7"/></body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    nu0 = np.array([0.3, -0.2, 0.1, 0.4, -0.3, 0.5])
    data.qvel[:] = nu0  # free joint: linear velocity in the world frame (= body at identity), angular in body
    for _ in range(2000):
        mujoco.mj_step(model, data)
    states = free_body(params, jnp.zeros(6, F64), jnp.asarray(nu0), 0.001, 2000, restoring=False)
    eta = np.asarray(states.eta[-1])
    np.testing.assert_allclose(eta[:3], data.qpos[:3], atol=1e-6)
    rotation = np.asarray(fossen.rotation_matrix(*eta[3:]))
    np.testing.assert_allclose(rotation, data.xmat[1].reshape(3, 3), atol=1e-6)
    np.testing.assert_allclose(np.asarray(states.nu[-1])[3:], data.qvel[3:], atol=1e-6)


def test_surge_speed_settles_where_thrust_equals_damping():
    params = cola2_params(F64)
    thrust = 40.0  # per surge thruster; COLA2 convention: a negative command pushes forward
    states = free_body(params, jnp.zeros(6, F64), jnp.zeros(6, F64), 0.05, 2400, method="rk4",
                       command=[-thrust, -thrust, 0, 0, 0], restoring=False)
    d_l, d_q, force = 40.0, 163.0, 2 * thrust
    expected = (-d_l + np.sqrt(d_l**2 + 4 * d_q * force)) / (2 * d_q)
    assert float(states.nu[-1, 0]) == pytest.approx(expected, rel=1e-6)
    assert float(jnp.abs(states.eta[-1, 5])) < 1e-9  # symmetric thrust: no yaw


def test_kinematics_is_a_rotation_for_every_attitude():
    rng = np.random.default_rng(0)
    for _ in range(20):
        phi, theta, psi = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)
        r = np.asarray(fossen.rotation_matrix(phi, theta, psi))
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        # Euler-rate matrix inverts the body-rate map: omega = T^-1 Theta_dot
        t = np.asarray(fossen.euler_rate_matrix(phi, theta))
        t_inverse = np.array([[1, 0, -np.sin(theta)], [0, np.cos(phi), np.cos(theta) * np.sin(phi)],
                              [0, -np.sin(phi), np.cos(theta) * np.cos(phi)]])
        np.testing.assert_allclose(t @ t_inverse, np.eye(3), atol=1e-10)


def test_rk4_converges_at_fourth_order():
    # linear damping only: |nu| in the quadratic term is not smooth where a velocity crosses zero
    params = geometric_added_mass_params(F64).replace(quadratic_damping=jnp.zeros(6, F64))
    nu0 = jnp.array([0.4, 0.1, -0.1, 0.3, -0.2, 0.6], F64)
    eta0 = jnp.array([0.0, 0.0, 0.0, 0.2, -0.1, 0.3], F64)
    reference = free_body(params, eta0, nu0, 0.2 / 64, 64 * 10).eta[-1]
    errors = [float(jnp.linalg.norm(free_body(params, eta0, nu0, dt, int(round(2.0 / dt))).eta[-1] - reference))
              for dt in (0.2, 0.1, 0.05)]
    orders = [np.log2(errors[0] / errors[1]), np.log2(errors[1] / errors[2])]
    assert all(3.7 < p < 4.3 for p in orders), (errors, orders)


def test_a_broken_thruster_has_no_effect():
    params = cola2_params(F64)
    with_command = free_body(params, jnp.zeros(6, F64), jnp.zeros(6, F64), 0.1, 100, command=[0, -60, 0, 0, 0],
                             health=[1, 0, 1, 1, 1])
    nothing = free_body(params, jnp.zeros(6, F64), jnp.zeros(6, F64), 0.1, 100, command=[0, 0, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(with_command.eta), np.asarray(nothing.eta))
    # health scales the thruster's output, not its motor: the lag state is the same at half health, and
    # the velocity it gives in the next step (from rest, only B f acts at first) is half
    half = free_body(params, jnp.zeros(6, F64), jnp.zeros(6, F64), 0.1, 2, command=[0, -60, 0, 0, 0],
                     health=[1, 0.5, 1, 1, 1], method="semi_implicit_euler", restoring=False)
    full = free_body(params, jnp.zeros(6, F64), jnp.zeros(6, F64), 0.1, 2, command=[0, -60, 0, 0, 0],
                     method="semi_implicit_euler", restoring=False)
    np.testing.assert_allclose(half.thrust, full.thrust, rtol=1e-14)
    assert float(full.thrust[0, 1]) == pytest.approx(-60 * (1 - np.exp(-1.0)), rel=1e-12)  # exact lag, tau = 0.1 s
    np.testing.assert_allclose(half.nu[1], 0.5 * full.nu[1], rtol=1e-12, atol=1e-15)
    assert float(jnp.abs(full.nu[1, 0])) > 1e-3


def test_saturation_limits_the_thrust():
    params = cola2_params(F64)
    np.testing.assert_allclose(thrusters.saturate(params, jnp.array([500.0, -500, 10, 0, -50])),
                               [95.1, -104.7, 10, 0, -50])


def test_neutrally_buoyant_centred_vehicle_stays_put():
    params = cola2_params(F64)
    params = params.replace(buoyancy_n=params.weight_n, cob_m=jnp.zeros(3, F64))
    states = free_body(params, jnp.array([1.0, 2.0, 3.0, 0.1, -0.05, 0.4], F64), jnp.zeros(6, F64), 0.1, 300)
    np.testing.assert_allclose(states.eta[-1], [1.0, 2.0, 3.0, 0.1, -0.05, 0.4], atol=1e-12)
    np.testing.assert_allclose(states.nu[-1], 0.0, atol=1e-12)


def test_jit_vmap_grad_agree():
    params = cola2_params(F64)
    config = integrators.SimulationConfig(dt=0.1, num_steps=50)
    healths = jnp.array([[1.0, 1, 1, 1, 1], [1, 0, 1, 1, 1], [0.3, 0.7, 1, 1, 1]], F64)

    def final_x(command, health):
        states, _ = integrators.simulate(params, integrators.initial_state(dtype=F64),
                                         integrators.constant_command(command), None, health, config)
        return states.eta[-1, 0]

    command = jnp.array([-30.0, -20.0, 0, 0, 5], F64)
    plain = [final_x(command, h) for h in healths]
    batched = jax.jit(jax.vmap(final_x, in_axes=(None, 0)))(command, healths)
    np.testing.assert_allclose(batched, plain, rtol=1e-12)
    grad = jax.grad(final_x)(command, healths[2])
    for i in (0, 1, 4):
        e = jnp.zeros(5, F64).at[i].set(1e-5)
        fd = (final_x(command + e, healths[2]) - final_x(command - e, healths[2])) / 2e-5
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-10)


def test_original_controller_fails_with_a_broken_surge_thruster():
    from vjax.policy.fault_recovery import RecoveryTask, original_controller_episode

    params = cola2_params(F64)
    task = RecoveryTask()
    healthy = original_controller_episode(params, jnp.ones(5, F64), task, record=True)
    broken = original_controller_episode(params, jnp.array([1.0, 0, 1, 1, 1], F64), task, record=True)
    assert float(healthy.final_distance) < 0.2
    assert float(broken.final_distance) > 1.0
    # it keeps commanding the broken thruster (Fig. 12)
    assert float(jnp.max(jnp.abs(broken.commands[:, 1]))) > 50.0


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        validate_health([1, 1.2, 1, 1, 1])
    with pytest.raises(ValueError, match="5 entries"):
        validate_health([1, 1, 1])
    with pytest.raises(ValueError, match="dt"):
        integrators.SimulationConfig(dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        integrators.SimulationConfig(dt=float("nan"))
    with pytest.raises(ValueError, match="positive (semi-)?definite"):
        validate_params(cola2_params(F64).replace(added_mass=jnp.diag(jnp.array([-500.0, 0, 0, 0, 0, 0], F64))))
    with pytest.raises(ValueError, match="shape"):
        validate_params(cola2_params(F64).replace(cog_m=jnp.zeros(2, F64)))
    with pytest.raises(ValueError, match="order"):
        FourierPolicy(order=-1)
    with pytest.raises(ValueError, match="gains"):
        controller.validate_gains(controller.PIDGains(kp=(1.0, -1.0, 1.0, 1.0)))


def test_simulate_computes_the_stability_bound_once_per_parameter_values(monkeypatch):
    """The dt check's eigen-bisection is memoised on the parameter values; params are validated once a call."""
    from vjax.auv import params as params_lib

    bisections, validations = [], []
    bisect, validate = params_lib.bisect_stable_time_step, integrators.validate_params
    monkeypatch.setattr(params_lib, "bisect_stable_time_step", lambda *a: bisections.append(a) or bisect(*a))
    monkeypatch.setattr(integrators, "validate_params", lambda p: validations.append(p) or validate(p))
    params_lib._memoised_stable_time_step.cache_clear()
    config = integrators.SimulationConfig(num_steps=2)
    command = integrators.constant_command(jnp.array([10.0, -5.0, 0.0, 0.0, 3.0], F64))

    def run(params):
        state = integrators.initial_state(dtype=F64)
        return integrators.simulate(params, state, command, None, jnp.ones(5, F64), config)[0].nu

    first = run(cola2_params(F64))
    second = run(cola2_params(F64))  # equal values in new arrays: the memo is keyed on the values
    assert len(bisections) == 1 and len(validations) == 2
    np.testing.assert_array_equal(first, second)
    bound = params_lib.stable_time_step(cola2_params(F64))  # the same key (idle vehicle: terminal speeds)
    assert len(bisections) == 1
    fresh = bisect(cola2_params(F64), "semi_implicit_euler", params_lib.terminal_speeds(cola2_params(F64)), True)
    assert bound == fresh and np.isfinite(bound[0]) and bound[0] > config.dt
    params_lib.stable_time_step(cola2_params(F64, mass_kg=200.0))  # other values: a new bisection
    assert len(bisections) == 2
    params_lib.stable_time_step(cola2_params(F64), "rk4")
    assert len(bisections) == 3
