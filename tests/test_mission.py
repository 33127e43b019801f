"""The complete mission (vjax.mission, issue 12): the RFDM-to-DMP link of the 8-DoF skill learned from
the world's demonstrations, and complete MJX missions (one compiled program, 2 trials: a free valve that
must be turned, a blocked valve that must be reported). What tests/test_closed_loop.py already covers
(the 3-D reaching skill's +1/-1 and the RFDM loop's gradient) is not repeated; tests/test_force_control.py
covers eq. 2 on a mass-spring wall, here it is checked on the panel in the MJX world."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.dmp.rollout import initial_state
from vjax.fuzzy import rfdm
from vjax.fuzzy.tsk import from_vector, to_vector
from vjax.mission import layer1, layer2, plant
from vjax.mission import mission as M
from vjax.mission import operational as op


@pytest.fixture(scope="module")
def skill():
    model, times, poses = layer1.recorded_skill()
    return model, poses


def _skill_path(model, start, decisions, dt=0.05):
    state = initial_state(model, start)

    def body(s, r):
        s = layer2.advance_skill(model, s, r, dt, jnp.ones((), bool))
        return s, s.position

    return jax.lax.scan(body, state, decisions)


def test_decision_minus_one_retracts_along_the_8dof_path(skill):
    model, poses = skill
    start = jnp.asarray(poses[0, 0])
    n = 200
    forward_state, forward = _skill_path(model, start, jnp.ones(n))
    back_state, back = _skill_path(model, start, jnp.concatenate([jnp.ones(n), -jnp.ones(n)]))
    # +1 advanced: the tip got near the handle (valve-frame origin), far from the start
    assert float(jnp.linalg.norm(forward[-1, 4:7])) < 0.5 * float(jnp.linalg.norm(start[4:7]))
    # -1 comes back along the path: each retracting point lies near the forward path
    fwd = np.asarray(forward[:, 4:7])
    ret = np.asarray(back[n + 20:, 4:7])
    gaps = np.min(np.linalg.norm(ret[:, None] - fwd[None], axis=-1), axis=1)
    assert gaps.max() < 0.05, gaps.max()
    assert float(back_state.phase) > float(forward_state.phase) * 5  # the phase ran backward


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

    g = jax.grad(loss)(theta0)
    direction = jnp.zeros_like(theta0).at[-3].set(1.0)  # the Forward output constant
    eps = 1e-2
    fd = (loss(theta0 + eps * direction) - loss(theta0 - eps * direction)) / (2 * eps)
    assert np.isfinite(np.asarray(g)).all()
    np.testing.assert_allclose(float(g @ direction), float(fd), rtol=0.05, atol=1e-5)
    assert abs(float(fd)) > 1e-4  # the output constant moves the skill


@pytest.fixture(scope="module")
def runs(skill):
    model, _ = skill
    config = M.MissionConfig(horizon_s=90.0, record=True)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    base = jax.vmap(lambda k: M.sample_conditions(k, config))(keys)
    # trial 0: free valve 1, calm panel; trial 1: valve 1 blocked; trial 2: free valve 1 under the nominal
    # disturbance (half the maximum oscillation at trial 0's frequency, 10 % camera drop-outs, 5 cm/s current)
    cond = base._replace(locked=jnp.array([[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]], jnp.float32),
                         oscillation_m=jnp.array([0.0, 0.0, 0.5 * config.oscillation_max_m]),
                         oscillation_hz=jnp.full(3, base.oscillation_hz[0]),
                         dropout=jnp.array([0.0, 0.0, 0.1]),
                         current_ned=jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]),
                         friction_nm=jnp.broadcast_to(base.friction_nm[0], (3, 4)))
    out = M.missions(keys, config, model, rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned(), cond)
    return config, jax.tree.map(np.asarray, out)


def test_a_complete_mission_turns_the_valve(runs):
    config, out = runs
    assert bool(out.success[0]), M.CAUSES[int(out.cause[0])]
    assert int(out.valves_turned[0]) == 1
    tr = out.trace
    turned = tr["valve_angle"][0][tr["mode"][0] == op.RETRACT]
    assert turned.max() >= 0.95 * config.turn_angle_rad


def test_a_blocked_valve_is_reported_not_forced(runs):
    config, out = runs
    assert not bool(out.success[1])
    assert M.CAUSES[int(out.cause[1])] == "blocked_valve"
    assert int(out.valves_blocked[1]) == 1 and bool(out.blocked_correct[1])
    assert int(out.retries[1]) == config.max_retries
    assert np.linalg.norm(out.trace["wrench_f"][1][:, :3], axis=-1).max() < config.force_limit_n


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
    with pytest.raises(ValueError, match="valves"):
        M.MissionConfig(valves=(7,))
    with pytest.raises(ValueError, match="dropout_max"):
        M.MissionConfig(dropout_max=1.5)
