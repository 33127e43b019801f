"""vjax.sim.fused: the model-specific vehicle + arm step (its Pallas kernel, interpreted, and its XLA form) against
the MJX world's own step (float64).

The reference is :meth:`vjax.sim.env.World.physics_step` (MJX with the hydrodynamics of vjax.sim.hydro),
on random worlds whose arm starts at or beyond its joint limits moving outward (so MuJoCo's limit rows
are active and its Newton solver runs), with an ocean current and degraded thrusters."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.sim import mjcf
from vjax.sim.env import World, make_params_batch
from vjax.sim.fused import ACTION_SIZE, FusedArmWorld, fused_arm_model, make_step

pytestmark = pytest.mark.usefixtures("x64")

N, STEPS = 6, 30
CURRENT = np.array([0.3, -0.2, 0.1])  # [m/s] NED
LOWER = np.array([-0.43, -0.10, -1.22])
UPPER = np.array([1.54, 1.45, 0.645])


@pytest.fixture(scope="module")
def world():
    return World(config=mjcf.WorldConfig(arm="actuated", panel=False))


@pytest.fixture(scope="module")
def fused(world):
    return FusedArmWorld(world, world.default_params(current_ned=jnp.asarray(CURRENT)))


@pytest.fixture(scope="module")
def worlds(world):
    """(qpos, qvel, thrust, action, health) of N worlds: random poses and velocities, the arm's three limited
    joints within 2 cm of a limit or up to 3 cm beyond it and moving outward, targets beyond the limits
    (clamped by ctrlrange), the wrist continuous."""
    rng = np.random.default_rng(11)
    eta = np.concatenate([rng.normal(0, 0.5, (N, 3)), rng.uniform(-0.3, 0.3, (N, 3))], axis=1)
    nu = rng.normal(0, 0.2, (N, 6))
    side = rng.integers(0, 2, (N, 3))
    over = rng.uniform(-0.02, 0.03, (N, 3))
    arm = np.concatenate([np.where(side, UPPER + over, LOWER - over), rng.uniform(-3, 3, (N, 1))], axis=1)
    data = jax.vmap(lambda e, v, a: world.initial_data(eta=e, nu=v, arm_qpos=a))(
        jnp.asarray(eta), jnp.asarray(nu), jnp.asarray(arm))
    arm_rate = np.concatenate([np.where(side, 1, -1) * rng.uniform(0.0, 2.0, (N, 3)), rng.normal(0, 1, (N, 1))], axis=1)
    qvel = data.qvel.at[:, 6:].set(jnp.asarray(arm_rate))
    command = rng.uniform(-60, 60, (N, 5))
    targets = np.concatenate([np.where(side, UPPER + 0.5, LOWER - 0.5), rng.uniform(-1, 1, (N, 1))], axis=1)
    health = rng.uniform(0.3, 1.0, (N, 5))
    thrust = command * rng.uniform(0, 1, (N, 1))
    return (data.qpos, qvel, jnp.asarray(thrust), jnp.asarray(np.concatenate([command, targets], axis=1)),
            jnp.asarray(health))


@pytest.fixture(scope="module")
def reference(world, worlds):
    """World.physics_step for STEPS steps: qpos after each step, final qvel and thrust, active limit rows."""
    qpos, qvel, thrust, action, health = worlds
    data = jax.vmap(lambda q, v: world.initial_data().replace(qpos=q, qvel=v))(qpos, qvel)
    params = make_params_batch(world, N, health=health, current_ned=jnp.asarray(CURRENT))

    def run(d, thrust):
        constants = jax.vmap(world.step_constants)(params)

        def one(d, t, p, a, c):
            d, t = world.physics_step(d, t, p, a, None, c, sensors=False)
            return d, t, jnp.sum(d._impl.efc_force > 0)

        def body(carry, _):
            d, t, active = jax.vmap(one)(carry[0], carry[1], params, action, constants)
            return (d, t), (d.qpos, active)

        return jax.lax.scan(body, (d, thrust), None, length=STEPS)

    (d, t), (path, active) = jax.jit(run)(data, thrust)
    return dict(path=np.asarray(path).swapaxes(0, 1), qvel=np.asarray(d.qvel), thrust=np.asarray(t),
                active=np.asarray(active))


@pytest.fixture(scope="module")
def fused_path(fused, worlds):
    """The Pallas kernel (interpreted on the CPU; block 4, so the 6 worlds pad to 2 programs), one MuJoCo step
    per control step: qpos after each step, as the reference."""
    qpos, qvel, thrust, action, health = worlds
    actions = jnp.broadcast_to(action[:, None], (N, STEPS, ACTION_SIZE))
    return fused.episode(qpos, qvel, thrust, actions, health, substeps=1, backend="pallas", block_size=4,
                         interpret=True)


def test_reference_has_active_limits(reference):
    assert reference["active"][0].sum() >= N  # every world starts with a live limit row
    assert reference["active"].sum(axis=1).min() >= 1


def test_first_step_matches_the_mjx_world(fused_path, reference):
    np.testing.assert_allclose(np.asarray(fused_path[3])[:, 0], reference["path"][:, 0], rtol=0, atol=1e-12)


def test_rollout_matches_the_mjx_world(fused_path, reference):
    """STEPS steps with limits active: agreement to the MJX Newton solver's tolerance (1e-8)."""
    qpos, qvel, thrust, path = (np.asarray(x) for x in fused_path)
    np.testing.assert_allclose(path, reference["path"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(qvel, reference["qvel"], rtol=0, atol=1e-6 * max(1.0, np.abs(reference["qvel"]).max()))
    np.testing.assert_allclose(thrust, reference["thrust"], rtol=0, atol=1e-12)
    assert np.abs(path[:, -1] - path[:, 0]).max() > 1e-3  # the worlds moved


def test_xla_rollout_matches_the_mjx_world(fused, worlds, reference):
    """The XLA form: 3 steps with the action held, against the reference's third step."""
    qpos = fused.rollout(*worlds, num_steps=3, backend="xla")[0]
    np.testing.assert_allclose(np.asarray(qpos), reference["path"][:, 2], rtol=0, atol=1e-10)


def test_components_of_one_world_equal_the_batch(fused, worlds):
    """The component step on scalar lanes (one world) equals its lane of the batched step (vmap-consistent)."""
    qpos, qvel, thrust, action, health = (np.asarray(x) for x in worlds)
    batch = fused.step_components(*(list(jnp.asarray(x.T)) for x in (qpos, qvel, thrust, action, health)))
    for k in (0, N - 1):
        one = fused.step_components(*([jnp.asarray(v) for v in x[k]] for x in (qpos, qvel, thrust, action, health)))
        for a, b in zip(one, batch):
            np.testing.assert_allclose(np.asarray([float(v) for v in a]), np.asarray([np.asarray(v)[k] for v in b]),
                                       rtol=0, atol=1e-13)


def test_bad_input_raises(world, fused, worlds):
    qpos, qvel, thrust, action, health = worlds
    with pytest.raises(ValueError, match="health"):
        fused.rollout(qpos, qvel, thrust, action, health.at[0, 0].set(1.5), 1)
    with pytest.raises(ValueError, match="qpos"):
        fused.rollout(qpos.at[0, 0].set(jnp.nan), qvel, thrust, action, health, 1)
    with pytest.raises(ValueError, match="action"):
        fused.rollout(qpos, qvel, thrust, action[:, :5], health, 1)
    with pytest.raises(ValueError, match="qvel"):
        fused.rollout(qpos, qvel[:-1], thrust, action, health, 1)
    with pytest.raises(ValueError, match="quaternion"):
        fused.rollout(qpos.at[0, 3:7].set(0.0), qvel, thrust, action, health, 1)
    with pytest.raises(ValueError, match="num_steps"):
        fused.rollout(qpos, qvel, thrust, action, health, 0)
    with pytest.raises(ValueError, match="backend"):
        fused.rollout(qpos, qvel, thrust, action, health, 1, backend="cuda")
    with pytest.raises(ValueError, match="at least one world"):
        fused.rollout(qpos[:0], qvel[:0], thrust[:0], action[:0], health[:0], 1)
    with pytest.raises(FloatingPointError, match="non-finite"):  # finite inputs, a state that overflows
        fused.rollout(qpos, qvel.at[1, 0].set(1e200), thrust, action, health, 3)
    with pytest.raises(ValueError, match="control step"):
        fused.episode(qpos, qvel, thrust, action[:, None][:, :0], health, 1)
    with pytest.raises(TypeError, match="model"):
        make_step(world)
    with pytest.raises(ValueError, match="actuated"):
        fused_arm_model(World(config=mjcf.WorldConfig(arm="locked", panel=False)))
    with pytest.raises(ValueError, match="health"):
        fused_arm_model(world, world.default_params().replace(health=jnp.full(5, -0.1)))
