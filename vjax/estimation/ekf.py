"""The valve-tracking EKF of Carrera et al. 2012, "Towards Autonomous Robotic Valve Turning", §3.1.

Model (§3.1): "the movement of the end effector towards the valve is represented as a model with a
constant acceleration, and the measurements of the system are the position of the valve obtained using
a camera, and the acceleration of the vehicle obtained using an AHRS. The orientation of the vehicle is
also considered as a control signal." The reference frame is centred on the valve (eq. 1,
:func:`valve_transform`); noise "for the camera it is +-0.005 m, and for the AHRS it is +-0.5 m/s^2";
the two sensors run at different rates and the EKF "fill[s] in the gaps" of the camera data (§3.3).

State ``x = [p (3), v (3), a (3)]`` (9,): position [m], velocity [m/s] and acceleration [m/s^2] of the
tracked point (the end-effector) in the valve frame. Per filter step of ``dt`` [s]:

* predict: ``x <- F x``, ``P <- F P F^T + Q`` with the constant-acceleration transition
  ``F = [[I, dt I, dt^2/2 I], [0, I, dt I], [0, 0, I]]`` and the continuous white-jerk process noise of
  spectral density ``q`` [m^2/s^5] per axis, ``Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2],
  [dt^3/6, dt^2/2, dt]] (x) I`` (the continuous Wiener-process-acceleration model of Bar-Shalom, Li &
  Kirubarajan 2001, ch. 6; filterpy's ``Q_continuous_white_noise(3, dt, q)`` per axis);
* camera update (where ``camera_mask`` is set and the sample passes the gate): ``z = p + w``,
  ``w ~ N(0, camera_std^2 I)``;
* AHRS/IMU update (where ``imu_mask`` is set): ``z = R^T a + w``, ``w ~ N(0, imu_std^2 I)``, with ``R``
  (3, 3) the orientation input (the AHRS frame -> valve frame rotation; identity when not given). The
  acceleration is taken as gravity-compensated (the AHRS's linear acceleration output). The AHRS sits
  on the vehicle while the state is the tracked point's: the caller adds the arm's own (known,
  commanded) acceleration to the AHRS reading, or tracks the vehicle's point. The valve frame is
  taken as inertial: a moving (oscillating) panel enters only through the process noise.

:func:`velocity_model` (``z = v + w``) is the velocity row for a navigation aid
(:func:`vjax.mission.sensing.ekf_step`; not in the 2012 filter).

Each update is the EKF update with the measurement Jacobian ``H = dh/dx`` evaluated by ``jax.jacfwd``
at the predicted mean, and the Joseph-form covariance ``P <- (I - K H) P (I - K H)^T + K R K^T`` (as
filterpy's ``ExtendedKalmanFilter.update``). The updates are sequential (camera first, then IMU), which
for independent sensor noise equals one stacked update. Every model here is linear in the state (the
orientation is an input), so the EKF is the exact Kalman filter; tests/test_ekf.py checks that, and
checks it against filterpy. Multi-rate: the filter steps at the fast (IMU) rate; a sensor's update only
applies where its mask is True, so between camera samples the position is predicted and corrected
through the IMU's acceleration (the gaps are filled).

Innovation gate (outliers): a camera sample whose normalised innovation squared
``d^2 = nu^T S^-1 nu`` (nu = z - H x, S = H P H^T + R) exceeds ``camera_gate`` is rejected (treated as
missing). Under the model d^2 is chi-square with 3 degrees of freedom, so the default gate
:data:`CHI2_3DOF_999` = 16.266 rejects 0.1 % of valid samples. After a long gap P grows, S grows and
the gate widens with it, so the filter re-acquires the valve; a gate can still lock out a real jump (a
moved panel) that is larger than the grown uncertainty: reset the filter then. ``imu_gate`` defaults to
infinity (no gate). Latency is NOT compensated: a delayed camera sample is used as if current.

Why a small pure-JAX filter and not a library: the issue's reference (docs/reference/mjx_hydrodynamics.md,
"Filtering libraries") found dynamax 1.0.3's ``extended_kalman_filter`` turns every output NaN for NaN
(missing) emissions (missing-data support is the open dynamax#406; a huge R on missing rows is the
workaround, which also breaks a gate), and cuthbert 0.1.1 is an early release; neither offers a
per-sensor gate or a per-sensor rate mask, neither is pinned in this project, and neither was checked
against jax 0.10.2. The filter is a few lines of ``lax.scan``; a dependency would not shorten it.

Shapes: one trial takes ``(T, 3)`` measurements and ``(T,)`` masks (T filter steps); :func:`ekf_filter_batch`
``vmap``s over a leading trial axis. The prior ``(mean (9,), cov (9, 9))`` is the state one step BEFORE
the first sample (the first scan step predicts, then updates, as filterpy's loop does).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.auv.fossen import rotation_matrix
from vjax.numerics import einsum, matmul
from vjax.validation import check_array, check_instance, check_shape, concrete

STATE_DIM = 9
CHI2_3DOF_999 = 16.266236196238  # chi-square 3 dof, 99.9 % quantile (scipy.stats.chi2.ppf(0.999, 3))


@struct.dataclass
class EKFParams:
    """Noise and gate, leaves so they can be traced / vmapped. ``dt`` [s] (the filter step, static).

    ``camera_std`` [m] (2012: 0.005), ``imu_std`` [m/s^2] (2012: 0.5), ``jerk_psd`` q [m^2/s^5] per axis
    (a tuning choice: the 2012 paper gives none), ``camera_gate`` / ``imu_gate`` d^2 thresholds (> 0,
    ``inf`` for none)."""

    camera_std: jax.Array = 0.005
    imu_std: jax.Array = 0.5
    jerk_psd: jax.Array = 1.0
    camera_gate: jax.Array = CHI2_3DOF_999
    imu_gate: jax.Array = float("inf")
    dt: float = struct.field(pytree_node=False, default=0.01)


@struct.dataclass
class EKFState:
    """Mean ``(9,)`` = [p, v, a] and covariance ``(9, 9)``."""

    mean: jax.Array
    cov: jax.Array


@struct.dataclass
class EKFResult:
    """Filtered ``mean (T, 9)``, ``cov (T, 9, 9)``; ``camera_used (T,)`` (mask and gate passed),
    ``camera_nis (T,)`` the camera's d^2 (computed on every step, meaningful where masked in)."""

    mean: jax.Array
    cov: jax.Array
    camera_used: jax.Array
    camera_nis: jax.Array


