"""The valve-reaching episode of vjax.sim.reach: the ECA kinematics it uses agree with the MJCF world at
any vehicle pose, its gap with MuJoCo C's geom distance, a hand-set policy touches the handle, the
reported contact and forces are the recorded physics (F/T = the contact force on
the gripper, quasi-static Newton), the F/T low-pass is the exact first-order filter (hand-made signals
with closed-form answers), the objective is the mean documented cost, and bad inputs raise
ValueError. float64, CPU. One batched episode program is compiled for
the module (2 policies x 2 worlds, 2 s, XLA's default optimisation: at level 0 this program runs
~600x slower); everything else is MuJoCo C or eager JAX.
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
    # XLA's defaults: optimisation level 0 saves ~30 % of this program's compile time but makes the MJX
    # contact episode ~600x slower to run (8 episodes of 0.5 s: 0.13 s -> 84 s on 2 loaded CPU cores)
    compiled = jax.jit(lambda th: reach.batch_episodes(world, th, params, scenarios, config, record=True)).lower(
        thetas).compile()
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
    the panel. Its raw peak F/T force exceeds the 30 N limit (the rigid contact's impact spike, one or two
    MuJoCo steps); success is decided on the low-passed force, which stays below the raw peak."""
    r = batch["result"]
    for w in range(2):  # calm and healthy; current, weak thruster and detection error
        good = _at(r, 0, w)
        assert good.finite and good.contact, (w, good.max_ft_force_n, good.min_gap_m)
        assert good.contact_time_s < HORIZON
        assert good.min_clearance_m > 0
        assert good.min_gap_m < 0  # the sphere pressed into the bar
        assert good.max_ft_force_n > batch["config"].force_limit_n  # the raw impact spike
        assert good.max_ft_filtered_n < good.max_ft_force_n
        assert good.success == (good.max_ft_filtered_n < batch["config"].force_limit_n)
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
        np.testing.assert_allclose(e.max_ft_force_n, tr["ft_peak"].max(), rtol=1e-12)
        assert e.max_ft_filtered_n >= tr["ft_filtered"].max() - 1e-9
        # |low-pass of x| <= (1 - (1 - w)^n) max |x| < max |x| for a filter started at 0
        assert e.max_ft_filtered_n < e.max_ft_force_n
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
                        + c.force_weight * max(0.0, e.max_ft_filtered_n / c.force_limit_n - 1.0)
                        + c.clearance_weight * max(0.0, -e.min_clearance_m))
            np.testing.assert_allclose(e.cost, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="compiles the MJX contact episode a second time (about 70 s on 2 CPU cores); "
                           "VJAX_SLOW_TESTS=1 runs it")
def test_objective_is_the_mean_episode_cost_over_worlds(batch, world):
    """reach_objective (what vjax.optim minimises) = the mean over the worlds of the batch's episode costs."""
    objective = reach.reach_objective(world, batch["params"], batch["scenarios"], batch["config"])
    np.testing.assert_allclose(np.asarray(objective(batch["thetas"])), batch["result"].cost.mean(axis=1), rtol=1e-9)


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="compiles the MJX contact episode a second time (about 70 s on 2 CPU cores); "
                           "VJAX_SLOW_TESTS=1 runs it")
