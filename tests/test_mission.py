"""The complete mission (vjax.mission, issue 12): the RFDM-to-DMP link of the 8-DoF skill learned from
the world's demonstrations, and complete MJX missions (one compiled program, 2 trials: a free valve that
must be turned, a blocked valve that must be reported). What tests/test_closed_loop.py already covers
(the 3-D reaching skill's +1/-1 and the RFDM loop's gradient) is not repeated; tests/test_force_control.py
covers eq. 2 on a mass-spring wall, here it is checked on the panel in the MJX world."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import arm
from vjax.dmp.rollout import initial_state
from vjax.fuzzy import rfdm
from vjax.fuzzy.tsk import from_vector, to_vector
from vjax.mission import execution, layer1, layer2, plant, strategic
from vjax.mission import mission as M
from vjax.mission import operational as op
from vjax.mission import recovery as R


@pytest.fixture(scope="module")
def skill():
    model, times, poses = layer1.recorded_skill()
    return model, poses


def _skill_path(model, start, decisions, dt=0.05):
    state = initial_state(model, start)

    def body(s, r):
        s = layer2.advance_skill(model, s, r, dt, jnp.ones((), bool))
        return s, (s.position, s.phase)

    return jax.lax.scan(body, state, decisions)


def test_decision_minus_one_retracts_along_the_8dof_path(skill):
    model, poses = skill
    start = jnp.asarray(poses[0, 0])
    n = 200
    # one scan: its first n steps (+1) are the forward path, the same computation as a separate n-step scan
    back_state, (back, phases) = _skill_path(model, start, jnp.concatenate([jnp.ones(n), -jnp.ones(n)]))
    forward, forward_phase = back[:n], phases[n - 1]
    # +1 advanced: the tip got near the handle (valve-frame origin), far from the start
    assert float(jnp.linalg.norm(forward[-1, 4:7])) < 0.5 * float(jnp.linalg.norm(start[4:7]))
    # -1 comes back along the path: each retracting point lies near the forward path
    fwd = np.asarray(forward[:, 4:7])
    ret = np.asarray(back[n + 20:, 4:7])
    gaps = np.min(np.linalg.norm(ret[:, None] - fwd[None], axis=-1), axis=1)
    assert gaps.max() < 0.05, gaps.max()
    assert float(back_state.phase) > float(forward_phase) * 5  # the phase ran backward


def test_rfdm_driven_skill_is_differentiable(skill):
    model, poses = skill
    start = jnp.asarray(poses[0, 0])
    base = rfdm.rfdm2_untuned()
    theta0 = to_vector(base)
    move = 0.3 + 0.2 * jnp.sin(jnp.linspace(0, 6, 80))

    def loss(theta):
        p2 = from_vector(theta, rfdm.RFDM2_RULES)

        def body(s, m):
            r = layer2.decide(p2, rfdm.rfdm3_untuned(), layer2.rfdm2_inputs(m, 0.2), jnp.zeros(3), False, True)
            return layer2.advance_skill(model, s, r, 0.05, jnp.ones((), bool)), None

        final, _ = jax.lax.scan(body, initial_state(model, start), move)
        return jnp.sum(final.position[4:7] ** 2)

    g = jax.jit(jax.grad(loss))(theta0)
    direction = jnp.zeros_like(theta0).at[-3].set(1.0)  # the Forward output constant
    eps = 1e-2
    plus, minus = jax.jit(jax.vmap(loss))(jnp.stack([theta0 + eps * direction, theta0 - eps * direction]))
    fd = (plus - minus) / (2 * eps)  # both points in one compiled program (CI time)
    assert np.isfinite(np.asarray(g)).all()
    np.testing.assert_allclose(float(g @ direction), float(fd), rtol=0.05, atol=1e-5)
    assert abs(float(fd)) > 1e-4  # the output constant moves the skill


@pytest.fixture(scope="module")
def runs(skill):
    """4 missions of 60 s on valve 1, recorded: the program notebooks/05_complete_mission.ipynb runs (its config
    ``valve_mission.mission_config((1,), 60.0, record=True)``, 4 trials, the same skill and RFDMs), so that JAX's
    compilation cache of the test session (tests/conftest.py) compiles it once for both."""
    model, _ = skill
    config = M.MissionConfig(valves=(1,), horizon_s=60.0, record=True)
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    base = jax.vmap(lambda k: M.sample_conditions(k, config))(keys)
    # trial 0: free valve 1, calm panel; trial 1: valve 1 blocked; trial 2: free valve 1 under the nominal
    # disturbance (half the maximum oscillation at trial 0's frequency, 10 % camera drop-outs, 5 cm/s current);
    # trial 3: as trial 0 from its own start pose
    cond = base._replace(locked=jnp.array([[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], jnp.float32),
                         oscillation_m=jnp.array([0.0, 0.0, 0.5 * config.oscillation_max_m, 0.0]),
                         oscillation_hz=jnp.full(4, base.oscillation_hz[0]),
                         dropout=jnp.array([0.0, 0.0, 0.1, 0.0]),
                         current_ned=jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                         friction_nm=jnp.broadcast_to(base.friction_nm[0], (4, 4)))
    out = M.missions(keys, config, model, rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned(), cond)
    return config, jax.tree.map(np.asarray, out)


def test_a_complete_mission_turns_the_valve(runs):
    config, out = runs
    assert bool(out.success[0]), M.CAUSES[int(out.cause[0])]
    assert int(out.valves_turned[0]) == 1
    tr = out.trace
    turned = tr["valve_angle"][0][tr["mode"][0] == op.RETRACT]
    assert turned.max() >= 0.95 * config.turn_angle_rad


def test_closest_approach_is_the_smallest_tip_to_handle_distance_of_the_mission(runs):
    _, out = runs
    tr = out.trace
    for i in range(len(out.success)):
        live = tr["mode"][i] != op.DONE  # the steps before the mission ended (frozen after)
        gaps = np.linalg.norm(tr["p_true"][i][live], axis=-1)
        assert float(out.closest_m[i]) <= gaps[0] + 1e-6
        # the minimum over the steps, or the final state's gap (not in the trace) when that is smaller
        assert float(out.closest_m[i]) <= gaps.min() + 1e-6 and float(out.closest_m[i]) >= gaps.min() - 0.02
    assert float(out.closest_m[0]) < 0.035  # the turned valve was grasped (the capture radius)


def test_a_blocked_valve_is_reported_not_forced(runs):
    config, out = runs
    assert not bool(out.success[1])
    assert M.CAUSES[int(out.cause[1])] == "blocked_valve"
    assert int(out.valves_blocked[1]) == 1 and bool(out.blocked_correct[1])
    assert int(out.retries[1]) == config.max_retries
    assert np.linalg.norm(out.trace["wrench_f"][1][:, :3], axis=-1).max() < config.force_limit_n


def test_gamma_is_eq3_on_the_filtered_wrench_with_the_torque_about_the_valve_axis(runs):
    config, out = runs
    assert config.gamma_bending_weight == 0.0  # the default: |T| is the torque about the valve (NED x) axis
    tr = out.trace
    wrench = tr["wrench_f"].astype(np.float64)
    expected = (np.linalg.norm(wrench[..., :3], axis=-1) + config.beta * np.abs(wrench[..., 3])) / config.force_max_n
    np.testing.assert_allclose(tr["gamma"], expected, rtol=1e-4, atol=1e-5)
    # the blocked valve saturates the grasp torque about its axis: its term alone brings gamma above 0.9 (1 unfiltered)
    turn = tr["mode"][1] == op.TURN
    assert turn.any() and (config.beta * np.abs(wrench[1][turn, 3]) / config.force_max_n).max() > 0.9


def test_hybrid_force_law_holds_the_commanded_force_on_the_panel(runs):
    config, out = runs
    tr = out.trace
    contact = (tr["mode"][0] == op.PUSH) | (tr["mode"][0] == op.TURN)
    t = tr["time"][0][contact]
    settled = contact.copy()
    settled[contact] = t >= t.min() + 0.5  # after the impact
    force = tr["normal_force"][0][settled]
    assert settled.sum() >= 20
    assert abs(force.mean() - config.desired_force_n) < 0.25 * config.desired_force_n, force.mean()
    assert np.linalg.norm(tr["wrench_f"][0][:, :3], axis=-1).max() < config.force_limit_n


def test_a_mission_under_the_nominal_disturbance_turns_the_valve(runs):
    config, out = runs
    assert bool(out.success[2]), M.CAUSES[int(out.cause[2])]
    tr = out.trace
    assert tr["movement"][2][tr["active"][2]].mean() > tr["movement"][0][tr["active"][0]].mean()
    # the valve is turned by the desired angle from where it was, not by a full angle per attempt: an aborted
    # partial turn is completed by the retry (before the fix, 4 attempts over-turned it to 4.75 rad and timed out)
    angle = tr["valve_angle"][2][tr["active"][2] | (tr["mode"][2] == op.RETRACT)]
    assert 0.95 * config.turn_angle_rad <= angle.max() < 1.25 * config.turn_angle_rad, angle.max()
    # and layer 2 lets the free valve be turned at the first grasp (at abort_threshold -0.6 it aborted it)
    assert int(out.retries[2]) == 0


def test_abort_threshold_separates_a_blocked_valve_from_a_free_turn():
    """The untuned RFDM-3 at the grasp: the saturated torque of a blocked valve is below the abort threshold, the
    steady wrench of turning a valve of mid-range friction (push F_des, torque friction + damping * roll rate)
    above it, for the movements read near the valve (0-0.3)."""
    config = M.MissionConfig()
    p2, p3 = rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()
    world = plant.make_world(config.timestep, config.substeps)
    damping = float(world.default_params().valve_damping_nms[config.valves[0]])  # [N m s/rad]
    friction = 0.5 * sum(config.friction_range_nm)
    free_torque = friction + damping * config.roll_rate
    dist = 0.035 / config.distance_scale  # the tip on the handle

    def r(gamma, move):
        inputs3 = layer2.rfdm3_inputs(dist, move, gamma)
        return float(layer2.decide(p2, p3, jnp.zeros(2), inputs3, True, True))

    blocked = (config.desired_force_n + config.beta * config.grasp_torque_max_nm) / config.force_max_n
    free = (config.desired_force_n + config.beta * free_torque) / config.force_max_n
    for move in (0.0, 0.1, 0.2, 0.3):
        assert r(blocked, move) < config.abort_threshold < r(free, move), (move, r(blocked, move), r(free, move))


def test_calm_panel_reads_small_relative_movement(runs):
    """The movement input is the valve's velocity as the robot sees it: on a calm panel only estimate noise."""
    config, out = runs
    tr = out.trace
    approach = tr["active"][0] & (tr["mode"][0] == op.APPROACH)
    assert np.median(tr["movement"][0][approach]) < 0.2