def transition_matrices(dt: float, jerk_psd=1.0):
    """``(F (9, 9), Q (9, 9))`` of the constant-acceleration model (module docstring), state [p, v, a]."""
    f1 = jnp.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q1 = jnp.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6], [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                    [dt ** 3 / 6, dt ** 2 / 2, dt]])
    eye = jnp.eye(3)
    return jnp.kron(f1, eye), jerk_psd * jnp.kron(q1, eye)


def camera_model(x):
    """h_camera(x) = p, ``(3,)``."""
    return x[:3]


def imu_model(x, rotation):
    """h_imu(x, R) = R^T a, ``(3,)``: the valve-frame acceleration seen in the AHRS frame."""
    return matmul(rotation.T, x[6:9])


def velocity_model(x):
    """h_velocity(x) = v, ``(3,)``: a velocity measurement of the tracked point (the navigation aid of
    :func:`vjax.mission.sensing.ekf_step`)."""
    return x[3:6]


def _update(mean, cov, z, h, std, gate, mask):
    """One gated, masked EKF update; returns (mean, cov, used, d^2)."""
    z_hat = h(mean)
    jac = jax.jacfwd(h)(mean)  # (3, 9)
    r = (std ** 2) * jnp.eye(3, dtype=mean.dtype)
    s = matmul(matmul(jac, cov), jac.T) + r
    s = (s + s.T) / 2
    pht = matmul(cov, jac.T)  # (9, 3)
    gain = jnp.linalg.solve(s, pht.T).T  # K = P H^T S^-1
    nu = z - z_hat
    nis = matmul(nu, jnp.linalg.solve(s, nu))
    used = mask & (nis <= gate)
    ikh = jnp.eye(STATE_DIM, dtype=mean.dtype) - matmul(gain, jac)
    new_cov = matmul(matmul(ikh, cov), ikh.T) + matmul(matmul(gain, r), gain.T)
    new_mean = mean + matmul(gain, nu)
    return jnp.where(used, new_mean, mean), jnp.where(used, new_cov, cov), used, nis


