"""Sensor models: noise standard deviations, rates, drop-out and outlier rates, field of view, latency,
keys (same key same sample, different keys different), bad configurations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.estimation.sensors import (
    CameraConfig,
    FTConfig,
    IMUConfig,
    camera_measurements,
    ft_measurements,
    imu_measurements,
    in_field_of_view,
)

N = 20000
KEY = jax.random.key(0)


def binomial_band(p, n, z=5.0):
    half = z * np.sqrt(p * (1 - p) / n)
    return p - half, p + half


def std_band(std, n, z=5.0):
    """Sample std of n Gaussian draws: relative std error 1 / sqrt(2 n)."""
    half = z * std / np.sqrt(2 * n)
    return std - half, std + half


@pytest.fixture(scope="module")
def camera_sample():
    points = jnp.broadcast_to(jnp.array([0.1, -0.05, 1.0]), (N, 3))
    config = CameraConfig(period=4, dropout_prob=0.25, outlier_prob=0.0)
    return points, config, camera_measurements(KEY, config, points)


def test_camera_noise_rate_and_dropout(camera_sample):
    points, config, (measured, mask, outlier) = camera_sample
    mask = np.asarray(mask)
    ticks = np.arange(N) % config.period == 0
    assert not mask[~ticks].any()  # only on camera ticks
    kept = mask[ticks].mean()
    lo, hi = binomial_band(1 - config.dropout_prob, ticks.sum())
    assert lo < kept < hi
    err = np.asarray(measured)[mask] - np.asarray(points)[mask]
    lo, hi = std_band(0.005, err.size)
    assert lo < err.std() < hi
    assert abs(err.mean()) < 5 * 0.005 / np.sqrt(err.size)
    assert np.all(np.isnan(np.asarray(measured)[~mask]))
    assert not np.asarray(outlier).any()


def test_camera_outliers_at_the_configured_rate():
    points = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (N, 3))
    config = CameraConfig(period=1, dropout_prob=0.0, outlier_prob=0.1, outlier_scale=0.5)
    measured, mask, outlier = camera_measurements(jax.random.key(1), config, points)
    outlier = np.asarray(outlier)
    lo, hi = binomial_band(0.1, N)
    assert np.asarray(mask).all() and lo < outlier.mean() < hi
    err = np.asarray(measured) - np.asarray(points)
    # Outlier offsets are uniform on [-0.5, 0.5] per axis: std 0.5 / sqrt(3) (plus the 5 mm noise).
    expected = np.sqrt(0.5 ** 2 / 3 + 0.005 ** 2)
    lo, hi = std_band(expected, 3 * outlier.sum(), z=6.0)
    assert lo < err[outlier].std() < hi
    assert err[~outlier].std() == pytest.approx(0.005, rel=0.03)


def test_field_of_view():
    half = np.deg2rad(30.0)
    inside = [np.sin(half - 0.01), 0.0, np.cos(half - 0.01)]
    outside = [np.sin(half + 0.01), 0.0, np.cos(half + 0.01)]
    far = [0.0, 0.0, 3.5]
    behind = [0.0, 0.0, -1.0]
    got = np.asarray(in_field_of_view(np.array([inside, outside, far, behind]), 60.0, 3.0))
    np.testing.assert_array_equal(got, [True, False, False, False])
    # A target that leaves the view gives no samples however many ticks pass.
    points = jnp.concatenate([jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (50, 3)),
                              jnp.broadcast_to(jnp.array([2.0, 0.0, 1.0]), (50, 3))])
    _, mask, _ = camera_measurements(KEY, CameraConfig(period=1, dropout_prob=0.0), points)
    assert np.asarray(mask)[:50].all() and not np.asarray(mask)[50:].any()


def test_camera_latency_shows_the_past():
    t = jnp.arange(40.0)
    points = jnp.stack([0.01 * t, jnp.zeros(40), jnp.ones(40)], axis=1)
    config = CameraConfig(noise_std=0.0, period=1, dropout_prob=0.0, latency_steps=3)
    measured, mask, _ = camera_measurements(KEY, config, points)
    mask = np.asarray(mask)
    assert not mask[:3].any() and mask[3:].all()
    np.testing.assert_allclose(np.asarray(measured)[3:], np.asarray(points)[:-3], atol=1e-7)


def test_imu_noise_and_rate():
    acc = jnp.broadcast_to(jnp.array([0.2, -1.0, 0.5]), (N, 3))
    measured, mask = imu_measurements(KEY, IMUConfig(noise_std=0.5, period=2), acc)
    mask = np.asarray(mask)
    np.testing.assert_array_equal(mask, np.arange(N) % 2 == 0)
    err = np.asarray(measured)[mask] - np.asarray(acc)[mask]
    lo, hi = std_band(0.5, err.size)
    assert lo < err.std() < hi
    assert np.all(np.abs(err.mean(axis=0)) < 5 * 0.5 / np.sqrt(mask.sum()))


def test_ft_noise_per_component():
    wrench = jnp.zeros((N, 6))
    measured, mask = ft_measurements(KEY, FTConfig(force_std=0.2, torque_std=0.01), wrench)
    err = np.asarray(measured)
    assert np.asarray(mask).all()
    for i, std in enumerate([0.2] * 3 + [0.01] * 3):
        lo, hi = std_band(std, N)
        assert lo < err[:, i].std() < hi
    # Independent components: correlations near zero.
    corr = np.corrcoef(err.T)
    assert np.max(np.abs(corr - np.eye(6))) < 5 / np.sqrt(N)


def test_keys_determine_the_sample():
    acc = jnp.zeros((10, 3))
    a, _ = imu_measurements(jax.random.key(3), IMUConfig(), acc)
    b, _ = imu_measurements(jax.random.key(3), IMUConfig(), acc)
    c, _ = imu_measurements(jax.random.key(4), IMUConfig(), acc)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.all(np.asarray(a) != np.asarray(c))


def test_vmap_over_keys_equals_plain_calls():
    acc = jnp.zeros((10, 3))
    keys = jax.random.split(KEY, 3)
    batch = jax.vmap(lambda k: imu_measurements(k, IMUConfig(), acc)[0])(keys)
    for i in range(3):
        np.testing.assert_array_equal(np.asarray(batch[i]), np.asarray(imu_measurements(keys[i], IMUConfig(), acc)[0]))


@pytest.mark.parametrize("make, name", [
    (lambda: CameraConfig(noise_std=float("nan")), "noise_std"),
    (lambda: CameraConfig(period=0), "period"),
    (lambda: CameraConfig(fov_deg=200.0), "fov_deg"),
    (lambda: CameraConfig(dropout_prob=1.5), "dropout_prob"),
    (lambda: CameraConfig(latency_steps=-1), "latency_steps"),
    (lambda: IMUConfig(noise_std=-0.1), "noise_std"),
    (lambda: FTConfig(torque_std=float("inf")), "torque_std"),
])
def test_bad_configs_raise(make, name):
    with pytest.raises(ValueError, match=name):
        make()


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="points"):
        camera_measurements(KEY, CameraConfig(), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="accelerations"):
        imu_measurements(KEY, IMUConfig(), np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match="wrench"):
        ft_measurements(KEY, FTConfig(), np.zeros((5, 3)))
    with pytest.raises(TypeError, match="key"):
        imu_measurements(0, IMUConfig(), np.zeros((5, 3)))
    with pytest.raises(TypeError, match="config"):
        imu_measurements(KEY, CameraConfig(), np.zeros((5, 3)))