def test_paired_episodes_are_the_batch_episodes(batch, world):
    """paired_episodes (policy i in world i: the experiment's one program) on the batch's P x W pairs gives the
    batch's results, pair by pair, with the pairing shuffled."""
    order = np.array([3, 0, 2, 1])  # pair (p, w) = divmod(order[i], 2)
    p_idx, w_idx = np.divmod(order, 2)
    take = lambda tree, idx: jax.tree.map(lambda x: jnp.asarray(x)[idx], tree)  # noqa: E731
    got = jax.device_get(reach.paired_episodes(world, batch["thetas"][p_idx], take(batch["params"], w_idx),
                                               take(batch["scenarios"], w_idx), batch["config"]))
    for i in range(4):
        expected = _at(batch["result"], p_idx[i], w_idx[i])
        for name in ("cost", "max_ft_filtered_n", "max_ft_force_n", "final_tip_distance_m", "contact_time_s"):
            np.testing.assert_allclose(getattr(got, name)[i], getattr(expected, name), rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------------- the F/T force measure
TAU = reach.ReachConfig().ft_filter_tau_s
DT = 0.01  # [s] the world's MuJoCo step


def test_lowpass_of_a_step_is_the_first_order_response():
    """A force step of height A from rest: the filter's output at sample n is A (1 - exp(-n dt / tau)), the
    continuous first-order response sampled (the discretisation is exact for a held input), on every
    channel; the magnitude of a 3-channel step (A, -A/2, 2A) is |(1, -1/2, 2)| A (1 - exp(-n dt / tau))."""
    n = np.arange(1, 301)
    amplitude = 12.5
    peak, filtered = reach.lowpass_peak(np.full(300, amplitude), DT, TAU)
    np.testing.assert_allclose(np.asarray(filtered)[:, 0], amplitude * (1 - np.exp(-n * DT / TAU)), rtol=1e-12)
    np.testing.assert_allclose(float(peak), amplitude * (1 - np.exp(-300 * DT / TAU)), rtol=1e-12)
    direction = np.array([1.0, -0.5, 2.0])
    peak3, filtered3 = reach.lowpass_peak(np.tile(amplitude * direction, (300, 1)), DT, TAU)
    np.testing.assert_allclose(np.asarray(filtered3), np.outer(amplitude * (1 - np.exp(-n * DT / TAU)), direction),
                               rtol=1e-12)
    np.testing.assert_allclose(float(peak3), np.linalg.norm(direction) * float(peak), rtol=1e-12)


def test_lowpass_passes_a_sustained_push_and_not_an_impact_spike():
    """A rectangular pulse of height H over m samples peaks at H (1 - exp(-m dt / tau)) after the filter: an
    impact spike of the size the rigid contact produces (150 N for 2 MuJoCo steps) passes as ~14 N, below the
    30 N limit, while a sustained 35 N push (2 s) is read as ~35 N, above it. The raw peaks are 150 and 35 N."""
    limit = reach.ReachConfig().force_limit_n
    spike = np.zeros(100)
    spike[10:12] = 150.0
    peak, _ = reach.lowpass_peak(spike, DT, TAU)
    np.testing.assert_allclose(float(peak), 150.0 * (1 - np.exp(-2 * DT / TAU)), rtol=1e-12)
    assert float(peak) < limit < spike.max()
    push = np.zeros(250)
    push[20:220] = 35.0
    peak_push, filtered = reach.lowpass_peak(push, DT, TAU)
    np.testing.assert_allclose(float(peak_push), 35.0 * (1 - np.exp(-200 * DT / TAU)), rtol=1e-12)
    assert float(peak_push) > limit
    # after the pulse the output decays as exp(-k dt / tau) from its peak
    k = np.arange(1, 31)
    np.testing.assert_allclose(np.asarray(filtered)[219 + k, 0], float(peak_push) * np.exp(-k * DT / TAU), rtol=1e-12)


def test_lowpass_weight_and_bad_signals():
    np.testing.assert_allclose(reach.lowpass_weight(0.05, 0.05 / np.log(1 / 0.8)), 0.2, rtol=1e-12)  # mission's 0.2
    with pytest.raises(ValueError, match="tau"):
        reach.lowpass_weight(0.01, 0.0)
    with pytest.raises(ValueError, match="dt"):
        reach.lowpass_weight(-0.01, 0.2)
    with pytest.raises(ValueError, match="signal"):
        reach.lowpass_peak(np.zeros((2, 3, 4)), DT, TAU)
    with pytest.raises(ValueError, match="signal"):
        reach.lowpass_peak(np.array([1.0, np.nan]), DT, TAU)
    with pytest.raises(ValueError, match="ft_filter_tau_s"):
        reach.ReachConfig(ft_filter_tau_s=0.0)


def test_experiment_wilson_interval_matches_scipy():
    """experiments/mjx_valve_reach's success interval is the Wilson score interval (scipy's binomtest)."""
    stats = pytest.importorskip("scipy.stats")
    from experiments.common import wilson_interval
    from experiments.mjx_valve_reach import random_currents

    for k, n in ((0, 18), (7, 18), (18, 18), (3, 40)):
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        np.testing.assert_allclose(wilson_interval(k, n), (ci.low, ci.high), atol=1e-12)
    # the test worlds' currents: the nominal horizontal speed times [0.5, 1.5], vertical kept
    nominal = np.array([-0.05, 0.10, 0.02])
    c = random_currents(jax.random.PRNGKey(3), 200, nominal)
    speed = np.hypot(c[:, 0], c[:, 1]) / np.hypot(nominal[0], nominal[1])
    assert speed.min() >= 0.5 and speed.max() <= 1.5 and np.ptp(speed) > 0.8
    np.testing.assert_allclose(c[:, 2], nominal[2])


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
