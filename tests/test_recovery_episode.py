"""The one recovery episode (vjax.policy.episode): its PID (vjax.auv.controller.pid_components) equals an
independent NumPy controller, and a thruster that fails mid-episode (RecoveryTask.failure_time_s): identical to the
healthy episode before the failure, different after, the same in every engine, and equal to an
independent step-by-step rollout of the matrix-form controller and integrator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv import controller, integrators
from vjax.auv.params import cola2_params
from vjax.policy import episode as lane
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import fleet_episodes

pytestmark = pytest.mark.usefixtures("x64")

HEALTHY = (1.0, 1.0, 1.0, 1.0, 1.0)
FAILURE = (0.4, 0.0, 1.0, 1.0, 0.7)  # surge port at 40 %, surge starboard broken, sway at 70 %
CONTROLLED = (0, 4)
FIELDS = ("cost", "final_distance", "reached", "end_time", "finite")


@pytest.fixture(scope="module")
def params():
    return cola2_params(jnp.float64)


@pytest.fixture(scope="module")
def mid():
    """3 s episode, failure at t_f = 1.2 s (step 12 of 30)."""
    return recovery.RecoveryTask(horizon_s=3.0, failure_time_s=1.2)


@pytest.fixture(scope="module")
def policy():
    return FourierPolicy(kind="time", num_outputs=2, horizon_s=3.0)


@pytest.fixture(scope="module")
def theta(policy):
    return jnp.array([-0.9, 0.2, -0.1, 0.05, 0.6, -0.3, 0.1, 0.0])  # forward (COLA2: - pushes ahead) and sway


def _pid_numpy(params, gains, dt, target, integral, eta, nu):
    """The original controller's law written independently in NumPy, one vehicle at a time: the NED
    position error rotated into the body frame by R_z(psi)^T, the yaw error wrapped into [-pi, pi),
    the clamped integral and f = pinv(B[(X, Y, Z, N) rows]) (Kp e + Ki int e - Kd [u v w r])."""
    b = np.linalg.pinv(np.asarray(params.configuration, float)[[0, 1, 2, 5]])
    commands, integrals = [], []
    for i, e, v in zip(np.asarray(integral), np.asarray(eta), np.asarray(nu)):
        rz = np.array([[np.cos(e[5]), -np.sin(e[5])], [np.sin(e[5]), np.cos(e[5])]])
        planar = rz.T @ (np.asarray(target[:2]) - e[:2])
        yaw = np.arctan2(np.sin(target[3] - e[5]), np.cos(target[3] - e[5]))
        error = np.array([planar[0], planar[1], target[2] - e[2], yaw])
        new = np.clip(i + dt * error, -gains.integral_limit, gains.integral_limit)
        wrench = np.array(gains.kp) * error + np.array(gains.ki) * new - np.array(gains.kd) * v[[0, 1, 2, 5]]
        commands.append(b @ wrench)
        integrals.append(new)
    return np.array(integrals), np.array(commands)


def test_pid_equals_an_independent_numpy_controller(params):
    """pid_components over (N,) lanes, over scalar lanes and through pid_controller (one vehicle) =
    an independent NumPy form of the control law."""
    keys = jax.random.split(jax.random.key(0), 4)
    n = 7
    eta = jax.random.uniform(keys[0], (n, 6), jnp.float64, -4.0, 4.0)  # yaw beyond pi: the wrap is exercised
    nu = jax.random.normal(keys[1], (n, 6), jnp.float64)
    integral = jax.random.uniform(keys[2], (n, 4), jnp.float64, -25.0, 25.0)  # beyond the clamp too
    target = jnp.array([1.5, -0.5, 2.0, 3.0])
    gains = controller.PIDGains()
    expected = _pid_numpy(params, gains, 0.1, np.asarray(target), integral, eta, nu)
    matrix, _ = controller.pid_controller(params, target, gains, dt=0.1)
    one_vehicle = jax.jit(jax.vmap(lambda i, e, v: matrix(i, integrators.VehicleState(e, v, jnp.zeros(5)), 0.0)))(
        integral, eta, nu)
    pid = controller.pid_components(gains, lane.lane_constants(params).allocation, 0.1)
    lanes = jax.jit(lambda i, e, v: pid(list(i.T), list(e.T), list(v.T), list(target)))(integral, eta, nu)
    scalars = jax.jit(jax.vmap(lambda i, e, v: tuple(jnp.stack(x) for x in pid(list(i), list(e), list(v),
                                                                                list(target)))))(integral, eta, nu)
    for got in ((jnp.stack(lanes[0], 1), jnp.stack(lanes[1], 1)), scalars, one_vehicle):
        np.testing.assert_allclose(got[0], expected[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[1], expected[1], rtol=1e-10, atol=1e-9)
    assert np.max(np.abs(expected[1])) > 10.0  # real commands, not all zero


def test_failure_step():
    assert recovery.RecoveryTask().failure_step == 0
    assert recovery.RecoveryTask(failure_time_s=1.2).failure_step == 12
    assert recovery.RecoveryTask(failure_time_s=1.25).failure_step == 13  # the first step starting after t_f
    assert recovery.RecoveryTask(horizon_s=3.0, failure_time_s=3.0).failure_step == 30  # never


def test_mid_episode_failure_is_healthy_before_and_damaged_after(params, mid, policy, theta):
    run = jax.jit(lambda h, t: recovery.policy_episode(params, h, policy, t, CONTROLLED, mid, record=True))
    healthy = run(jnp.array(HEALTHY), theta)
    failed = run(jnp.array(FAILURE), theta)
    k = mid.failure_step
    for field in ("positions", "velocities", "commands"):  # bit for bit before the failure
        np.testing.assert_array_equal(getattr(failed, field)[:k], getattr(healthy, field)[:k])
    # health scales the thrusters' output: the step that starts at t_f already feels the failure
    assert float(jnp.max(jnp.abs(failed.positions[k] - healthy.positions[k]))) > 0
    assert float(jnp.linalg.norm(failed.positions[-1] - healthy.positions[-1])) > 0.02
    assert float(failed.cost) != float(healthy.cost)
    # broken from the start is another episode already before t_f
    start = recovery.policy_episode(params, jnp.array(FAILURE), policy, theta, CONTROLLED,
                                    recovery.RecoveryTask(horizon_s=3.0, failure_time_s=0.0), record=True)
    assert float(jnp.linalg.norm(start.positions[k - 1] - healthy.positions[k - 1])) > 1e-3
    # a failure at the horizon never happens within the episode
    never = recovery.policy_episode(params, jnp.array(FAILURE), policy, theta, CONTROLLED,
                                    recovery.RecoveryTask(horizon_s=3.0, failure_time_s=3.0), record=True)
    np.testing.assert_array_equal(never.positions, healthy.positions)


def test_mid_episode_failure_in_every_engine(params, mid, policy, theta):
    thetas = jnp.stack([theta, -theta, 0.5 * jax.random.normal(jax.random.key(1), theta.shape)])
    health = jnp.array([FAILURE, HEALTHY, (1.0, 1.0, 0.0, 1.0, 0.5)])  # per lane; a heave failure too
    reference = jax.vmap(lambda t, h: recovery.policy_episode(params, h, policy, t, CONTROLLED, mid))(thetas, health)
    from_start = jax.vmap(lambda t, h: recovery.policy_episode(
        params, h, policy, t, CONTROLLED, recovery.RecoveryTask(horizon_s=3.0)))(thetas, health)
    cost, cost_from_start = np.asarray(reference.cost), np.asarray(from_start.cost)
    assert not np.allclose(cost[[0, 2]], cost_from_start[[0, 2]], rtol=1e-6)  # t_f matters
    np.testing.assert_allclose(reference.cost[1], from_start.cost[1], rtol=1e-12)  # not for a healthy vehicle
    for engine in ("matrix", "fleet", "fused"):
        got = fleet_episodes(params, health, policy, thetas, CONTROLLED, mid, engine=engine, block_size=4)
        for field in FIELDS:
            np.testing.assert_allclose(np.asarray(getattr(got, field), float),
                                       np.asarray(getattr(reference, field), float), rtol=1e-9, atol=1e-9)


def test_mid_episode_failure_equals_a_step_by_step_rollout(params, mid):
    """The original controller under a mid-run failure = an independent loop over the matrix-form PID
    (vjax.auv.controller) and integrator step, health switched at the failure step."""
    broken = jnp.array([1.0, 0.0, 1.0, 1.0, 1.0])
    got = recovery.original_controller_episode(params, broken, mid, record=True)
    pid, memory = controller.pid_controller(params, jnp.array([*mid.target_xy, mid.depth_m, 0.0]), dt=mid.dt)
    config = mid.simulation_config()

    @jax.jit
    def step(memory, state, health):
        memory, command = pid(memory, state, 0.0)
        return memory, command, integrators.step(params, state, command, health, config)

    state = integrators.initial_state(dtype=jnp.float64)
    positions, commands = [], []
    for k in range(mid.num_steps):
        health = broken if k * mid.dt >= mid.failure_time_s - 1e-12 else jnp.ones(5)
        memory, command, state = step(memory, state, health)
        positions.append(state.eta[:2])
        commands.append(command)
    np.testing.assert_allclose(got.positions, jnp.stack(positions), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got.commands, jnp.stack(commands), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.final_distance, jnp.linalg.norm(state.eta[:2] - jnp.array(mid.target_xy)),
                               rtol=1e-10)
    # the PID keeps commanding the broken thruster after the failure (Fig. 12), and it costs it
    healthy = recovery.original_controller_episode(params, jnp.ones(5), mid, record=True)
    assert float(jnp.abs(got.commands[-1, 1])) > 1.0
    assert float(jnp.linalg.norm(got.positions[-1] - healthy.positions[-1])) > 1e-3


def test_traced_parameters_in_the_matrix_engine(params, policy, theta):
    """The matrix engine traces the vehicle parameters (the allocation and thrust ranges become traced
    arrays instead of compiled-in numbers): a vmap over masses equals one concrete call per mass."""
    task = recovery.RecoveryTask(horizon_s=2.0, failure_time_s=0.5)
    masses = jnp.array([170.0, 195.0])
    batched = jax.vmap(lambda m: recovery.policy_episode(params.replace(mass_kg=m), jnp.array(FAILURE), policy,
                                                         theta, CONTROLLED, task).cost)(masses)
    single = [recovery.policy_episode(params.replace(mass_kg=m), jnp.array(FAILURE), policy, theta, CONTROLLED,
                                      task).cost for m in masses]
    np.testing.assert_allclose(batched, jnp.stack(single), rtol=1e-10)
    assert abs(float(single[0] - single[1])) > 1e-4


def test_mid_episode_fused_kernel_lowers_to_triton(params, mid, policy):
    """Without a GPU, lower the fused episode with a mid-run failure for CUDA: one Triton call."""
    episodes = jax.jit(lambda th: fleet_episodes(params, jnp.array(FAILURE), policy, th, CONTROLLED, mid,
                                                 engine="fused", interpret=False).cost)
    text = episodes.trace(jnp.zeros((8, policy.num_parameters))).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("custom_call @__gpu$xla.gpu.triton") == 1
