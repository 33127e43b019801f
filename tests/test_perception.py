"""vjax.perception: the estimators against analytic values (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import perception
from vjax.fuzzy import force_torque_level

pytestmark = pytest.mark.usefixtures("x64")

CONFIG = perception.PerceptionConfig(dt_s=0.05, window_s=2.0, max_amplitude_m=0.1, max_delay_s=1.5)


def sinusoid(amplitude, frequency_hz, direction, steps=200, dt=0.05):
    t = np.arange(steps) * dt
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    return amplitude * np.sin(2 * np.pi * frequency_hz * t)[:, None] * direction


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (1.0, -2.0, 0.5)])
def test_a_pure_sinusoid_gives_its_amplitude(direction):
    # 1 Hz with 20 samples per period: a full 2 s window holds two whole periods, over which the mean of
    # sin is 0 and the mean of sin^2 is 1/2 exactly, so sqrt(2) RMS = amplitude (any direction)
    amplitude = 0.05
    valve = sinusoid(amplitude, 1.0, direction)
    estimate = np.asarray(perception.movement_estimate(valve, np.ones(200, bool), CONFIG))
    w = CONFIG.window_steps
    np.testing.assert_allclose(estimate[w - 1:], amplitude / CONFIG.max_amplitude_m, rtol=1e-10)
    # before the window is full the estimate is not yet the amplitude; it saturates at 1
    assert abs(estimate[w // 4] - 0.5) > 1e-3
    big = np.asarray(perception.movement_estimate(sinusoid(0.3, 1.0, direction), np.ones(200, bool), CONFIG))
    np.testing.assert_allclose(big[w - 1:], 1.0)


def test_the_movement_estimate_is_held_when_the_window_empties():
    valve = sinusoid(0.05, 1.0, (0, 1, 0))
    received = np.ones(200, bool)
    received[100:160] = False  # 3 s: longer than the 2 s window
    estimate = np.asarray(perception.movement_estimate(valve, received, CONFIG))
    w = CONFIG.window_steps
    # with fewer than min_samples received samples in the window, the last estimate is held
    last_good = 100 + w - CONFIG.min_samples
    np.testing.assert_array_equal(estimate[last_good:160], estimate[last_good])
    # a calm valve gives 0
    calm = np.asarray(perception.movement_estimate(np.zeros((60, 3)), np.ones(60, bool), CONFIG))
    np.testing.assert_array_equal(calm, 0.0)


def test_age_grows_linearly_during_a_dropout():
    dt, n = CONFIG.dt_s, 60
    t = np.arange(n) * dt
    latency = np.full(n, 0.1)
    received = np.ones(n, bool)
    received[10:30] = False
    age = np.asarray(perception.sensor_age(t, received, latency, CONFIG))
    np.testing.assert_allclose(age[:10], 0.1, atol=1e-12)
    # the newest sample is the one of period 9 (stamp t_9 - 0.1): age = 0.1 + (k - 9) dt, slope 1
    np.testing.assert_allclose(age[10:30], 0.1 + dt * np.arange(1, 21), atol=1e-12)
    np.testing.assert_allclose(age[30:], 0.1, atol=1e-12)


def test_a_late_packet_does_not_make_the_information_younger():
    dt = CONFIG.dt_s
    t = np.arange(4) * dt
    latency = np.array([0.0, 0.0, 0.2, 0.0])  # the packet of period 2 was taken before period 1's
    age = np.asarray(perception.sensor_age(t, np.ones(4, bool), latency, CONFIG))
    np.testing.assert_allclose(age, [0.0, 0.0, dt, 0.0], atol=1e-12)


def test_distance_uses_the_last_valve_measurement_and_the_arm_now():
    n = 5
    valve = np.tile([0.3, 0.4, 0.0], (n, 1))
    valve[3:] = [9.0, 9.0, 9.0]  # garbage in periods that received nothing
    received = np.array([True, True, True, False, False])
    arm = np.zeros((n, 3))
    arm[:, 2] = np.arange(n) * 0.1  # the arm moves up
    m = perception.Measurement(time_s=jnp.arange(n) * CONFIG.dt_s, received=jnp.asarray(received),
                               latency_s=jnp.zeros(n), valve_position_m=jnp.asarray(valve),
                               end_effector_position_m=jnp.asarray(arm), force_n=jnp.zeros((n, 3)),
                               torque_nm=jnp.zeros((n, 3)))
    _, percept = perception.perceive_sequence(m, CONFIG)
    expected = np.sqrt(0.3**2 + 0.4**2 + (np.arange(n) * 0.1) ** 2) / CONFIG.max_distance_m
    np.testing.assert_allclose(percept.distance, expected, rtol=1e-12)
    inputs = perception.rfdm_inputs(percept, 3)
    np.testing.assert_allclose(inputs[:, 0], expected, rtol=1e-12)
    np.testing.assert_array_equal(perception.rfdm_inputs(percept, 2)[:, 1], percept.delay)


def test_force_level_is_eq3_and_differentiable_at_zero():
    key_f, key_t = jax.random.split(jax.random.key(0))
    force = 20 * jax.random.normal(key_f, (50, 3))
    torque = jax.random.normal(key_t, (50, 3))
    np.testing.assert_allclose(perception.force_level(force, torque), force_torque_level(force, torque), rtol=1e-12)
    # |F| = 6 N, |T| = 0.9 N m: (6 + 10 * 0.9) / 30 = 0.5
    assert float(perception.force_level(jnp.array([0.0, 6.0, 0.0]), jnp.array([0.9, 0.0, 0.0]))) == pytest.approx(0.5)
    grad = jax.grad(lambda f: perception.force_level(f, jnp.zeros(3)))(jnp.zeros(3))
    assert np.all(np.isfinite(grad))
    with pytest.raises(ValueError, match="force_n"):
        perception.force_level(jnp.zeros(2), jnp.zeros(3))
    with pytest.raises(ValueError, match="torque_nm"):
        perception.force_level(jnp.zeros(3), jnp.array([0.0, np.nan, 0.0]))


def test_normalise_divides_by_the_full_scales_and_clips():
    amplitude = jnp.array([0.25, 2.0, -1.0]) * CONFIG.max_amplitude_m
    age = jnp.array([0.25, 2.0, -1.0]) * CONFIG.max_delay_s
    distance = jnp.array([0.25, 2.0, -1.0]) * CONFIG.max_distance_m
    for estimate in perception.normalise(CONFIG, amplitude, age, distance):
        np.testing.assert_allclose(estimate, [0.25, 1.0, 0.0], rtol=1e-12)


def test_streaming_equals_vmapped_and_jitted_sequences():
    valves = jnp.stack([jnp.asarray(sinusoid(a, 0.7, (0, 0, 1), steps=80)) for a in (0.02, 0.08)])
    received = jnp.asarray(np.random.default_rng(0).random((2, 80)) > 0.2)
    batched = jax.vmap(lambda v, r: perception.movement_estimate(v, r, CONFIG))(valves, received)
    for i in range(2):
        np.testing.assert_allclose(batched[i], perception.movement_estimate(valves[i], received[i], CONFIG), rtol=1e-12)
    jitted = jax.jit(perception.movement_estimate, static_argnums=2)(valves[0], received[0], CONFIG)
    np.testing.assert_allclose(jitted, batched[0], rtol=1e-12)


def test_config_validation_names_the_argument():
    with pytest.raises(ValueError, match="window_s"):
        perception.PerceptionConfig(window_s=0.05)
    with pytest.raises(ValueError, match="max_delay_s"):
        perception.PerceptionConfig(max_delay_s=0.0)
    with pytest.raises(ValueError, match="min_samples"):
        perception.PerceptionConfig(min_samples=1)
    with pytest.raises(ValueError, match="valve_position_m"):
        perception.init_perception(CONFIG, jnp.zeros(2))
    with pytest.raises(ValueError, match="received"):
        perception.movement_estimate(np.zeros((10, 3)), np.ones(9, bool), CONFIG)
    with pytest.raises(ValueError, match="valve_position_m"):
        perception.movement_estimate(np.zeros((10, 2)), np.ones(10, bool), CONFIG)
    with pytest.raises(ValueError, match="latency_s"):
        perception.sensor_age(np.arange(5.0), np.ones(5, bool), np.full(4, 0.1), CONFIG)
    with pytest.raises(ValueError, match="time_s"):
        perception.sensor_age(np.array([0.0, np.nan]), np.ones(2, bool), 0.0, CONFIG)
    with pytest.raises(ValueError, match="num_inputs"):
        perception.rfdm_inputs(perception.Percept(*(jnp.zeros(()),) * 5), 4)