def test_bad_inputs_raise_before_anything_is_compiled(skill):
    """Every entry point checks its inputs before jit: the key(s), the skill's dimension, the RFDMs, the
    config's values and the conditions' shapes and ranges (health in [0, 1], no NaN)."""
    model, _ = skill
    config = M.MissionConfig()
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    cond = jax.vmap(lambda k: M.sample_conditions(k, config))(keys)
    r2, r3 = rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()
    with pytest.raises(ValueError, match="conditions.health"):
        M.missions(keys, config, model, r2, r3, cond._replace(health=cond.health.at[0, 1].set(1.5)))
    with pytest.raises(ValueError, match="conditions.friction_nm"):
        M.missions(keys, config, model, r2, r3, cond._replace(friction_nm=cond.friction_nm.at[1, 0].set(np.nan)))
    with pytest.raises(ValueError, match="conditions.current_ned"):
        M.missions(keys, config, model, r2, r3, cond._replace(current_ned=cond.current_ned[:, :2]))
    with pytest.raises(ValueError, match=r"conditions.start_eta: expected shape \(2, 6\)"):  # one trial for 2 keys
        M.lower_missions(keys, config, model, r2, r3, jax.tree.map(lambda x: x[0], cond))
    with pytest.raises(ValueError, match="rfdm2"):
        M.mission(keys[0], config, model, r3, r3)
    f = R.NUM_FEATURES
    with pytest.raises(ValueError, match=rf"recovery_weights: expected shape \(2, {f}\) or \(2, 2, {f}\)"):
        M.missions(keys, config, model, r2, r3, cond, np.zeros((3, 2, f)))
    with pytest.raises(ValueError, match="recovery_weights: expected finite"):
        M.mission(keys[0], config, model, r2, r3, recovery_weights=np.full((2, f), np.nan))
    with pytest.raises(ValueError, match="valves"):
        M.MissionConfig(valves=(7,))
    with pytest.raises(ValueError, match="dropout_max"):
        M.MissionConfig(dropout_max=1.5)
    with pytest.raises(ValueError, match="gamma_bending_weight"):
        M.MissionConfig(gamma_bending_weight=-0.5)
    with pytest.raises(ValueError, match="turn_yaw_tolerance_rad"):
        M.MissionConfig(turn_yaw_tolerance_rad=0.0)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="ekf_velocity_std"):
            M.MissionConfig(ekf_velocity_std=bad)
    for bad in (-0.5, 0.1, float("nan"), float("-inf")):  # 0.1 s: shorter than the camera period (0.2 s)
        with pytest.raises(ValueError, match="ekf_gap_aid_s"):
            M.MissionConfig(ekf_gap_aid_s=bad)
    assert M.MissionConfig(ekf_gap_aid_s=float("inf")).ekf_gap_aid_s == float("inf")  # never: the 2012 filter
    with pytest.raises(ValueError, match="ekf_gate_reset"):  # rejections in a row: an int >= 0 (0: never restart)
        M.MissionConfig(ekf_gate_reset=-1)
    for bad in (1.5, True):
        with pytest.raises(TypeError, match="ekf_gate_reset"):
            M.MissionConfig(ekf_gate_reset=bad)
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="ekf_gap_velocity_std"):
            M.MissionConfig(ekf_gap_velocity_std=bad)
    with pytest.raises(ValueError, match="batch_size"):
        M.missions(keys, config, model, r2, r3, cond, batch_size=0)


