"""Sensors read from the MJX world and the online valve-tracking EKF (Carrera et al. 2012 §3.1, 3.3).

Per control step ``dt`` [s] (documented models, all in the valve frame: origin the handle centre, x into
the panel):

* **Camera** (2012: +-0.005 m): every ``camera_period`` steps it measures the tip position relative to
  the valve, ``z = p_tip - p_valve + w``, ``w ~ N(0, std^2 I)``, when the handle is inside the camera's
  cone (half-angle ``fov/2`` about the vehicle's forward axis: the Girona 500's front camera; the MJCF's
  in-hand camera points down while the arm is folded) and closer than ``max_range``; each sample is lost with probability ``dropout`` (drop-outs) and is an outlier (a
  0.1 m-scale jump) with probability ``outlier``.
* **AHRS/IMU** (2012: 0.5 m/s^2), every step: the tip's acceleration in the valve frame (the vehicle's
  AHRS acceleration plus the arm's known kinematics; :mod:`vjax.estimation.ekf` docstring) + noise,
  from finite differences of the true tip velocity.
* **F/T** (the MJCF's ``ft`` site): the world's reading rotated into the valve frame, plus the modelled
  grasp torque about the approach axis, plus N(0, ft_std^2) noise.

The EKF is :mod:`vjax.estimation.ekf`'s constant-acceleration model and gated Joseph update run one
step at a time (the same ``_update``), so the mission's estimate is the tested filter's. Optionally (not in
the 2012 filter; ``MissionConfig.ekf_velocity_std`` > 0) a **navigation aid**: the tip's velocity from the
vehicle's navigation (DVL, AHRS and the arm's kinematics) as a measurement of the relative velocity, whose noise
holds the panel's own unseen velocity; the AHRS alone (0.5 m/s^2) dead-reckons a velocity error that grows
through long camera gaps. That noise is white about zero, so the aid also pulls the estimated panel speed toward
zero (``MissionConfig.ekf_velocity_std``'s comment). The aid can instead run through camera gaps only
(:func:`aid_schedule`, ``MissionConfig.ekf_gap_aid_s``, the mission's default since 2026-12-22): the 2012 filter
while the camera sees the valve, the aid once no sample has come for a set time (0.5 s by default; 1 s until the
twenty-second session).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vjax.estimation import ekf
from vjax.numerics import matmul
from vjax.validation import check_array, concrete


def camera_visible(tip, gripper_axis, handle, fov_deg: float, max_range: float):
    """``()`` bool: the handle (world point) lies in the cone about ``gripper_axis`` from ``tip``."""
    d = handle - tip
    r = jnp.linalg.norm(d) + 1e-9
    cos = jnp.dot(d, gripper_axis) / r
    return (r < max_range) & ((cos >= jnp.cos(jnp.deg2rad(fov_deg / 2))) | (r < 0.08))


def camera_sample(key, p_true, visible, tick, std, dropout, outlier):
    """``(z (3,), received ())``: one camera sample of the tip position in the valve frame."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    z = p_true + std * jax.random.normal(k1, (3,), p_true.dtype)
    bad = jax.random.uniform(k3, ()) < outlier
    z = jnp.where(bad, z + 0.1 * jax.random.normal(k4, (3,), p_true.dtype), z)
    received = tick & visible & (jax.random.uniform(k2, ()) >= dropout)
    return z, received


def camera_age(age, dt, received):
    """``()`` [s] the time since the last camera sample after this step: 0 where one is ``received``, else
    ``age + dt``."""
    return jnp.where(received, 0.0, age + dt)


def aid_schedule(always_std, gap_s, gap_std, age, dt, received):
    """``(mask (), std ())`` of the navigation aid's update this step: always where ``always_std`` > 0 (with that
    noise [m/s]), else only in a camera gap, when no sample is ``received`` now and the last one came ``gap_s``
    [s] or more ago (``age``: :func:`camera_age` before this step, so ``age + dt`` is the time since that sample;
    compared with half a step of slack, so that a float32 sum of steps that rounds below ``gap_s`` does not start
    the aid a step late), with noise ``gap_std``; ``gap_s`` inf: never."""
    always = always_std > 0
    in_gap = ~received & (age + dt >= gap_s - 0.5 * dt)
    return always | in_gap, jnp.where(always, always_std, gap_std)


def ekf_init(p0, position_std: float = 0.1, dtype=jnp.float32):
    """EKF state (mean (9,), cov (9, 9)) at ``p0 (3,)`` with ``position_std`` [m], velocity 0.1 m/s,
    acceleration 0.5 m/s^2 standard deviations."""
    mean = jnp.zeros(9, dtype).at[:3].set(p0)
    var = jnp.concatenate([jnp.full(3, position_std ** 2), jnp.full(3, 0.01), jnp.full(3, 0.25)]).astype(dtype)
    return mean, jnp.diag(var)


