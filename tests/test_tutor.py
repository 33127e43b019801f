"""Apprenticeship sessions (the closed loop with a tutor's slider): determinism, the tutors, the reaction
alignment and floors, npz round trip."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import apprenticeship, closed_loop, tutor
from vjax.fuzzy import RFDM2_RULES, RFDM3_RULES, rfdm2_hidden_reference, rfdm2_untuned, rfdm3_hidden_reference, rfdm3_untuned

CONFIG = tutor.SessionConfig(duration_s=30.0)


@pytest.fixture(scope="module")
def model():
    return closed_loop.reaching_skill()


@pytest.fixture(scope="module")
def sessions(model):
    return {
        (kind, n): tutor.simulate_session(jax.random.key(7), CONFIG, kind, num_inputs=n, model=model)
        for kind in ("human", "tsk") for n in (2, 3)
    }


def test_deterministic_given_key(sessions, model):
    again = tutor.simulate_session(jax.random.key(7), CONFIG, "human", model=model)
    for a, b in zip(jax.tree.leaves(sessions[("human", 2)]), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    other = tutor.simulate_session(jax.random.key(8), CONFIG, "human", model=model)
    assert not np.array_equal(other.command, again.command)


def test_shapes_ranges_and_the_arm_follows_the_slider(sessions):
    for (kind, n), s in sessions.items():
        assert s.inputs.shape == (CONFIG.num_steps, n)
        assert bool(jnp.all((s.inputs >= 0) & (s.inputs <= 1)))
        assert bool(jnp.all((s.command >= -1) & (s.command <= 1)))
        approach = np.asarray(s.mode) == closed_loop.APPROACH
        assert approach.mean() > 0.5
        # while approaching, the decision applied to the DMP is the tutor's slider
        np.testing.assert_array_equal(np.asarray(s.decision)[approach], np.asarray(s.command)[approach])


def numpy_tsk2(centres, widths, outputs, x):
    """Eq. 2 of the 2013 paper written out for Table I: product inference over the 9 rules
    (movement Small/Medium/Big x delay Low/Medium/High), centre-average defuzzifier."""
    table = {(0, 0): 0, (0, 1): 0, (0, 2): 1,   # Small: Forward, Forward, Stop
             (1, 0): 1, (1, 1): 1, (1, 2): 2,   # Medium: Stop, Stop, Backward
             (2, 0): 2, (2, 1): 2, (2, 2): 2}   # Big: Backward everywhere
    result = np.zeros(x.shape[0])
    for k, (u1, u2) in enumerate(np.asarray(x, float)):
        num = den = 0.0
        for (i, j), out in table.items():
            w = math.exp(-((u1 - centres[0][i]) / widths[0][i]) ** 2) * math.exp(-((u2 - centres[1][j]) / widths[1][j]) ** 2)
            num += w * outputs[out]
            den += w
        result[k] = num / den
    return result


def test_tsk_tutor_commands_are_eq2_of_the_hidden_reference(sessions):
    # the hidden reference of RFDM-2 (vjax.fuzzy.rfdm.rfdm2_hidden_reference), evaluated independently
    centres = [(0.08, 0.42, 0.85), (0.12, 0.55, 0.92)]
    widths = [(0.22, 0.18, 0.30), (0.35, 0.22, 0.18)]
    outputs = (0.92, 0.04, -0.81)
    s = sessions[("tsk", 2)]
    np.testing.assert_allclose(s.command, numpy_tsk2(centres, widths, outputs, s.inputs), atol=2e-6)
    np.testing.assert_array_equal(s.command, s.command_noise_free)  # the TSK tutor has no noise


def test_human_noise_free_command_is_the_delayed_smoothed_intent(sessions):
    s = sessions[("human", 2)]
    intent = np.asarray(tutor.human_policy_2(s.inputs[:, 0], s.inputs[:, 1]), float)
    np.testing.assert_allclose(s.intent, intent, atol=1e-6)
    delay = CONFIG.reaction_delay_steps
    a = 1 - math.exp(-CONFIG.dt_s / CONFIG.smoothing_time_s)
    target = np.concatenate([np.zeros(delay), intent[:-delay]])  # the slider waits at 0 at first
    expected = np.zeros_like(intent)
    slider = 0.0
    for k, y in enumerate(target):
        slider += a * (y - slider)
        expected[k] = slider
    np.testing.assert_allclose(s.command_noise_free, np.clip(expected, -1, 1), atol=1e-5)
    noise = np.asarray(s.command - s.command_noise_free)
    inside = np.abs(np.asarray(s.command)) < 0.95  # not clipped
    assert np.std(noise[inside]) == pytest.approx(CONFIG.motor_noise, rel=0.15)
    assert abs(np.mean(noise[inside])) < 0.2 * CONFIG.motor_noise


def test_human_commands_depend_on_the_perceived_inputs_only(model):
    config = dataclasses.replace(CONFIG, num_inputs=2)
    world = closed_loop.scripted_world(config, [(3.0, 6.0, 0.08, 1.0, 1)])
    # another true valve motion (the valve also drifts 3 cm in z and oscillates on x), same sensor readings
    t = np.asarray(world.time_s)
    shifted = np.stack([0.05 * np.sin(3 * t), 0 * t, np.full_like(t, 0.03)], -1)
    other = world.replace(valve_position_m=jnp.asarray(shifted, world.time_s.dtype),
                          valve_velocity_mps=jnp.asarray(np.stack([0.15 * np.cos(3 * t), 0 * t, 0 * t], -1),
                                                         world.time_s.dtype),
                          amplitude_m=world.amplitude_m + 0.05)
    human = tutor.human_tutor(config)
    key = jax.random.key(3)
    a = closed_loop.run_in_world(world, model, human, config, key)
    b = closed_loop.run_in_world(other, model, human, config, key)
    assert not np.allclose(a.true_inputs, b.true_inputs)
    assert not np.allclose(a.end_effector_m, b.end_effector_m)  # the world reacted differently
    np.testing.assert_array_equal(a.inputs, b.inputs)
    np.testing.assert_array_equal(a.policy_info["noise_free"], b.policy_info["noise_free"])
    np.testing.assert_array_equal(a.policy_decision, b.policy_decision)


def test_human_reacts_to_big_oscillation():
    # same situation as the intent: calm -> forward, big oscillation -> backward, stale sensor -> not forward
    assert float(tutor.human_policy_2(jnp.array(0.0), jnp.array(0.0))) > 0.9
    assert float(tutor.human_policy_2(jnp.array(1.0), jnp.array(0.0))) < -0.9
    assert float(tutor.human_policy_2(jnp.array(0.0), jnp.array(1.0))) < 0.0
    # near the valve a small oscillation already stops the approach that far away does not
    assert float(tutor.human_policy_3(jnp.array(0.0), jnp.array(0.3), jnp.array(0.0))) < 0.0
    assert float(tutor.human_policy_3(jnp.array(1.0), jnp.array(0.3), jnp.array(0.0))) > 0.9


def test_the_reaction_delay_is_found_in_the_data(sessions):
    for n, rules in ((2, RFDM2_RULES), (3, RFDM3_RULES)):
        prior = rfdm2_untuned() if n == 2 else rfdm3_untuned()
        human, tsk = sessions[("human", n)], sessions[("tsk", n)]
        shift = apprenticeship.estimate_reaction_shift(human.inputs, human.command, rules, prior, 20)
        # the 0.2 s delay (4 periods) plus the smoothing's lag (tau = 0.1 s, about 2 periods)
        assert CONFIG.reaction_delay_steps <= shift <= CONFIG.reaction_delay_steps + 4
        assert apprenticeship.estimate_reaction_shift(tsk.inputs, tsk.command, rules, prior, 20) == 0
        # reaction-time alignment from the recording alone (tests/test_alignment.py): delay and smoothing
        taus = (0.0, 0.05, 0.1, 0.2)
        estimate = apprenticeship.estimate_reaction_delay(human, 0.5, taus)
        assert abs(estimate.delay_steps - CONFIG.reaction_delay_steps) <= 1
        assert estimate.smoothing_time_s == pytest.approx(CONFIG.smoothing_time_s, abs=0.05)
        none = apprenticeship.estimate_reaction_delay(tsk, 0.5, taus)
        assert (none.delay_steps, none.smoothing_time_s) == (0, 0.0)


def test_tutor_floors_and_alignment_on_known_signals():
    t = np.arange(400) * 0.05
    intent = np.sin(t)
    noise_free = np.concatenate([np.zeros(3), intent[:-3]])  # a pure 3-period delay
    noise = 0.02 * np.random.default_rng(0).standard_normal(400)
    floors = apprenticeship.tutor_floors(noise_free + noise, noise_free, intent, 3)
    assert floors["motor_noise"] == pytest.approx(np.sqrt(np.mean(noise**2)))
    assert floors["dynamics"] == pytest.approx(0.0, abs=1e-12)
    assert floors["total"] == pytest.approx(np.sqrt(np.mean(noise[3:] ** 2)))
    assert floors["total_unaligned"] > 5 * floors["total"]
    keep = np.arange(400) % 2 == 0
    masked = apprenticeship.tutor_floors(noise_free + noise, noise_free, intent, 3, keep)
    assert masked["motor_noise"] == pytest.approx(np.sqrt(np.mean(noise[keep] ** 2)))
    assert masked["total"] == pytest.approx(np.sqrt(np.mean(noise[3:][keep[3:]] ** 2)))
    x, y = apprenticeship.align_for_reaction(np.stack([intent, intent], -1), noise_free, 3)
    np.testing.assert_allclose(np.asarray(y), noise_free[3:], rtol=1e-6, atol=1e-7)  # float32 by default
    np.testing.assert_allclose(np.asarray(x[:, 0]), intent[:-3], rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="shift"):
        apprenticeship.align_for_reaction(np.zeros((5, 2)), np.zeros(5), 5)


def test_the_tutors_are_checked():
    with pytest.raises(ValueError, match="motor_noise"):
        tutor.SessionConfig(motor_noise=-0.1)
    with pytest.raises(ValueError, match="reaction_delay_s"):
        tutor.SessionConfig(duration_s=1.0, reaction_delay_s=2.0)
    with pytest.raises(TypeError, match="SessionConfig"):
        tutor.simulate_session(jax.random.key(0), closed_loop.WorldConfig(), "human")
    with pytest.raises(ValueError, match="inputs"):
        tutor.make_tutor("tsk", CONFIG, 2, rfdm3_hidden_reference(), RFDM3_RULES)
    assert isinstance(tutor.make_tutor("tsk", CONFIG, 2, rfdm2_hidden_reference()), tutor.TSKTutor)


def test_save_and_load_round_trip(tmp_path, sessions):
    s = sessions[("human", 3)]
    path = tmp_path / "sub" / "session.npz"
    tutor.save_session(path, s)
    loaded = tutor.load_session(path)
    for field in dataclasses.fields(tutor.TutorSession):
        np.testing.assert_array_equal(getattr(loaded, field.name), getattr(s, field.name))
    assert [p.name for p in path.parent.iterdir()] == ["session.npz"]  # no temporary file left


def _old_human_policy_3(distance, movement, gamma):
    """human_policy_3 as it was before its force threshold became a parameter (issue 16's tutor), verbatim."""
    sig = jax.nn.sigmoid
    threshold = 0.12 + 0.5 * distance
    calm = 1.0 - sig((movement - threshold) / 0.05)
    wild = sig((movement - (threshold + 0.3)) / 0.06)
    intent = calm - wild
    pushed = sig((gamma - 0.45) / 0.08)
    return jnp.clip(intent - pushed * (intent + 1.0), -1.0, 1.0)


def test_human_policy_3_threshold_default_is_the_old_policy_and_shifts_the_force_switch():
    x = jax.random.uniform(jax.random.key(5), (500, 3))
    old = np.asarray(_old_human_policy_3(x[:, 0], x[:, 1], x[:, 2]))
    np.testing.assert_array_equal(np.asarray(tutor.human_policy_3(x[:, 0], x[:, 1], x[:, 2])), old)
    np.testing.assert_array_equal(np.asarray(tutor.human_intent(x)), old)  # the offline sessions' tutor
    assert tutor.FORCE_THRESHOLD == 0.45
    # the threshold moves the force switch only: gamma and threshold shifted together give the same command
    shifted = tutor.human_policy_3(x[:, 0], x[:, 1], x[:, 2] + 0.25, 0.45 + 0.25)
    np.testing.assert_allclose(np.asarray(shifted), old, atol=1e-6)
    # traced thresholds work (the mission's is a traced config field)
    jitted = jax.jit(tutor.human_policy_3)(x[:, 0], x[:, 1], x[:, 2], jnp.float32(0.45))
    np.testing.assert_allclose(np.asarray(jitted), old, atol=1e-6)


def test_turn_gammas_and_expert_force_threshold_analytic():
    free, blocked = tutor.turn_gammas(8.0, 10.0, 30.0, 0.5, 2.0, 0.25, 1.0)
    assert free == pytest.approx((8 + 10 * (0.5 + 0.5)) / 30)
    assert blocked == pytest.approx(18 / 30)
    assert tutor.turn_gammas(8.0, 10.0, 30.0, 5.0, 0.0, 0.6, 3.0) == (1.0, 1.0)  # both read clipped at 1
    c = tutor.expert_force_threshold(0.4, 0.8, -0.5)
    # the calm command 1 - 2 sigmoid((gamma - c) / scale) equals the abort command at the midpoint 0.6
    assert 1 - 2 / (1 + math.exp(-(0.6 - c) / tutor.FORCE_SCALE)) == pytest.approx(-0.5, abs=1e-12)
    assert tutor.expert_force_threshold(0.4, 0.8, 0.0) == pytest.approx(0.6)  # command 0: the switch's centre
    for args in ((0.8, 0.4, -0.5), (float("nan"), 0.8, -0.5), (0.4, 0.8, -1.0), (0.4, 0.8, 1.0)):
        with pytest.raises(ValueError):
            tutor.expert_force_threshold(*args)
    assert tutor.abort_gamma(c, -0.5) == pytest.approx(0.6, abs=1e-12)  # the inverse: where the expert aborts
    with pytest.raises(ValueError, match="force_threshold"):
        tutor.abort_gamma(float("nan"), -0.5)
    with pytest.raises(ValueError, match="abort_command"):
        tutor.abort_gamma(c, 1.0)
    good = dict(desired_force_n=8.0, beta=10.0, force_max_n=30.0, friction_nm=0.5, damping_nms=2.0, roll_rate=0.25,
                torque_max_nm=1.0)
    for name, bad in (("force_max_n", 0.0), ("friction_nm", -0.1), ("damping_nms", float("nan")),
                      ("roll_rate", -1.0), ("beta", float("inf"))):
        with pytest.raises(ValueError, match=name):
            tutor.turn_gammas(**dict(good, **{name: bad}))