def test_the_turn_waits_for_the_push_time_and_the_heading_along_the_valve_axis():
    ready = jax.jit(op.ready_to_turn)
    assert bool(ready(True, 1.5, 1.5, 0.1, 0.2))
    assert not bool(ready(True, 1.4, 1.5, 0.1, 0.2))  # pushed too briefly
    assert not bool(ready(False, 3.0, 1.5, 0.0, 0.2))  # no contact
    assert not bool(ready(True, 3.0, 1.5, -0.25, 0.2)) and not bool(ready(True, 3.0, 1.5, 0.25, 0.2))  # off the axis
    # the mission wraps the error: a heading 2 pi away is on the axis
    assert bool(ready(True, 3.0, 1.5, execution.wrap(jnp.asarray(2 * np.pi - 0.05)), 0.2))
    with pytest.raises(ValueError, match="tolerance_rad"):
        op.ready_to_turn(True, 3.0, 1.5, 0.0, 0.0)
    with pytest.raises(ValueError, match="push_s"):
        op.ready_to_turn(True, 3.0, -1.0, 0.0, 0.2)


def test_rate_limit_scales_the_joint_rates_and_keeps_the_tip_direction():
    """eq. 11 with the rate limit: a lateral correction far above the limit is slowed down, not turned (a per-joint
    clip of the same rates moves the tip off the commanded direction: the contact hold pulled the tip back)."""
    gains = execution.Gains()
    q = jnp.asarray(plant.GRASP_ARM, jnp.float32)
    tip = plant.arm_tip_body(q)
    target = tip + jnp.array([0.0, 0.06, 0.10], jnp.float32)
    kp, dt = 20.0, 0.05
    _, qd = execution.arm_targets(gains, q, tip, target, jnp.zeros(3), 0.0, dt, kp=kp)
    jac = jax.jacfwd(plant.arm_tip_body)(q)[:, :3]
    xdot = kp * (target - tip)
    cosine = lambda a, b: float(a @ b / (jnp.linalg.norm(a) * jnp.linalg.norm(b)))  # noqa: E731
    np.testing.assert_allclose(float(jnp.max(jnp.abs(qd[:3]))), gains.arm_rate_limit, rtol=1e-5)
    assert cosine(jac @ qd[:3], xdot) > 0.9999
    exact = jnp.linalg.solve(jac, xdot)  # the unlimited rates, clipped joint by joint
    clipped = jnp.clip(exact, -gains.arm_rate_limit, gains.arm_rate_limit)
    assert float(jnp.max(jnp.abs(exact))) > 2 * gains.arm_rate_limit  # the case needs the limit
    assert cosine(jac @ clipped, xdot) < 0.99  # what the clip would have done