def _filter(params: EKFParams, camera, camera_mask, imu, imu_mask, rotation, prior: EKFState) -> EKFResult:
    f, q = transition_matrices(params.dt, params.jerk_psd)
    f, q = f.astype(prior.mean.dtype), q.astype(prior.mean.dtype)

    def step(carry, inputs):
        mean, cov = carry
        zc, mc, za, ma, rot = inputs
        mean = matmul(f, mean)
        cov = matmul(matmul(f, cov), f.T) + q
        mean, cov, used, nis = _update(mean, cov, zc, camera_model, params.camera_std, params.camera_gate, mc)
        mean, cov, _, _ = _update(mean, cov, za, lambda x: imu_model(x, rot), params.imu_std, params.imu_gate, ma)
        return (mean, cov), (mean, cov, used, nis)

    _, (mean, cov, used, nis) = jax.lax.scan(step, (prior.mean, prior.cov),
                                             (camera, camera_mask, imu, imu_mask, rotation))
    return EKFResult(mean=mean, cov=cov, camera_used=used, camera_nis=nis)


_filter_jit = jax.jit(_filter)
_filter_batch_jit = jax.jit(jax.vmap(_filter, in_axes=(None, 0, 0, 0, 0, 0, 0)))


def _check_positive(name: str, x, allow_inf: bool = False) -> None:
    check_shape(name, x, ())
    value = concrete(x)
    if value is None:
        return
    value = float(value)
    if np.isnan(value) or value <= 0 or (np.isinf(value) and not allow_inf):
        expected = "a positive number (inf: no gate)" if allow_inf else "a positive finite number"
        raise ValueError(f"{name}: expected {expected}, got {value!r}")


def validate_params(params: EKFParams, name: str = "params") -> None:
    """Positive finite noise levels and ``jerk_psd``, positive gates (inf allowed), positive ``dt``."""
    check_instance(name, params, EKFParams)
    for field in ("camera_std", "imu_std", "jerk_psd"):
        _check_positive(f"{name}.{field}", getattr(params, field))
    for field in ("camera_gate", "imu_gate"):
        _check_positive(f"{name}.{field}", getattr(params, field), allow_inf=True)
    if not (isinstance(params.dt, (int, float)) and np.isfinite(params.dt) and params.dt > 0):
        raise ValueError(f"{name}.dt: expected a positive finite step [s], got {params.dt!r}")


def default_prior(dtype=None) -> EKFState:
    """A vague prior: zero mean, covariance diag(1 m^2, 1 (m/s)^2, 1 (m/s^2)^2)."""
    dtype = dtype or jnp.zeros(()).dtype
    return EKFState(mean=jnp.zeros(STATE_DIM, dtype), cov=jnp.eye(STATE_DIM, dtype=dtype))


def _prepare(params, camera, camera_mask, imu, imu_mask, rotation, prior, batch: tuple):
    validate_params(params)
    lead = (None,) * len(batch)
    t = check_shape("camera", camera, (*lead, None, 3), what="camera positions in the valve frame [m]")[-2]
    b = tuple(check_shape("camera", camera, (*lead, t, 3)))[:-2]
    check_shape("camera_mask", camera_mask, (*b, t), what=f"one flag per filter step (T = {t})")
    check_shape("imu", imu, (*b, t, 3), what="AHRS accelerations [m/s^2]")
    check_shape("imu_mask", imu_mask, (*b, t), what=f"one flag per filter step (T = {t})")
    # Masked-out samples may hold anything (NaN for 'no sample'): replaced by zeros before the scan.
    for name, z, m in (("camera", camera, camera_mask), ("imu", imu, imu_mask)):
        zc, mc = concrete(z), concrete(m)
        if zc is not None and mc is not None:
            bad = ~np.isfinite(zc).all(axis=-1) & np.asarray(mc, bool)
            if bad.any():
                raise ValueError(f"{name}: expected finite values where {name}_mask is set, got "
                                 f"{int(bad.sum())} non-finite samples (first at {tuple(np.argwhere(bad)[0])})")
    dtype = jnp.result_type(jnp.asarray(camera).dtype, jnp.zeros(()).dtype)
    if rotation is None:
        rotation = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (*b, t, 3, 3))
    else:
        check_array("rotation", rotation, (*b, t, 3, 3), what="AHRS frame -> valve frame rotation per step")
    if prior is None:
        prior = default_prior(dtype)
        if b:
            prior = jax.tree.map(lambda x: jnp.broadcast_to(x, (*b, *x.shape)), prior)
    else:
        check_instance("prior", prior, EKFState)
        check_array("prior.mean", prior.mean, (*b, STATE_DIM), what="[p, v, a] in the valve frame")
        check_array("prior.cov", prior.cov, (*b, STATE_DIM, STATE_DIM))
    camera_mask = jnp.asarray(camera_mask, bool)
    imu_mask = jnp.asarray(imu_mask, bool)
    camera = jnp.where(camera_mask[..., None], jnp.asarray(camera, dtype), 0.0)
    imu = jnp.where(imu_mask[..., None], jnp.asarray(imu, dtype), 0.0)
    prior = EKFState(mean=jnp.asarray(prior.mean, dtype), cov=jnp.asarray(prior.cov, dtype))
    return camera, camera_mask, imu, imu_mask, jnp.asarray(rotation, dtype), prior


