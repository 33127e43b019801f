"""Simulated sensors of the valve-turning I-AUV: in-hand camera, AHRS/IMU, wrist force-torque sensor.

Carrera et al. 2012 §3.1: the camera gives the valve position with noise "+-0.005 m", the AHRS the
acceleration with "+-0.5 m/s^2", at "different sample rates" (the camera the slow one, with gaps; the
EKF of :mod:`vjax.estimation.ekf` fills them). Kormushev et al., "Robot Learning for Persistent
Autonomy" §3.6: the F/T sensor between the end-effector and the gripper feeds the hybrid force/motion
controller. Here the +- figures are taken as one standard deviation of zero-mean Gaussian noise.

Rates are given as a period in base steps (every sensor lives on one base clock of ``dt`` [s], the
filter's step): the defaults, for ``dt = 0.01 s``, are the AHRS every step (100 Hz), the camera every
10 steps (10 Hz), the F/T every step (100 Hz). The 2012 paper gives no rates (its sensors were
simulated from Optitrack data); these are [EST] values typical of the hardware (an AHRS at 100 Hz, a
camera-based valve detector at 10 Hz or less). F/T noise 0.1 N / 0.005 N m is [EST] (no public figure
for the PANDORA sensor).

Camera: the target (valve) position in the camera frame (optical axis +z, as MuJoCo cameras look
along -z: rotate first). It is seen when in the field of view (the angle to the axis <= fov/2,
default 60 deg full angle, the ``in_hand`` camera of :mod:`vjax.sim.mjcf`) and within ``max_range``
[m] in front of the lens; a seen sample on a camera tick is then dropped with probability
``dropout_prob`` (independent per sample) and replaced by an outlier (uniform noise of half-width
``outlier_scale`` [m] added) with probability ``outlier_prob``. ``latency_steps`` L: the sample
taken at step k shows the scene of step k - L (visibility is judged at k - L; no sample for k < L).

Every function is pure and keyed by an explicit PRNG key; output shapes are ``(T, 3)`` or ``(T, 6)``
measurements and ``(T,)`` boolean masks (False: no sample this step; the value there is NaN).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from vjax.validation import check_array


def _positive(name, value, allow_zero=False):
    if not (isinstance(value, (int, float)) and np.isfinite(value) and (value >= 0 if allow_zero else value > 0)):
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name}: expected a {kind} finite number, got {value!r}")


def _period(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected an integer period >= 1 [base steps], got {value!r}")


def _probability(name, value):
    if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name}: expected a probability in [0, 1], got {value!r}")


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Camera model (module docstring): noise std [m], period [steps], full field-of-view angle [deg],
    range [m], drop-out and outlier probabilities, outlier half-width [m], latency [steps]."""

    noise_std: float = 0.005
    period: int = 10
    fov_deg: float = 60.0
    max_range: float = 3.0
    dropout_prob: float = 0.1
    outlier_prob: float = 0.0
    outlier_scale: float = 0.5
    latency_steps: int = 0

    def __post_init__(self):
        _positive("noise_std", self.noise_std, allow_zero=True)
        _period("period", self.period)
        if not (isinstance(self.fov_deg, (int, float)) and 0 < self.fov_deg < 180):
            raise ValueError(f"fov_deg: expected a full angle in (0, 180) deg, got {self.fov_deg!r}")
        _positive("max_range", self.max_range)
        _probability("dropout_prob", self.dropout_prob)
        _probability("outlier_prob", self.outlier_prob)
        _positive("outlier_scale", self.outlier_scale, allow_zero=True)
        if isinstance(self.latency_steps, bool) or not isinstance(self.latency_steps, int) or self.latency_steps < 0:
            raise ValueError(f"latency_steps: expected an integer >= 0, got {self.latency_steps!r}")


@dataclasses.dataclass(frozen=True)
class IMUConfig:
    """AHRS/IMU: acceleration noise std [m/s^2] and period [steps]."""

    noise_std: float = 0.5
    period: int = 1

    def __post_init__(self):
        _positive("noise_std", self.noise_std, allow_zero=True)
        _period("period", self.period)


@dataclasses.dataclass(frozen=True)
class FTConfig:
    """Force-torque sensor: force noise std [N], torque noise std [N m], period [steps]."""

    force_std: float = 0.1
    torque_std: float = 0.005
    period: int = 1

    def __post_init__(self):
        _positive("force_std", self.force_std, allow_zero=True)
        _positive("torque_std", self.torque_std, allow_zero=True)
        _period("period", self.period)


def _key(key):
    if not isinstance(key, jax.Array):
        raise TypeError(f"key: expected a jax PRNG key (jax.random.key or PRNGKey), got {type(key).__name__}")
    return key