def test_joint_margin_keeps_the_servo_targets_inside_the_stops():
    """MissionConfig.joint_margin_rad: eq. 11's limits ``margin`` inside the ECA's stops. A tip command that drives
    the shoulder (joint 2) outward from 0.02 rad below its stop lands on the stop without a margin and on the stop
    minus the margin with one (pulled inside when already past it); every finite limit is kept; margin 0 is the
    default call."""
    gains = execution.Gains()
    lower, upper = np.asarray(arm.LOWER, np.float32), np.asarray(arm.UPPER, np.float32)
    q = jnp.asarray(plant.GRASP_ARM, jnp.float32).at[1].set(upper[1] - 0.02)
    tip = plant.arm_tip_body(q)
    outward = jax.jacfwd(plant.arm_tip_body)(q)[:, 1]  # the tip's motion for joint 2 increasing
    target = tip + 0.2 * outward / jnp.linalg.norm(outward)
    args = (gains, q, tip, target, jnp.zeros(3), 0.0, 0.05)
    plain, _ = execution.arm_targets(*args)
    np.testing.assert_array_equal(np.asarray(execution.arm_targets(*args, margin=0.0)[0]), np.asarray(plain))
    np.testing.assert_allclose(float(plain[1]), upper[1], atol=1e-6)
    for margin in (0.05, 0.1):
        kept, _ = jax.jit(execution.arm_targets, static_argnums=(0, 6))(*args, margin=margin)
        np.testing.assert_allclose(float(kept[1]), upper[1] - margin, atol=1e-6)
        finite = np.isfinite(lower)
        assert np.all(np.asarray(kept)[finite] >= lower[finite] + margin - 1e-6)
        assert np.all(np.asarray(kept)[finite] <= upper[finite] - margin + 1e-6)
    for bad in (-0.01, 0.6, float("nan")):
        with pytest.raises(ValueError, match="joint_margin_rad"):
            M.MissionConfig(joint_margin_rad=bad)
        with pytest.raises(ValueError, match="margin"):
            execution.arm_targets(*args, margin=bad)