def gate_reset(mean, cov, rejected, z_camera, received, used, raw_velocity, after, position_std: float = 0.1):
    """Restart the EKF at the camera once its innovation gate has rejected ``after`` camera samples in a row (not
    in the 2012 filter; ``MissionConfig.ekf_gate_reset``). After an accepted outlier the estimate and its velocity
    jump, and the gate rejects the correct samples that follow until the covariance has grown past the error
    (:mod:`vjax.estimation.ekf`'s gate note: "reset the filter then"); while the robot acts on the wrong estimate
    that may be never.

    ``mean (9,)``, ``cov (9, 9)``: the filter after this step's updates; ``rejected ()`` int32: rejections in a row
    before this step; ``z_camera (3,)`` [m]; ``received`` / ``used`` () bool: a sample arrived / passed the gate;
    ``raw_velocity (3,)`` [m/s]: the raw camera's finite-difference velocity (the restart's velocity); ``after``
    () int: the count that restarts the filter (0: never). Returns ``(mean, cov, rejected)``: on a restart the
    position is the sample, the velocity ``raw_velocity``, the acceleration 0, the covariance :func:`ekf_init`'s
    (``position_std``) and the count 0. ValueError naming the argument for a wrong shape, a non-finite concrete
    ``mean`` / ``cov`` / ``z_camera`` / ``raw_velocity`` or a concrete ``after`` < 0 (shapes are checked under
    ``jit`` too)."""
    for name, x, shape, finite in (("mean", mean, (9,), True), ("cov", cov, (9, 9), True),
                                   ("rejected", rejected, (), False), ("z_camera", z_camera, (3,), True),
                                   ("received", received, (), False), ("used", used, (), False),
                                   ("raw_velocity", raw_velocity, (3,), True), ("after", after, (), False)):
        check_array(name, x, shape, finite=finite)
    count = concrete(after)
    if count is not None and int(count) < 0:
        raise ValueError(f"after: expected an integer >= 0 (0: never restart), got {count}")
    rejected = jnp.where(received & ~used, rejected + 1, jnp.where(used, 0, rejected)).astype(jnp.int32)
    reset = (after > 0) & (rejected >= after)
    mean0, cov0 = ekf_init(jnp.asarray(z_camera, mean.dtype), position_std, mean.dtype)
    mean0 = mean0.at[3:6].set(jnp.asarray(raw_velocity, mean.dtype))
    return (jnp.where(reset, mean0, mean), jnp.where(reset, cov0, cov),
            jnp.where(reset, 0, rejected).astype(jnp.int32))


def ekf_step(params: ekf.EKFParams, mean, cov, z_camera, camera_mask, z_imu, imu_mask, z_velocity=None,
             velocity_std=None, velocity_mask=None):
    """One predict + camera update + IMU update (2012 §3.1; :func:`vjax.estimation.ekf._filter`'s body), then,
    where ``z_velocity (3,)`` is given and ``velocity_mask`` set, a velocity update ``z = v + w``,
    ``w ~ N(0, velocity_std^2 I)`` (the navigation aid: not in the 2012 filter). Returns
    ``(mean, cov, camera_used)``. ValueError naming the argument for an aid given in part or of a wrong shape."""
    if z_velocity is not None:
        if velocity_std is None or velocity_mask is None:
            raise ValueError("ekf_step: z_velocity needs velocity_std (> 0) and velocity_mask too")
        for name, x, shape in (("z_velocity", z_velocity, (3,)), ("velocity_std", velocity_std, ()),
                               ("velocity_mask", velocity_mask, ())):
            check_array(name, x, shape)
    f, q = ekf.transition_matrices(params.dt, params.jerk_psd)
    f, q = f.astype(mean.dtype), q.astype(mean.dtype)
    mean = matmul(f, mean)
    cov = matmul(matmul(f, cov), f.T) + q
    mean, cov, used, _ = ekf._update(mean, cov, z_camera, ekf.camera_model, params.camera_std, params.camera_gate,
                                     camera_mask)
    eye = jnp.eye(3, dtype=mean.dtype)
    mean, cov, _, _ = ekf._update(mean, cov, z_imu, lambda x: ekf.imu_model(x, eye), params.imu_std,
                                  params.imu_gate, imu_mask)
    if z_velocity is not None:
        mean, cov, _, _ = ekf._update(mean, cov, z_velocity, ekf.velocity_model, velocity_std, float("inf"),
                                      velocity_mask)
    return mean, cov, used
