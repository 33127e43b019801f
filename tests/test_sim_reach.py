"""The valve-reaching episode of vjax.sim.reach: the ECA kinematics it uses agree with the MJCF world at
any vehicle pose, its gap with MuJoCo C's geom distance, a hand-set policy touches the handle, the
reported contact and forces are the recorded physics (F/T = the contact force on
the gripper, quasi-static Newton), the objective is the mean documented cost, and bad inputs raise
ValueError. float64, CPU. One batched episode program is compiled for
the module (2 policies x 2 worlds, 2 s); everything else is MuJoCo C or eager JAX.
"""

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vjax import arm
from vjax.sim import World, WorldConfig, frames, make_params_batch, mjcf, reach

pytestmark = pytest.mark.usefixtures("x64")
HORIZON = 2.0  # [s]
CURRENT = np.array([-0.05, 0.10, 0.0])  # [m/s] NED
HEALTH = np.array([1.0, 0.4, 1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def world(x64):
    return World(config=WorldConfig(arm="actuated", panel=True, timestep=0.01), substeps=5)


def good_theta():
    """A hand-set policy for a start 0.1 m short of the stand-off: the arm moves at once (arm_start = 0),
    aiming at the handle's centre; everything else nominal."""
    theta = np.zeros(reach.NUM_PARAMETERS)
    theta[reach.PARAMETER_NAMES.index("arm_start")] = -1.0
    return theta


def start_near(world, valve=2):
    """Start pose: 0.1 m south of the nominal stand-off of ``valve``."""
    data = mujoco.MjData(world.mj_model)
    mujoco.mj_kinematics(world.mj_model, data)
    handle = frames.FLIP @ data.geom(f"handle{valve + 1}").xpos
    start = handle + np.asarray(reach.ReachConfig().standoff_ned) - np.array([0.1, 0.0, 0.0])
    return np.concatenate([start, np.zeros(3)])


@pytest.fixture(scope="module")
def batch(world):
    """2 policies (good, nominal theta = 0 with the arm starting late) x 2 worlds (calm and healthy; current
    and a weak thruster, with a detection error), recorded."""
    config = reach.ReachConfig(horizon_s=HORIZON, hold_s=0.5)
    thetas = jnp.asarray(np.stack([good_theta(), np.zeros(reach.NUM_PARAMETERS)]))
    params = make_params_batch(world, 2, current_ned=jnp.asarray(np.stack([np.zeros(3), CURRENT])),
                               health=jnp.asarray(np.stack([np.ones(5), HEALTH])))
    start = np.stack([start_near(world), start_near(world)])
    scenarios = reach.ReachScenario(start_eta=jnp.asarray(start), valve=jnp.asarray([2, 2], jnp.int32),
                                    handle_error_m=jnp.asarray([[0.0, 0.0, 0.0], [0.005, -0.005, 0.0]]))
    # XLA's optimisation level 0 halves the CPU compile time of this one program (experiments.common)
    compiled = jax.jit(lambda th: reach.batch_episodes(world, th, params, scenarios, config, record=True)).lower(
        thetas).compile(compiler_options={"xla_backend_optimization_level": 0})
    result = jax.device_get(compiled(thetas))
    return dict(config=config, thetas=thetas, params=params, scenarios=scenarios, result=result)


def _at(tree, *index):
    return jax.tree.map(lambda a: np.asarray(a)[index], tree)


# --------------------------------------------------------------------------------- no MJX compile
def test_eca_tip_matches_the_mjcf_world_at_random_vehicle_poses(world):
    """vjax.arm's forward kinematics, placed by the vehicle pose (reach.tip_position_ned), is the MJCF's
    ``ee_tip`` site computed by MuJoCo C, at random vehicle poses and joint angles (tests/test_arm.py checks
    the identity pose only)."""
    m = world.mj_model
    data = mujoco.MjData(m)
    adr = [m.jnt_qposadr[m.joint(n).id] for n in mjcf.JOINT_NAMES]
    rng = np.random.default_rng(0)
    for _ in range(6):
        eta = np.concatenate([rng.normal(size=3), rng.uniform(-0.6, 0.6, 2), rng.uniform(-np.pi, np.pi, 1)])
        q = rng.uniform(arm.LOWER[:3], arm.UPPER[:3])
        q = np.append(q, rng.uniform(-3, 3))
        data.qpos[:] = 0.0
        data.qpos[:7] = np.asarray(frames.eta_to_qpos(jnp.asarray(eta)))
        data.qpos[adr] = q
        mujoco.mj_kinematics(m, data)
        np.testing.assert_allclose(np.asarray(reach.tip_position_ned(eta, q)), frames.FLIP @ data.site("ee_tip").xpos,
                                   atol=1e-10)


def test_handle_gap_is_mujocos_geom_distance(world):
    """reach.handle_gap (sphere to capsule, closed form) against mj_geomDistance at tip positions around
    the handle: in front, past its end, beside the bar and penetrating."""
    m = world.mj_model
    data = mujoco.MjData(m)
    mujoco.mj_kinematics(m, data)
    folded = np.array(world.config.folded_arm)
    adr = [m.jnt_qposadr[m.joint(n).id] for n in mjcf.JOINT_NAMES]
    handle = data.geom("handle3")
    rng = np.random.default_rng(1)
    offsets = [np.array([-0.05, 0.0, 0.0]), np.array([-0.02, 0.09, 0.0]), np.array([0.0, 0.03, -0.04]),
               np.array([-0.02, 0.0, 0.0])] + [rng.normal(scale=0.05, size=3) for _ in range(4)]
    for offset in offsets:
        # place the vehicle so that the folded arm's tip sits at handle + offset (MuJoCo axes)
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0
        data.qpos[adr] = folded
        mujoco.mj_kinematics(m, data)
        data.qpos[:3] = handle.xpos + offset - data.site("ee_tip").xpos
        mujoco.mj_kinematics(m, data)
        expected = reach.mujoco_geom_gap(world, data.qpos, 2)
        got = reach.handle_gap(jnp.asarray(data.site("ee_tip").xpos), jnp.asarray(handle.xpos),
                               jnp.asarray(handle.xmat.reshape(3, 3)))
        np.testing.assert_allclose(float(got), expected, atol=1e-9)


def test_allocation_realises_the_requested_wrench(world):
    """B (A w) = (X, Y, Z, 0, M, N) for the allocation A of reach.allocation_matrix (roll is passive: B's K row
    is zero), so the policy's wrench reaches the vehicle unchanged when no thruster saturates."""
    a = reach.allocation_matrix(world)
    b = np.asarray(world.vehicle.configuration, float)
    rng = np.random.default_rng(2)
    for _ in range(3):
        w = rng.normal(size=5)
        np.testing.assert_allclose(b @ (a @ w), np.array([w[0], w[1], w[2], 0.0, w[3], w[4]]), atol=1e-12)


# ------------------------------------------------------------------------ the compiled episodes
def test_policy_with_the_arm_moving_at_once_touches_the_handle(batch):
    """The hand-set policy reaches the handle (contact >= 1 N) within 2 s in both worlds, the hull clear of
    the panel. Its peak F/T force exceeds the 30 N limit (the impact of the arm, backed by the vehicle, on
    the handle): it is not a success, which is what the search has to fix."""
    r = batch["result"]
    for w in range(2):  # calm and healthy; current, weak thruster and detection error
        good = _at(r, 0, w)
        assert good.finite and good.contact, (w, good.max_ft_force_n, good.min_gap_m)
        assert good.contact_time_s < HORIZON
        assert good.min_clearance_m > 0
        assert good.min_gap_m < 0  # the sphere pressed into the bar
        assert good.success == (good.max_ft_force_n < batch["config"].force_limit_n)
    # The nominal policy's arm waits 2 s (arm_start = 0 means the middle of [0, 4] s): no contact within 2 s.
    late = _at(r, 1, 0)
    assert not late.contact and not late.success and late.min_gap_m > 0.05


def test_reported_contact_and_forces_are_the_recorded_physics(batch, world):
    r = batch["result"]
    config = batch["config"]
    pressed = 0
    for w in range(2):
        e = _at(r, 0, w)
        tr = e.trajectory
        np.testing.assert_allclose(e.max_contact_force_n, tr["contact_force"].max(), rtol=1e-12)
        assert e.contact == (tr["contact_force"] >= config.contact_threshold_n).any()
        first = np.argmax(tr["contact_force"] >= config.contact_threshold_n)
        assert tr["time"][first] - world.dt - 1e-9 <= e.contact_time_s <= tr["time"][first] + 1e-9
        assert e.max_ft_force_n >= np.linalg.norm(tr["ft"][:, :3], axis=1).max() - 1e-9
        # Quasi-static contact at the end: the F/T sensor (wrist on gripper, site frame) balances the contact
        # force on the end-effector; the neutrally buoyant 0.1 kg gripper's inertia and drag are small.
        final = tr["final"]
        contact_in_site = final["ft_rotation"].T @ final["contact_force_world"]
        if np.linalg.norm(contact_in_site) > 2.0:  # in contact at the end
            pressed += 1
            np.testing.assert_allclose(final["ft"][:3], -contact_in_site, atol=0.02 * np.linalg.norm(contact_in_site))
        # The final gap and tip distance are MuJoCo C's at the measured state.
        qpos = final["qpos"]
        np.testing.assert_allclose(e.final_gap_m, reach.mujoco_geom_gap(world, qpos, 2), atol=1e-9)
        data = mujoco.MjData(world.mj_model)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(world.mj_model, data)
        np.testing.assert_allclose(e.final_tip_distance_m,
                                   np.linalg.norm(data.site("ee_tip").xpos - data.geom("handle3").xpos), atol=1e-9)
    assert pressed >= 1  # the force balance was checked on at least one world


def test_episode_cost_is_the_documented_sum(batch, world):
    """The episode cost is the documented sum of the gap, miss, force and clearance terms."""
    r = batch["result"]
    c = batch["config"]
    hold = int(round(c.hold_s / world.dt))
    for p in range(2):
        for w in range(2):
            e = _at(r, p, w)
            gap = np.maximum(e.trajectory["gap"][-hold:], 0.0).mean()
            expected = (gap + c.miss_penalty * (not e.contact)
                        + c.force_weight * max(0.0, e.max_ft_force_n / c.force_limit_n - 1.0)
                        + c.clearance_weight * max(0.0, -e.min_clearance_m))
            np.testing.assert_allclose(e.cost, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="compiles the MJX contact episode a second time (about 70 s on 2 CPU cores); "
                           "VJAX_SLOW_TESTS=1 runs it")
def test_objective_is_the_mean_episode_cost_over_worlds(batch, world):
    """reach_objective (what vjax.optim minimises) = the mean over the worlds of the batch's episode costs."""
    objective = reach.reach_objective(world, batch["params"], batch["scenarios"], batch["config"])
    np.testing.assert_allclose(np.asarray(objective(batch["thetas"])), batch["result"].cost.mean(axis=1), rtol=1e-9)


# ----------------------------------------------------------------------------------- bad inputs
def test_bad_inputs_raise_value_errors(world):
    params = world.default_params()
    theta = jnp.zeros(reach.NUM_PARAMETERS)
    scenario = reach.default_scenario(world)
    with pytest.raises(ValueError, match="theta"):
        reach.reach_episode(world, jnp.zeros(3), params, None, scenario)
    with pytest.raises(ValueError, match="theta"):
        reach.reach_episode(world, jnp.full(reach.NUM_PARAMETERS, 1.5), params, None, scenario)
    with pytest.raises(ValueError, match="theta"):
        reach.reach_episode(world, theta.at[0].set(jnp.nan), params, None, scenario)
    with pytest.raises(ValueError, match="theta"):
        reach.reach_episode(world, jnp.zeros((2, reach.NUM_PARAMETERS)), params, None, scenario)
    with pytest.raises(ValueError, match="scenario.valve"):
        reach.default_scenario(world, valve=4)
    with pytest.raises(ValueError, match="scenario.start_eta"):
        reach.default_scenario(world, start_eta=jnp.zeros(5))
    with pytest.raises(ValueError, match="scenario.start_eta"):
        reach.default_scenario(world, start_eta=jnp.array([30.0, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="health"):
        reach.reach_episode(world, theta, params.replace(health=jnp.full(5, 1.2)), None, scenario)
    with pytest.raises(ValueError, match="horizon_s"):
        reach.reach_episode(world, theta, params, reach.ReachConfig(horizon_s=0.123), scenario)
    with pytest.raises(ValueError, match="force_limit_n"):
        reach.ReachConfig(force_limit_n=-1.0)
    with pytest.raises(ValueError, match="hold_s"):
        reach.ReachConfig(horizon_s=1.0, hold_s=2.0)
    with pytest.raises(ValueError, match="world"):
        reach.reach_episode(World(config=WorldConfig(arm="locked", panel=True)), theta, params, None, scenario)
    batch_params = make_params_batch(world, 2)
    with pytest.raises(ValueError, match="scenarios"):
        reach.reach_objective(world, batch_params, reach.make_scenarios(world, jax.random.PRNGKey(0), 3))
    with pytest.raises(ValueError, match="valves"):
        reach.make_scenarios(world, jax.random.PRNGKey(0), 2, valves=(5,))
    with pytest.raises(ValueError, match="thetas"):
        reach.batch_episodes(world, theta, batch_params, reach.make_scenarios(world, jax.random.PRNGKey(0), 2))


def test_decode_maps_the_box_to_the_documented_ranges():
    config = reach.ReachConfig()
    lo = reach.decode(jnp.full(reach.NUM_PARAMETERS, -1.0), config)
    hi = reach.decode(jnp.full(reach.NUM_PARAMETERS, 1.0), config)
    mid = reach.decode(jnp.zeros(reach.NUM_PARAMETERS), config)
    np.testing.assert_allclose(mid["standoff_ned"], config.standoff_ned)
    np.testing.assert_allclose(hi["standoff_ned"] - lo["standoff_ned"], 2 * config.standoff_range_m)
    np.testing.assert_allclose(float(hi["kp_position"] / lo["kp_position"]), np.exp(2 * config.log_gain_range))
    np.testing.assert_allclose(float(mid["kp_position"]), config.kp_position)
    assert float(lo["arm_start_s"]) == 0.0 and float(hi["arm_start_s"]) == pytest.approx(config.arm_start_max_s)
    np.testing.assert_allclose(hi["aim_ned"] - lo["aim_ned"], 2 * config.aim_range_m)