def test_grip_force_holds_laterally_and_resists_only_a_pull_off():
    k, c, fmax, gx = 1000.0, 60.0, 30.0, -0.031
    v = jnp.array([-0.01, 0.0, 0.02])
    behind = execution.grip_force(jnp.array([gx - 0.01, 0.004, -0.003]), v, gx, k, c, fmax)
    np.testing.assert_allclose(np.asarray(behind), [k * 0.01 + c * 0.01, -k * 0.004, k * 0.003 - c * 0.02], rtol=1e-5)
    ahead = execution.grip_force(jnp.array([gx + 0.005, 0.004, 0.0]), jnp.zeros(3), gx, k, c, fmax)
    np.testing.assert_allclose(np.asarray(ahead), [0.0, -k * 0.004, 0.0], atol=1e-6)  # pushing: the contact's
    lateral_only = execution.grip_force(jnp.array([gx - 0.01, 0.004, 0.0]), jnp.zeros(3), gx, k, c, fmax, 0.0)
    assert float(lateral_only[0]) == 0.0
    slip = execution.grip_force(jnp.array([gx - 0.05, 0.03, 0.0]), jnp.zeros(3), gx, k, c, fmax)
    np.testing.assert_allclose(float(jnp.linalg.norm(slip)), fmax, rtol=1e-5)
    np.testing.assert_allclose(float(slip[0] / slip[1]), -0.05 / 0.03, rtol=1e-5)  # saturated along the spring


