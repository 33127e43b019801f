"""Simulated apprenticeship sessions: determinism, the estimators, the tutors, npz round trip."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import tutor
from vjax.fuzzy import RFDM2_RULES, RFDM3_RULES, rfdm2_hidden_reference, rfdm3_hidden_reference, tsk_output

CONFIG = tutor.SessionConfig(duration_s=30.0)


@pytest.fixture(scope="module")
def sessions():
    return {
        (kind, n): tutor.simulate_session(jax.random.key(7), CONFIG, kind, num_inputs=n)
        for kind in ("human", "tsk") for n in (2, 3)
    }


def test_deterministic_given_key(sessions):
    again = tutor.simulate_session(jax.random.key(7), CONFIG, "human")
    for a, b in zip(jax.tree.leaves(sessions[("human", 2)]), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    other = tutor.simulate_session(jax.random.key(8), CONFIG, "human")
    assert not np.array_equal(other.command, again.command)


def test_shapes_and_ranges(sessions):
    for (kind, n), s in sessions.items():
        assert s.inputs.shape == (CONFIG.num_steps, n)
        assert bool(jnp.all((s.inputs >= 0) & (s.inputs <= 1)))
        assert bool(jnp.all((s.command >= -1) & (s.command <= 1)))


def test_tsk_tutor_is_the_hidden_reference(sessions):
    s2, s3 = sessions[("tsk", 2)], sessions[("tsk", 3)]
    np.testing.assert_allclose(s2.command, tsk_output(rfdm2_hidden_reference(), RFDM2_RULES, s2.inputs), atol=1e-6)
    np.testing.assert_allclose(s3.command, tsk_output(rfdm3_hidden_reference(), RFDM3_RULES, s3.inputs), atol=1e-6)


def test_human_slider_rate_limit(sessions):
    s = sessions[("human", 2)]
    steps = np.abs(np.diff(np.asarray(s.command)))
    noise_bound = 2 * 6 * CONFIG.slider_noise  # two samples of noise, 6 sigma each
    assert steps.max() <= CONFIG.slider_rate_per_s * CONFIG.dt_s + noise_bound


def test_human_reacts_to_big_oscillation():
    # same situation as the intent: calm -> forward, big oscillation -> backward, stale sensor -> not forward
    assert float(tutor.human_policy_2(jnp.array(0.0), jnp.array(0.0))) > 0.9
    assert float(tutor.human_policy_2(jnp.array(1.0), jnp.array(0.0))) < -0.9
    assert float(tutor.human_policy_2(jnp.array(0.0), jnp.array(1.0))) < 0.0


def test_movement_estimator_recovers_a_sinusoid_amplitude():
    config = tutor.SessionConfig(duration_s=20.0, window_s=2.0)
    t = jnp.arange(config.num_steps) * config.dt_s
    amplitude = 0.05
    valve = jnp.stack([amplitude * jnp.sin(2 * jnp.pi * 1.0 * t), jnp.zeros_like(t), jnp.zeros_like(t)], -1)
    received = jnp.ones(t.shape, bool)
    estimate = tutor.relative_movement_estimate(valve, received, config)
    # over whole periods sqrt(2) RMS = amplitude
    np.testing.assert_allclose(estimate[100:], amplitude / config.max_amplitude_m, rtol=0.03)
    # with no samples the estimate is held
    gap = received.at[200:260].set(False)
    held = tutor.relative_movement_estimate(valve, gap, config)
    assert float(jnp.ptp(held[245:260])) == 0.0


def test_sensor_age_is_latency_plus_time_since_arrival():
    config = tutor.SessionConfig(duration_s=5.0)
    t = jnp.arange(config.num_steps) * config.dt_s
    latency = jnp.full(t.shape, 0.1)
    received = jnp.ones(t.shape, bool).at[10:20].set(False)
    age = tutor.sensor_age(t, received, latency, config)
    np.testing.assert_allclose(age[:10], 0.1, atol=1e-6)
    np.testing.assert_allclose(age[19], 0.1 + 10 * config.dt_s, atol=1e-6)


def test_save_and_load_round_trip(tmp_path, sessions):
    s = sessions[("human", 3)]
    path = tmp_path / "sub" / "session.npz"
    tutor.save_session(path, s)
    loaded = tutor.load_session(path)
    for field in dataclasses.fields(tutor.TutorSession):
        np.testing.assert_array_equal(getattr(loaded, field.name), getattr(s, field.name))
    assert [p.name for p in path.parent.iterdir()] == ["session.npz"]  # no temporary file left
