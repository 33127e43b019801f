"""The component-form recovery episode (XLA fleet and the Pallas kernel, interpreted on the CPU) and the
fused fleet rollout equal the matrix-form reference; gradients agree; bad input is refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv.fleet import simulate_fleet
from vjax.auv.fused import elementwise_rollout, simulate_fleet_fused
from vjax.auv.params import cola2_params
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy, policy_output, policy_output_components
from vjax.policy.recovery_fleet import fleet_episodes

pytestmark = pytest.mark.usefixtures("x64")

BROKEN = (1.0, 0.0, 1.0, 1.0, 1.0)
FIELDS = ("cost", "final_distance", "reached", "end_time", "finite")


@pytest.fixture(scope="module")
def params():
    return cola2_params(jnp.float64).replace(cog_m=jnp.array([0.0, 0.01, 0.02]))


@pytest.mark.parametrize("current", [None, (0.3, 0.5, -0.1)], ids=["still", "current"])
def test_fused_fleet_rollout_equals_the_xla_fleet(params, current):
    keys = jax.random.split(jax.random.key(0), 5)
    n = 37  # not a multiple of the block: padding is cut off again
    eta = 0.2 * jax.random.normal(keys[0], (6, n))
    nu = 0.3 * jax.random.normal(keys[1], (6, n))
    command = 80 * jax.random.uniform(keys[2], (5, n), minval=-1.5, maxval=1.5)
    health = jax.random.uniform(keys[3], (5, n))
    thrust = 50 * jax.random.uniform(keys[4], (5, n), minval=-1, maxval=1)  # a running lag, scaled by health
    expected = simulate_fleet(params, eta, nu, thrust, command, health, 0.05, 30, current_ned=current)
    got = simulate_fleet_fused(params, eta, nu, thrust, command, health, 0.05, 30, block_size=16,
                               current_ned=current)
    for a, b in zip(got, expected):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_component_policy_output_equals_the_matrix_form():
    key = jax.random.key(1)
    observation, time = jax.random.uniform(key, (5,), jnp.float64, -3, 3), 17.0
    for kind in ("constant", "time", "state"):
        policy = FourierPolicy(kind=kind, num_outputs=3)
        theta = 0.5 * jax.random.normal(jax.random.key(2), (policy.num_parameters,), jnp.float64)
        expected = policy_output(policy, theta, observation, time)
        got = policy_output_components(policy, list(theta), list(observation), time)
        np.testing.assert_allclose(jnp.stack(got), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", ["constant", "time", "state"])
def test_fleet_and_fused_episodes_equal_the_reference(params, kind):
    task = recovery.RecoveryTask(horizon_s=30.0 if kind != "constant" else 60.0)
    policy = FourierPolicy(kind=kind, num_outputs=2)
    thetas = 0.6 * jax.random.normal(jax.random.key(3), (6, policy.num_parameters), jnp.float64)
    if kind == "constant":
        thetas = thetas.at[0].set(jnp.array([0.2, 0.6]))  # reaches the target (an early stop inside the scan)
    health = jnp.asarray(BROKEN, jnp.float64)
    reference = jax.vmap(lambda t: recovery.policy_episode(params, health, policy, t, (0, 4), task))(thetas)
    fleet = jax.jit(lambda t: fleet_episodes(params, health, policy, t, (0, 4), task))(thetas)
    fused = fleet_episodes(params, health, policy, thetas, (0, 4), task, engine="fused", block_size=8)
    if kind == "constant":
        assert bool(reference.reached[0]) and not bool(reference.reached.all())
    for result in (fleet, fused):
        for field in FIELDS:
            np.testing.assert_allclose(np.asarray(getattr(result, field), float),
                                       np.asarray(getattr(reference, field), float), rtol=1e-9, atol=1e-9)


def test_fleet_targets_and_health_per_lane_and_vmap(params):
    """Per-lane health and targets (the failure atlas) and a vmap over repeats (the optimisers')."""
    task = recovery.RecoveryTask(horizon_s=10.0)
    policy = FourierPolicy(kind="state", num_outputs=3)
    controlled = recovery.HORIZONTAL_THRUSTERS
    thetas = 0.5 * jax.random.normal(jax.random.key(4), (2, 3, policy.num_parameters), jnp.float64)
    health = jax.random.uniform(jax.random.key(5), (3, 5), jnp.float64)
    targets = jnp.array([[1.0, 0.5], [-1.0, 0.0], [0.0, 1.0]])
    reference = jax.vmap(jax.vmap(lambda t, h, g: recovery.policy_episode(params, h, policy, t, controlled, task,
                                                                          target_xy=g).cost, (0, 0, 0)),
                         (0, None, None))(thetas, health, targets)
    for engine in ("fleet", "fused"):
        objective = lambda t, e=engine: fleet_episodes(params, health, policy, t, controlled, task,
                                                       targets, engine=e, block_size=4).cost
        np.testing.assert_allclose(jax.vmap(objective)(thetas), reference, rtol=1e-9)


def test_gradient_through_the_fleet_episode_equals_the_reference(params):
    task = recovery.RecoveryTask(horizon_s=8.0)
    policy = FourierPolicy(kind="time", num_outputs=2)
    theta = 0.4 * jax.random.normal(jax.random.key(6), (policy.num_parameters,), jnp.float64)
    health = jnp.asarray(BROKEN, jnp.float64)
    reference = jax.grad(lambda t: recovery.policy_episode(params, health, policy, t, (0, 4), task).cost)(theta)
    fleet = recovery.recovery_objective(params, health, policy, (0, 4), task, engine="fleet")
    got = jax.grad(lambda t: fleet(t[None])[0])(theta)
    np.testing.assert_allclose(got, reference, rtol=1e-7, atol=1e-9)
    step = 1e-6 * jnp.eye(policy.num_parameters)[0]
    finite_difference = (fleet((theta + step)[None])[0] - fleet((theta - step)[None])[0]) / 2e-6
    assert float(got[0]) == pytest.approx(float(finite_difference), rel=1e-5)


def test_fleet_episode_bad_input(params):
    policy = FourierPolicy(kind="constant", num_outputs=2)
    task = recovery.RecoveryTask(horizon_s=1.0)
    with pytest.raises(ValueError, match="engine"):
        fleet_episodes(params, BROKEN, policy, jnp.zeros((3, 2)), (0, 4), task, engine="gpu")
    with pytest.raises(ValueError, match=r"thetas must be \(P, 2\)"):
        fleet_episodes(params, BROKEN, policy, jnp.zeros((3, 5)), (0, 4), task)
    with pytest.raises(ValueError, match="outputs"):
        fleet_episodes(params, BROKEN, policy, jnp.zeros((3, 2)), (0, 1, 4), task)
    with pytest.raises(ValueError, match="power of two"):
        elementwise_rollout(lambda x: x, [jnp.zeros(4)], 1, block_size=12)
    with pytest.raises(ValueError, match="1-D arrays of one length"):
        elementwise_rollout(lambda x: x, [jnp.zeros(4), jnp.zeros(5)], 2)


def test_kernels_lower_to_triton_for_a_gpu(params):
    """Without a GPU, lower both kernels for CUDA (not interpreted): Pallas's Triton lowering must
    accept them and emit one Triton custom call. Catches API or lowering errors CI cannot run."""
    eta, nu, thrust = jnp.zeros((6, 40)), jnp.zeros((6, 40)), jnp.zeros((5, 40))
    command, health = jnp.ones((5, 40)), jnp.ones((5, 40))
    rollout = jax.jit(lambda *a: simulate_fleet_fused(params, *a, 0.05, 10, interpret=False))
    policy = FourierPolicy(kind="state", num_outputs=2)
    episodes = jax.jit(lambda th: fleet_episodes(params, jnp.array(BROKEN), policy, th, (0, 4),
                                                 recovery.RecoveryTask(), engine="fused", interpret=False))
    for function, args in ((rollout, (eta, nu, thrust, command, health)),
                           (episodes, (jnp.zeros((8, policy.num_parameters)),))):
        text = function.trace(*args).lower(lowering_platforms=("cuda",)).as_text()
        assert text.count("custom_call @__gpu$xla.gpu.triton") == 1
