"""The fault-recovery episode in the MJX world (vjax.sim.recovery) against the pure-JAX episode
(vjax.policy.episode with the matrix-form physics), jit/vmap against plain calls, bad input; and
OpenAI-ES (vjax.optim.evosax_backed.OpenES), which the MJX population search uses.

Why the tolerance is what it is. Both worlds integrate the same vehicle (tests/test_sim.py: within
1e-3 m over 20 s at dt = 5e-4 s) with first-order schemes that differ in the kinematics: vjax.auv
moves the position by dt R(eta_k) nu_(k+1) (body velocity), MuJoCo by dt v_(k+1) with v the
world-frame velocity, whose update also carries the rotation of the velocity, dt R (omega x v). Per
step the positions part by dt^2 |omega x v|, so over an episode by about B = sum_k dt^2 |r_k| |v_k|
(r the yaw rate, v the horizontal speed), a first-order difference in dt: 5 cm over 4 s at the
task's dt = 0.1 s for a vehicle that turns at 0.4 rad/s. The tests check the difference against B
(computed from the pure-JAX trajectory, with a factor 2 for the feedback of the difference through
the controller and the drag), and that it halves when dt halves (first order, not a bug of fixed size).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv.params import cola2_params
from vjax.optim.evosax_backed import OpenES
from vjax.policy import episode as lane
from vjax.policy.fourier import FourierPolicy
from vjax.policy.task import RecoveryTask
from vjax.sim import recovery

pytestmark = pytest.mark.usefixtures("x64")

F64 = jnp.float64
BROKEN = (1.0, 0.0, 1.0, 1.0, 1.0)  # right (starboard) surge thruster broken
CONTROLLED = (0, 4)  # surge port, sway
HORIZON_S = 4.0
POLICY = FourierPolicy("state", 2)


def thetas():
    """Three policies: full port surge + full sway (a constant, turning push), and two random ones."""
    rows = np.array(jax.random.uniform(jax.random.key(3), (3, POLICY.num_parameters), F64, -1.0, 1.0))
    rows[0] = 0.0
    rows[0, 0] = rows[0, POLICY.num_features] = 1.0
    rows[1] *= 0.5
    return jnp.asarray(rows)


@functools.cache
def pure_jax_run(task):
    """The pure-JAX episodes (matrix engine) with their poses, ``run(thetas (N, D), target (2,))``, one jit per task."""
    params = cola2_params(F64)
    episode = lane.make_episode(lane.matrix_step(params, task), lane.lane_constants(params), task, POLICY, CONTROLLED)
    health = list(jnp.asarray(BROKEN, F64))
    return jax.jit(jax.vmap(lambda th, target: recovery.lane_rollout(episode, task.num_steps, list(th), health,
                                                                     list(target)), in_axes=(0, None)))


def pure_jax_rollouts(task, target, rows):
    return pure_jax_run(task)(rows, jnp.asarray(target, F64))


def compiled(fn, *args):
    """``jit(fn)`` compiled at XLA's backend optimisation level 0: half the compile time of these MJX
    programs on a CPU (experiments/common.py, ``compiler_options``), the same values to rounding."""
    return jax.jit(fn).lower(*args).compile(compiler_options={"xla_backend_optimization_level": 0})


@pytest.fixture(scope="module")
def coarse(x64):
    """dt = 0.1 s (the task's): the MJX rollouts (one jit of a vmap over 3 policies) and the pure-JAX ones."""
    task = RecoveryTask(horizon_s=HORIZON_S)
    world = recovery.recovery_world(task, vehicle=cola2_params(F64), arm="none")
    params = recovery.recovery_params(world, health=BROKEN)
    rows = thetas()
    pure, pure_eta = pure_jax_rollouts(task, jnp.asarray(task.target_xy, F64), rows)
    # a target that the first policy reaches at about 3 s, read from its own pure-JAX path (the stop rule)
    target = pure_eta[0, int(3.0 / task.dt), :2]
    def rollout(theta, target_xy):
        return recovery.mjx_recovery_rollout(world, task, POLICY, theta, params, CONTROLLED, target_xy)

    mjx_run = compiled(jax.vmap(rollout, in_axes=(0, None)), rows, target)
    mjx, mjx_eta = mjx_run(rows, jnp.asarray(task.target_xy, F64))
    near_mjx, near_mjx_eta = mjx_run(rows, target)  # the same compiled function (the target is an argument)
    near_pure, near_pure_eta = pure_jax_rollouts(task, target, rows)
    return dict(task=task, world=world, params=params, rows=rows, pure=pure, pure_eta=pure_eta, mjx=mjx,
                mjx_eta=mjx_eta, target=target, near_pure=near_pure, near_pure_eta=near_pure_eta, near_mjx=near_mjx,
                near_mjx_eta=near_mjx_eta)


def drift_bound(task, eta, velocities):
    """B = sum_k dt |r_k| |v_k| dt per episode (module docstring), r from the yaw increments."""
    rate = np.abs(np.diff(np.asarray(eta)[..., 5], axis=-1, prepend=0.0)) / task.dt
    speed = np.linalg.norm(np.asarray(velocities), axis=-1)
    return np.sum(task.dt ** 2 * rate * speed, axis=-1)


def test_mjx_episode_follows_the_pure_jax_episode_within_the_first_order_bound(coarse):
    task, pure, mjx = coarse["task"], coarse["pure"], coarse["mjx"]
    gap = np.linalg.norm(np.asarray(coarse["mjx_eta"])[..., :3] - np.asarray(coarse["pure_eta"])[..., :3], axis=-1)
    position = gap.max(axis=-1)  # (3,) largest position difference over each episode [m]
    bound = drift_bound(task, coarse["pure_eta"], pure.velocities)
    assert np.all(bound > 1e-3)  # the policies turn and move: the test is not on a vehicle at rest
    assert np.all(position <= 2.0 * bound), (position, bound)
    # eq. 8 is sum dt ||p - p_d|| + w ||v_T||: its difference is bounded by the path and velocity differences
    speed = np.linalg.norm(np.asarray(mjx.velocities) - np.asarray(pure.velocities), axis=-1).max(axis=-1)
    assert np.all(np.abs(np.asarray(mjx.cost - pure.cost)) <= task.horizon_s * position
                  + task.velocity_weight * speed + 1e-9)
    assert np.all(np.abs(np.asarray(mjx.final_distance - pure.final_distance)) <= position + 1e-12)
    np.testing.assert_array_equal(mjx.finite, True)
    # the same start: the first step's commands (PID on heave, the policy on surge port and sway) agree
    np.testing.assert_allclose(np.asarray(mjx.commands)[:, 0], np.asarray(pure.commands)[:, 0], rtol=1e-12,
                               atol=1e-9)


def test_the_difference_is_first_order_in_dt(coarse, x64):
    """Halving dt (the task's, so the controller and both integrators) halves the cost difference."""
    fine = RecoveryTask(horizon_s=HORIZON_S, dt=coarse["task"].dt / 2)
    world = recovery.recovery_world(fine, vehicle=cola2_params(F64), arm="none")
    objective = recovery.mjx_recovery_objective(world, fine, POLICY, recovery.recovery_params(world, health=BROKEN))
    rows = coarse["rows"]
    fine_gap = np.abs(np.asarray(compiled(objective, rows)(rows)) - np.asarray(pure_jax_rollouts(
        fine, jnp.asarray(fine.target_xy, F64), rows)[0].cost))
    coarse_gap = np.abs(np.asarray(coarse["mjx"].cost - coarse["pure"].cost))
    ratio = coarse_gap / fine_gap
    assert np.all((ratio > 1.7) & (ratio < 2.4)), ratio


def test_stop_rule_freezes_both_worlds_alike(coarse):
    """A target on the first policy's path: both worlds reach it, at about the same time, and freeze."""
    task, near, mjx, eta = coarse["task"], coarse["near_pure"], coarse["near_mjx"], coarse["near_mjx_eta"]
    assert bool(near.reached[0]) and bool(mjx.reached[0])
    assert abs(float(mjx.end_time[0] - near.end_time[0])) <= 2 * task.dt  # a 5 cm path gap at ~0.3 m/s
    stop = int(round(float(mjx.end_time[0]) / task.dt))
    np.testing.assert_array_equal(np.asarray(eta)[0, stop:], np.asarray(eta)[0, stop - 1:stop].repeat(
        task.num_steps - stop, axis=0))
    assert float(mjx.final_distance[0]) < task.stop_radius_m
    gap = np.linalg.norm(np.asarray(eta)[0, :, :2] - np.asarray(coarse["near_pure_eta"])[0, :, :2], axis=-1).max()
    speed = np.linalg.norm(np.asarray(mjx.velocities)[0] - np.asarray(near.velocities)[0], axis=-1).max()
    # eq. 8 up to the later of the two stops, plus the velocity term: bounded by the path difference
    later = max(float(mjx.end_time[0]), float(near.end_time[0]))
    assert abs(float(mjx.cost[0] - near.cost[0])) <= later * (gap + task.stop_radius_m) + task.velocity_weight * speed


def test_plain_call_agrees_with_jit_and_vmap(coarse):
    """The plain call (the fori_loop episode) gives the jitted, vmapped rollout's (scan) outputs, to the
    rounding of two differently compiled programs over 40 steps."""
    plain = recovery.mjx_recovery_episode(coarse["world"], coarse["task"], POLICY, coarse["rows"][1],
                                          coarse["params"])
    batched = coarse["mjx"]
    for name in ("cost", "final_distance", "end_time"):
        np.testing.assert_allclose(getattr(plain, name), getattr(batched, name)[1], rtol=1e-10, atol=1e-12)
    assert bool(plain.reached) == bool(batched.reached[1]) and bool(plain.finite)


def test_bad_inputs_raise(coarse):
    world, task, params, rows = coarse["world"], coarse["task"], coarse["params"], coarse["rows"]
    with pytest.raises(ValueError, match="task.dt"):
        recovery.mjx_recovery_episode(world, RecoveryTask(dt=0.05), POLICY, rows[0], params)
    with pytest.raises(ValueError, match="integrator"):
        recovery.mjx_recovery_objective(world, RecoveryTask(integrator="rk4"), POLICY, params)
    with pytest.raises(ValueError, match="theta"):
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0, :5], params)
    with pytest.raises(ValueError, match="theta"):
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0].at[3].set(jnp.nan), params)
    with pytest.raises(ValueError, match="thetas"):
        recovery.mjx_recovery_objective(world, task, POLICY, params)(rows[0])
    with pytest.raises(ValueError, match="health"):
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0], params.replace(health=jnp.full(5, 1.5)))
    with pytest.raises(ValueError, match="controlled"):
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0], params, controlled=(0, 2))
    with pytest.raises(ValueError, match="policy has 2 outputs"):  # all three horizontal thrusters work
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0], recovery.recovery_params(world, health=np.ones(5)))
    with pytest.raises(ValueError, match="world_params"):  # a batch where one world is expected
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0], jax.tree.map(lambda x: jnp.stack([x, x]), params))
    with pytest.raises(ValueError, match="batch of 3"):
        recovery.mjx_recovery_episodes(world, task, POLICY, rows, jax.tree.map(lambda x: jnp.stack([x, x]), params))
    with pytest.raises(ValueError, match="target_xy"):
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0], params, target_xy=jnp.array([1.0, jnp.inf]))
    with pytest.raises(TypeError, match="FourierPolicy"):
        recovery.mjx_recovery_episode(world, task, "state", rows[0], params)
    with pytest.raises(TypeError, match="WorldParams"):
        recovery.mjx_recovery_episode(world, task, POLICY, rows[0], {"health": jnp.ones(5)})
    with pytest.raises(ValueError, match="arm"):
        recovery.recovery_world(task, arm="actuated")
    with pytest.raises(ValueError, match="substeps"):
        recovery.recovery_world(task, substeps=0)


def test_openes_finds_the_minimum_of_a_shifted_sphere_and_checks_its_population():
    """OpenAI-ES on f(x) = |x - c|^2 in 5-D: the best point ends within 0.05 of c (f* = 0)."""
    centre = jnp.array([0.3, -0.2, 0.5, 0.0, -0.4])
    result = OpenES(initial_std=0.2, final_std=0.01, learning_rate=0.05, population_size=16).run(
        jax.random.key(0), lambda x: jnp.sum((x - centre) ** 2, axis=-1), jnp.zeros(5), 100,
        (-jnp.ones(5), jnp.ones(5)))
    assert float(jnp.max(jnp.abs(result.best_x - centre))) < 0.05
    assert int(result.evaluations) == 100 * 16
    with pytest.raises(ValueError, match="even"):
        OpenES(population_size=7)
    with pytest.raises(ValueError, match="learning_rate"):
        OpenES(learning_rate=-1.0).run(jax.random.key(0), lambda x: jnp.sum(x ** 2, -1), jnp.zeros(2), 2)