def test_next_valve_moves_the_skill_and_the_estimates_into_the_new_valves_frame():
    """At a valve switch the tip-to-valve estimates become tip - new handle (the persistent-autonomy run lost the
    handle when the EKF stayed in the previous valve's frame); the velocities, yaw and roll are unchanged."""
    handles = np.asarray(plant.valve_handles_ned(plant.make_world()), np.float32)
    old, new = handles[1], handles[2]
    tip = np.array([4.1, -0.2, 3.3], np.float32)
    p_hat = (tip - old + np.array([0.01, -0.02, 0.005])).astype(np.float32)  # an estimate with its error
    mean = jnp.concatenate([jnp.asarray(p_hat), jnp.array([0.1, -0.05, 0.02, 0.0, 0.0, 0.0])])
    raw_p = jnp.asarray(tip - old)
    position = jnp.array([-1.2, 0.1, 0.3, 0.05, -0.3, 0.02, 0.01, 0.4])
    step = jax.jit(strategic.to_next_valve_frame)
    pos1, mean1, raw1, p1 = step(True, jnp.asarray(new - old), position, mean, raw_p, jnp.asarray(p_hat))
    error = p_hat - (tip - old)
    np.testing.assert_allclose(np.asarray(p1), tip - new + error, atol=1e-6)
    np.testing.assert_allclose(np.asarray(mean1[:3]), tip - new + error, atol=1e-6)
    np.testing.assert_allclose(np.asarray(raw1), tip - new, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(mean1[3:]), np.asarray(mean[3:]))  # velocities unchanged
    moved = np.asarray(position) - np.asarray(pos1)
    np.testing.assert_allclose(moved[[0, 1, 2]], new - old, atol=1e-6)
    np.testing.assert_allclose(moved[[4, 5, 6]], new - old, atol=1e-6)
    assert moved[3] == 0.0 and moved[7] == 0.0  # yaw and wrist roll in the valve frame unchanged
    same = step(False, jnp.asarray(new - old), position, mean, raw_p, jnp.asarray(p_hat))
    for a, b in zip(same, (position, mean, raw_p, p_hat)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_next_valve_frame_rejects_wrong_shapes():
    good = dict(finished=True, shift=jnp.zeros(3), dmp_position=jnp.zeros(8), mean=jnp.zeros(9), raw_p=jnp.zeros(3),
                p_hat=jnp.zeros(3))
    for name, bad in (("shift", jnp.zeros(2)), ("dmp_position", jnp.zeros(7)), ("mean", jnp.zeros(2)),
                      ("raw_p", jnp.zeros((3, 1))), ("p_hat", jnp.zeros(4))):
        with pytest.raises(ValueError, match=name):
            strategic.to_next_valve_frame(**dict(good, **{name: bad}))


def test_traced_recovery_switch_selects_the_health_aware_allocation():
    world = plant.make_world()
    health = jnp.array([1.0, 0.0, 1.0, 1.0, 1.0])
    wrench = jnp.array([12.0, -3.0, 5.0, 1.5])
    b = np.asarray(world.vehicle.configuration)[[0, 1, 2, 5]]
    f = jax.jit(lambda flag: execution.allocate(world.vehicle.configuration, wrench, health, flag))
    np.testing.assert_allclose(np.asarray(f(1.0)), np.linalg.pinv(b * np.asarray(health)) @ np.asarray(wrench),
                               rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(f(0.0)), np.linalg.pinv(b) @ np.asarray(wrench), rtol=1e-4, atol=1e-5)
    assert abs(float(f(1.0)[1])) < 1e-5  # the broken thruster is not commanded


def test_ablation_switches_are_traced_and_share_the_compiled_program(skill, runs):
    """use_rfdm / use_ekf / use_force_control / recovery are traced: flipping all of them runs the fixture's program
    (no new compile), and the trace shows what each removes: the decision is 1 outside the retract (no RFDM), the
    estimate is the last camera sample (no EKF)."""
    model, _ = skill
    config, _ = runs
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    cond = jax.vmap(lambda k: M.sample_conditions(k, config))(keys)
    compiled = M._missions_jit._cache_size()
    flipped = M.MissionConfig(horizon_s=config.horizon_s, record=True, use_rfdm=False, use_ekf=False,
                              use_force_control=False, recovery=True)
    out = jax.tree.map(np.asarray, M.missions(keys, flipped, model, rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned(), cond))
    assert M._missions_jit._cache_size() == compiled
    tr = out.trace
    live = np.concatenate([np.ones((4, 1), bool), np.diff(tr["time"], axis=1) > 0], axis=1)  # before each trial ended
    np.testing.assert_array_equal(tr["decision"][live & (tr["mode"] != op.RETRACT)], 1.0)
    assert (tr["mode"] == op.PUSH).any(axis=1).all()  # every trial reached the valve
    for i in range(4):
        assert tr["received"][i][live[i]].sum() > 20
        last = np.maximum.accumulate(np.where(tr["received"][i], np.arange(tr["received"].shape[1]), -1))
        k = np.nonzero(live[i] & (last >= 0))[0]
        np.testing.assert_allclose(tr["p_hat"][i][k], tr["camera"][i][last[k]], atol=1e-6)


def test_recovery_weights_are_a_per_trial_input_of_the_compiled_program(skill, runs):
    """``recovery_weights (N, 2, F)`` reach each trial's thrusters (thruster 1 broken, ``recovery`` 1, still water):
    zero gains leave thrusters 0 and 4 idle, so the vehicle cannot move horizontally, while the stored policy's gains
    move it; two trials with the same weights and conditions agree, and no new program is compiled."""
    from vjax.mission import recovery
    model, _ = skill
    config, _ = runs
    keys = jnp.stack([jax.random.PRNGKey(5)] * 4)
    cond = jax.vmap(lambda k: M.sample_conditions(k, config))(keys)
    cond = cond._replace(health=cond.health.at[:, 1].set(0.0), current_ned=jnp.zeros((4, 3)),
                         oscillation_m=jnp.zeros(4), locked=jnp.zeros((4, 4)))
    learned = jnp.asarray(recovery.learned_weights())
    weights = jnp.stack([learned, jnp.zeros_like(learned), learned, learned])
    compiled = M._missions_jit._cache_size()
    cfg = M.MissionConfig(horizon_s=config.horizon_s, record=True, recovery=1)
    out = jax.tree.map(np.asarray, M.missions(keys, cfg, model, rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned(), cond,
                                              weights))
    assert M._missions_jit._cache_size() == compiled
    xy = out.trace["qpos"][:, :, :2]  # MuJoCo world x, y of the vehicle
    moved = np.linalg.norm(xy - xy[:, :1], axis=-1).max(axis=1)
    assert moved[1] < 0.05 < 0.2 < moved[0], moved
    np.testing.assert_array_equal(out.trace["qpos"][0], out.trace["qpos"][2])


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="two mission compilations (~2 min on 2 CPU cores); VJAX_SLOW_TESTS=1 runs it")
def test_chunked_missions_equal_the_vmapped_ones(skill):
    """``batch_size`` (the trials in vmapped chunks inside one program, how the experiments run many trials on the
    CPU) gives every trial the outcome it gets when all are vmapped at once, in the same order (3 trials, chunks
    of 2: one full chunk and a remainder)."""
    model, _ = skill
    config = M.MissionConfig(horizon_s=30.0)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    r2, r3 = rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()
    whole = jax.tree.map(np.asarray, M.missions(keys, config, model, r2, r3))
    chunked = jax.tree.map(np.asarray, M.missions(keys, config, model, r2, r3, batch_size=2))
    for name in ("success", "cause", "valves_turned", "retries"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name), err_msg=name)
    np.testing.assert_allclose(chunked.closest_m, whole.closest_m, atol=1e-4)
    np.testing.assert_allclose(chunked.time_s, whole.time_s, atol=1e-4)
    assert len(set(whole.closest_m.tolist())) == 3 and whole.success.any() and not whole.success.all()  # the
    # trials differ (a mix-up of their order would show)


def test_call_compiled_passes_what_the_lowered_program_takes(skill):
    """:func:`call_compiled` (how the experiments rerun one compiled program on other keys, conditions or RFDMs)
    hands the program exactly the argument tree it was lowered for, with the recovery gains one per trial; a
    program stand-in records the arguments (lowering traces the mission, nothing is compiled)."""
    model, _ = skill
    config = M.MissionConfig(horizon_s=0.5)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    cond = jax.vmap(lambda k: M.sample_conditions(k, config))(keys)
    r2, r3 = rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()
    lowered, _ = M.lower_missions(keys, config, model, r2, r3, cond)
    args = M.call_compiled(lambda *a: a, keys, config, model, r2, r3, cond)
    static_free = lowered.in_tree.children()[0]  # the positional arguments the compiled program takes
    assert jax.tree.structure(args) == static_free
    assert args[-1].shape == (2, 2, R.NUM_FEATURES)
    with pytest.raises(ValueError, match="recovery_weights"):
        M.call_compiled(lambda *a: a, keys, config, model, r2, r3, cond, np.zeros((3, 2, R.NUM_FEATURES)))