def ekf_filter(params: EKFParams, camera, camera_mask, imu, imu_mask, rotation=None,
               prior: EKFState | None = None) -> EKFResult:
    """Filter one trial: ``camera (T, 3)`` [m] valve-frame positions, ``camera_mask (T,)``, ``imu (T, 3)``
    [m/s^2], ``imu_mask (T,)``, optional ``rotation (T, 3, 3)`` (AHRS -> valve frame) and ``prior``
    (default :func:`default_prior`). Samples where the mask is False are ignored (may be NaN).
    Validated, then jitted; the core (:func:`_filter`) is pure and may be vmapped or jitted directly."""
    args = _prepare(params, camera, camera_mask, imu, imu_mask, rotation, prior, ())
    return _filter_jit(params, *args)


def ekf_filter_batch(params: EKFParams, camera, camera_mask, imu, imu_mask, rotation=None,
                     prior: EKFState | None = None) -> EKFResult:
    """:func:`ekf_filter` vmapped over a leading trial axis B: ``camera (B, T, 3)``, masks ``(B, T)``,
    ``rotation (B, T, 3, 3)``, ``prior`` leaves ``(B, 9)`` / ``(B, 9, 9)``; the same ``params`` for all."""
    args = _prepare(params, camera, camera_mask, imu, imu_mask, rotation, prior, (None,))
    return _filter_batch_jit(params, *args)


def valve_transform(rpy, position):
    """2012 eq. 1: the homogeneous matrix ``(4, 4)`` of the valve in the tracker (world) frame,
    ``[[R(alpha, beta, gamma), P], [0, 1]]`` with the RPY rotation R = Rz(gamma) Ry(beta) Rx(alpha)
    (:func:`vjax.auv.fossen.rotation_matrix`); ``rpy (3,)`` [rad], ``position (3,)`` [m]."""
    check_array("rpy", rpy, (3,), what="valve roll, pitch, yaw [rad]")
    check_array("position", position, (3,), what="valve position in the tracker frame [m]")
    rpy, position = jnp.asarray(rpy), jnp.asarray(position)
    r = rotation_matrix(rpy[0], rpy[1], rpy[2])
    top = jnp.concatenate([r, position[:, None]], axis=1)
    bottom = jnp.concatenate([jnp.zeros((1, 3), r.dtype), jnp.ones((1, 1), r.dtype)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def _check_transform(transform):
    check_array("transform", transform, (4, 4), what="a homogeneous transform (valve_transform)")
    return jnp.asarray(transform)


def to_valve_frame(transform, points):
    """Tracker-frame points ``(..., 3)`` -> valve frame: ``R^T (p - P)`` (the inverse of eq. 1)."""
    transform = _check_transform(transform)
    check_array("points", points, (..., 3), what="points (x, y, z) [m]")
    return einsum("...i,ij->...j", jnp.asarray(points) - transform[:3, 3], transform[:3, :3])


def from_valve_frame(transform, points):
    """Valve-frame points ``(..., 3)`` -> tracker frame: ``R p + P`` (eq. 1 applied)."""
    transform = _check_transform(transform)
    check_array("points", points, (..., 3), what="points (x, y, z) [m]")
    return einsum("ij,...j->...i", transform[:3, :3], jnp.asarray(points)) + transform[:3, 3]