def _ticks(t: int, period: int, offset: int = 0):
    return (jnp.arange(t) - offset) % period == 0


def in_field_of_view(points, fov_deg: float = 60.0, max_range: float = 3.0):
    """``(...,)`` bool: the camera-frame points ``(..., 3)`` lie in the cone of full angle ``fov_deg``
    around +z and closer than ``max_range`` [m] (and in front: z > 0)."""
    check_array("points", points, (..., 3), what="target positions in the camera frame [m]")
    return _in_view(jnp.asarray(points), float(fov_deg), float(max_range))


@functools.partial(jax.jit, static_argnums=(1, 2))
def _in_view(points, fov_deg: float, max_range: float):
    dist = jnp.linalg.norm(points, axis=-1)
    z = points[..., 2]
    return (z > 0) & (z >= dist * np.cos(np.deg2rad(fov_deg) / 2)) & (dist <= max_range)


def camera_measurements(key, config: CameraConfig, points):
    """Camera samples of the true camera-frame target positions ``points (T, 3)`` [m].

    Returns ``(measured (T, 3), mask (T,), outlier (T,))``: a sample on each camera tick where the
    (delayed) target is in view and not dropped; ``measured`` is NaN where ``mask`` is False."""
    key = _key(key)
    if not isinstance(config, CameraConfig):
        raise TypeError(f"config: expected a CameraConfig, got {type(config).__name__}")
    check_array("points", points, (None, 3), what="true target positions in the camera frame [m]")
    return _camera(key, config, jnp.asarray(points))


@functools.partial(jax.jit, static_argnums=1)
def _camera(key, config: CameraConfig, points):
    t = points.shape[0]
    lag = config.latency_steps
    seen_points = jnp.concatenate([jnp.broadcast_to(points[:1], (min(lag, t), 3)), points[:t - lag]]) if lag else points
    k_noise, k_drop, k_out, k_val = jax.random.split(key, 4)
    visible = _in_view(seen_points, config.fov_deg, config.max_range) & (jnp.arange(t) >= lag)
    kept = jax.random.uniform(k_drop, (t,)) >= config.dropout_prob
    mask = _ticks(t, config.period) & visible & kept
    outlier = mask & (jax.random.uniform(k_out, (t,)) < config.outlier_prob)
    noisy = seen_points + config.noise_std * jax.random.normal(k_noise, (t, 3), points.dtype)
    noisy = noisy + jnp.where(outlier[:, None],
                              jax.random.uniform(k_val, (t, 3), points.dtype, -config.outlier_scale,
                                                 config.outlier_scale), 0.0)
    return jnp.where(mask[:, None], noisy, jnp.nan), mask, outlier


def imu_measurements(key, config: IMUConfig, accelerations):
    """AHRS samples of the true accelerations ``(T, 3)`` [m/s^2] (in the AHRS frame, gravity removed).
    Returns ``(measured (T, 3), mask (T,))``; NaN where no sample."""
    key = _key(key)
    if not isinstance(config, IMUConfig):
        raise TypeError(f"config: expected an IMUConfig, got {type(config).__name__}")
    check_array("accelerations", accelerations, (None, 3), what="true accelerations [m/s^2]")
    return _imu(key, config, jnp.asarray(accelerations))


@functools.partial(jax.jit, static_argnums=1)
def _imu(key, config: IMUConfig, accelerations):
    t = accelerations.shape[0]
    mask = _ticks(t, config.period)
    noisy = accelerations + config.noise_std * jax.random.normal(key, (t, 3), accelerations.dtype)
    return jnp.where(mask[:, None], noisy, jnp.nan), mask


def ft_measurements(key, config: FTConfig, wrench):
    """F/T samples of the true wrench ``(T, 6)`` = (force [N], torque [N m]) in the sensor frame.
    Returns ``(measured (T, 6), mask (T,))``; NaN where no sample."""
    key = _key(key)
    if not isinstance(config, FTConfig):
        raise TypeError(f"config: expected an FTConfig, got {type(config).__name__}")
    check_array("wrench", wrench, (None, 6), what="true (force [N], torque [N m])")
    return _ft(key, config, jnp.asarray(wrench))


@functools.partial(jax.jit, static_argnums=1)
def _ft(key, config: FTConfig, wrench):
    t = wrench.shape[0]
    mask = _ticks(t, config.period)
    std = jnp.array([config.force_std] * 3 + [config.torque_std] * 3, wrench.dtype)
    noisy = wrench + std * jax.random.normal(key, (t, 6), wrench.dtype)
    return jnp.where(mask[:, None], noisy, jnp.nan), mask


__all__ = ["CameraConfig", "FTConfig", "IMUConfig", "camera_measurements", "ft_measurements", "imu_measurements",
           "in_field_of_view"]
