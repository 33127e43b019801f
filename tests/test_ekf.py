"""The valve-tracking EKF (Carrera et al. 2012 §3.1) against filterpy and the exact linear Kalman filter;
gaps filled by the IMU, the innovation gate, jit/vmap, bad inputs, the valve-frame transform (eq. 1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import ExtendedKalmanFilter

from vjax.auv.fossen import rotation_matrix
from vjax.dmp.frames import TargetFrame, points_to_frame
from vjax.estimation import ekf as ekf_mod
from vjax.estimation.ekf import (
    CHI2_3DOF_999,
    EKFParams,
    EKFState,
    ekf_filter,
    ekf_filter_batch,
    from_valve_frame,
    to_valve_frame,
    transition_matrices,
    valve_transform,
)

pytestmark = pytest.mark.usefixtures("x64")

DT, T, CAMERA_PERIOD = 0.01, 300, 10
GAP = (100, 150)  # no camera sample in [100, 150): a 0.5 s gap
OMEGA = 2 * np.pi * 0.5


def truth(t):
    """Position, velocity, acceleration (T, 3) of a smooth 3-D motion (about 0.1 m, 1 m/s^2)."""
    phase = np.array([0.0, 1.0, 2.0])
    amp = np.array([0.1, 0.08, 0.05])
    s = np.sin(OMEGA * t[:, None] + phase)
    c = np.cos(OMEGA * t[:, None] + phase)
    return amp * s, amp * OMEGA * c, -amp * OMEGA ** 2 * s


def rz(yaw):
    c, s, z, o = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def make_sequence(seed):
    rng = np.random.default_rng(seed)
    t = DT * np.arange(1, T + 1)
    p, _, a = truth(t)
    yaw = 0.3 * np.sin(0.7 * t)  # a time-varying AHRS orientation (the 2012 "control signal")
    rot = np.einsum("tij,jk->tik", rz(yaw), np.asarray(rotation_matrix(0.05, -0.02, 0.0)))
    camera_mask = (np.arange(T) % CAMERA_PERIOD == 0)
    camera_mask[GAP[0]:GAP[1]] = False
    camera = p + 0.005 * rng.standard_normal((T, 3))
    camera[~camera_mask] = np.nan
    imu_mask = np.ones(T, bool)
    imu = np.einsum("tji,tj->ti", rot, a) + 0.5 * rng.standard_normal((T, 3))  # R^T a + noise
    return dict(camera=camera, camera_mask=camera_mask, imu=imu, imu_mask=imu_mask, rotation=rot, p=p, a=a)


@pytest.fixture(scope="module")
def seq():
    return make_sequence(0)


@pytest.fixture(scope="module")
def prior():
    mean = np.zeros(9)
    cov = np.diag([0.01] * 3 + [0.1] * 3 + [1.0] * 3)
    return EKFState(mean=jnp.asarray(mean), cov=jnp.asarray(cov))


PARAMS = EKFParams(camera_std=0.005, imu_std=0.5, jerk_psd=2.0, camera_gate=float("inf"), dt=DT)


def run(params, seq, prior, **overrides):
    s = {**seq, **overrides}
    return ekf_filter(params, s["camera"], s["camera_mask"], s["imu"], s["imu_mask"], s["rotation"], prior)


@pytest.fixture(scope="module")
def result(seq, prior):
    return run(PARAMS, seq, prior)


def test_transition_matches_filterpy_q():
    f, q = transition_matrices(DT, 2.0)
    q1 = Q_continuous_white_noise(dim=3, dt=DT, spectral_density=2.0)
    np.testing.assert_allclose(np.asarray(q), np.kron(q1, np.eye(3)), rtol=1e-12, atol=0)
    x = np.arange(9.0)
    np.testing.assert_allclose(np.asarray(f) @ x, np.concatenate(
        [x[:3] + DT * x[3:6] + DT ** 2 / 2 * x[6:], x[3:6] + DT * x[6:], x[6:]]), rtol=1e-14)


def test_equals_filterpy_on_a_sequence_with_gaps(seq, prior, result):
    f, q = transition_matrices(DT, 2.0)
    kf = ExtendedKalmanFilter(dim_x=9, dim_z=3)
    kf.F, kf.Q = np.asarray(f), np.asarray(q)
    kf.x, kf.P = np.asarray(prior.mean)[:, None].copy(), np.asarray(prior.cov).copy()
    hc = np.hstack([np.eye(3), np.zeros((3, 6))])
    means, covs = [], []
    for k in range(T):
        kf.predict()
        if seq["camera_mask"][k]:
            kf.update(seq["camera"][k][:, None], lambda x: hc, lambda x: hc @ x, R=0.005 ** 2 * np.eye(3))
        if seq["imu_mask"][k]:
            ha = np.hstack([np.zeros((3, 6)), seq["rotation"][k].T])
            kf.update(seq["imu"][k][:, None], lambda x, ha=ha: ha, lambda x, ha=ha: ha @ x, R=0.25 * np.eye(3))
        means.append(kf.x[:, 0].copy())
        covs.append(kf.P.copy())
    np.testing.assert_allclose(np.asarray(result.mean), np.array(means), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(result.cov), np.array(covs), rtol=1e-8, atol=1e-13)
    assert bool(np.all(np.asarray(result.camera_used) == seq["camera_mask"]))


def test_equals_the_exact_linear_kalman_filter(seq, prior, result):
    """Stacked (not sequential) update of the rows present, textbook covariance P = (I - K H) P."""
    f, q = (np.asarray(m) for m in transition_matrices(DT, 2.0))
    x, p = np.asarray(prior.mean).copy(), np.asarray(prior.cov).copy()
    means = []
    for k in range(T):
        x, p = f @ x, f @ p @ f.T + q
        rows, zs, rs = [], [], []
        if seq["camera_mask"][k]:
            rows.append(np.hstack([np.eye(3), np.zeros((3, 6))]))
            zs.append(seq["camera"][k])
            rs += [0.005 ** 2] * 3
        if seq["imu_mask"][k]:
            rows.append(np.hstack([np.zeros((3, 6)), seq["rotation"][k].T]))
            zs.append(seq["imu"][k])
            rs += [0.25] * 3
        if rows:
            h, z, r = np.vstack(rows), np.concatenate(zs), np.diag(rs)
            gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
            x = x + gain @ (z - h @ x)
            p = (np.eye(9) - gain @ h) @ p
        means.append(x)
    np.testing.assert_allclose(np.asarray(result.mean), np.array(means), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(result.cov[-1]), p, rtol=1e-7, atol=1e-12)


def test_gap_filled_by_the_imu(seq, prior, result):
    gap = slice(GAP[0] + 1, GAP[1])
    error = np.linalg.norm(np.asarray(result.mean[:, :3]) - seq["p"], axis=1)
    no_imu = run(PARAMS, seq, prior, imu_mask=np.zeros(T, bool))
    error_no_imu = np.linalg.norm(np.asarray(no_imu.mean[:, :3]) - seq["p"], axis=1)
    last = seq["camera"][GAP[0] - CAMERA_PERIOD]  # the last sample before the gap, held
    error_hold = np.linalg.norm(last - seq["p"][gap], axis=1)
    # Away from the gap the filter is at the camera's precision (5 mm per axis); inside the 0.5 s gap the
    # IMU (0.5 m/s^2 noise) keeps it within 3.5 cm, where the held last sample is off by up to 16 cm and
    # the constant-acceleration prediction without the IMU by 13 cm (seed 0: 2.7 cm, 16 cm, 13 cm).
    assert np.max(error[50:GAP[0]]) < 0.02
    assert np.max(error[gap]) < 0.035
    assert np.max(error_hold) > 0.12
    assert np.max(error_no_imu[gap]) > 3 * np.max(error[gap])
    # The filter is consistent: every position error within 4.5 of its own standard deviations.
    sd = np.sqrt(np.asarray(result.cov[:, [0, 1, 2], [0, 1, 2]]))
    assert np.max(np.abs(np.asarray(result.mean[:, :3]) - seq["p"]) / sd) < 4.5
    # The covariance grows in the gap and collapses at the first camera sample after it.
    var = np.asarray(result.cov[:, 0, 0])
    assert var[GAP[1] - 1] > 10 * var[GAP[0] - 1]
    assert var[GAP[1]] < var[GAP[1] - 1] / 10


def test_outlier_rejected_by_the_gate(seq, prior):
    k = 60  # a camera sample
    assert seq["camera_mask"][k]
    camera = seq["camera"].copy()
    camera[k] += np.array([0.3, -0.2, 0.1])
    gated = EKFParams(camera_std=0.005, imu_std=0.5, jerk_psd=2.0, camera_gate=CHI2_3DOF_999, dt=DT)
    out = run(gated, seq, prior, camera=camera)
    used = np.asarray(out.camera_used)
    assert not used[k] and float(out.camera_nis[k]) > 1e3
    assert bool(np.all(used[np.arange(T) != k] == seq["camera_mask"][np.arange(T) != k]))
    mask = seq["camera_mask"].copy()
    mask[k] = False
    masked = run(gated, seq, prior, camera=camera, camera_mask=mask)
    np.testing.assert_allclose(np.asarray(out.mean), np.asarray(masked.mean), rtol=0, atol=1e-14)
    # Without the gate the outlier drags the estimate by more than 10 cm; with it the error stays at the
    # camera's level (3-D norm of 5 mm per axis, under 2 cm).
    ungated = run(PARAMS, seq, prior, camera=camera)
    assert np.linalg.norm(np.asarray(ungated.mean[k, :3]) - seq["p"][k]) > 0.1
    assert np.linalg.norm(np.asarray(out.mean[k, :3]) - seq["p"][k]) < 0.02


def test_gate_matches_the_chi_square_quantile():
    from scipy.stats import chi2
    assert CHI2_3DOF_999 == pytest.approx(chi2.ppf(0.999, 3), rel=1e-10)


def test_batch_equals_plain_calls(prior):
    """vmap over trials (ekf_filter_batch) equals one call per trial; the unjitted core under vmap equals
    the jitted entry point in test_vmap_over_noise_parameters."""
    seqs = [make_sequence(s) for s in (1, 2)]
    stack = {key: np.stack([s[key] for s in seqs]) for key in ("camera", "camera_mask", "imu", "imu_mask", "rotation")}
    priors = EKFState(mean=jnp.broadcast_to(prior.mean, (2, 9)), cov=jnp.broadcast_to(prior.cov, (2, 9, 9)))
    batch = ekf_filter_batch(PARAMS, stack["camera"], stack["camera_mask"], stack["imu"], stack["imu_mask"],
                             stack["rotation"], priors)
    for i, s in enumerate(seqs):
        single = run(PARAMS, s, prior)
        np.testing.assert_allclose(np.asarray(batch.mean[i]), np.asarray(single.mean), rtol=1e-12, atol=1e-14)


def test_vmap_over_noise_parameters(seq, prior):
    stds = jnp.array([0.005, 0.02])
    f = jax.vmap(lambda std: ekf_mod._filter(EKFParams(camera_std=std, camera_gate=jnp.inf, jerk_psd=2.0, dt=DT),
                                             jnp.nan_to_num(jnp.asarray(seq["camera"])),
                                             jnp.asarray(seq["camera_mask"]),
                                             jnp.asarray(seq["imu"]), jnp.asarray(seq["imu_mask"]),
                                             jnp.asarray(seq["rotation"]), prior).mean)
    out = f(stds)
    np.testing.assert_allclose(np.asarray(out[0]), np.asarray(run(PARAMS, seq, prior).mean), rtol=1e-12, atol=1e-14)
    other = EKFParams(camera_std=0.02, jerk_psd=2.0, camera_gate=float("inf"), dt=DT)
    np.testing.assert_allclose(np.asarray(out[1]), np.asarray(run(other, seq, prior).mean), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("change, name", [
    (dict(params=EKFParams(camera_std=float("nan"))), "params.camera_std"),
    (dict(params=EKFParams(imu_std=-0.5)), "params.imu_std"),
    (dict(params=EKFParams(camera_gate=float("nan"))), "params.camera_gate"),
    (dict(params=EKFParams(dt=0.0)), "params.dt"),
    (dict(camera=np.zeros((20, 2))), "camera"),
    (dict(camera_mask=np.ones(19, bool)), "camera_mask"),
    (dict(imu=np.zeros((21, 3))), "imu"),
    (dict(imu_mask=np.ones((20, 1), bool)), "imu_mask"),
    (dict(rotation=np.zeros((20, 3))), "rotation"),
    (dict(camera=np.full((20, 3), np.nan)), "camera"),
    (dict(prior=EKFState(mean=np.zeros(6), cov=np.eye(9))), "prior.mean"),
])
def test_bad_inputs_raise_naming_the_argument(change, name):
    args = dict(params=EKFParams(), camera=np.zeros((20, 3)), camera_mask=np.ones(20, bool), imu=np.zeros((20, 3)),
                imu_mask=np.ones(20, bool), rotation=None, prior=None)
    args.update(change)
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        ekf_filter(**args)


def test_masked_out_nan_samples_are_ignored(seq, prior):
    camera = np.full((T, 3), np.nan)
    out = run(PARAMS, seq, prior, camera=camera, camera_mask=np.zeros(T, bool))
    reference = run(PARAMS, seq, prior, camera=np.zeros((T, 3)), camera_mask=np.zeros(T, bool))
    assert np.all(np.isfinite(np.asarray(out.mean)))
    np.testing.assert_array_equal(np.asarray(out.mean), np.asarray(reference.mean))


def test_batch_rejects_a_mask_of_the_wrong_length():
    with pytest.raises(ValueError, match="camera_mask"):
        ekf_filter_batch(EKFParams(), np.zeros((2, 20, 3)), np.ones((2, 19), bool), np.zeros((2, 20, 3)),
                         np.ones((2, 20), bool))


def test_valve_transform_eq1():
    rpy, pos = np.array([0.1, -0.2, 0.7]), np.array([1.0, -2.0, 0.5])
    k = np.asarray(valve_transform(rpy, pos))
    r = k[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(k[3], [0, 0, 0, 1])
    np.testing.assert_allclose(r, np.asarray(rotation_matrix(*rpy)), atol=1e-15)
    points = np.array([[0.3, 0.2, -0.1], [1.0, 1.0, 1.0]])
    inside = np.asarray(to_valve_frame(k, points))
    homogeneous = (np.linalg.inv(k) @ np.hstack([points, np.ones((2, 1))]).T).T[:, :3]
    np.testing.assert_allclose(inside, homogeneous, atol=1e-14)
    np.testing.assert_allclose(np.asarray(from_valve_frame(k, inside)), points, atol=1e-14)
    # With roll = pitch = 0 it is vjax.dmp.frames' yaw-only valve frame.
    flat = valve_transform(np.array([0.0, 0.0, 0.7]), pos)
    np.testing.assert_allclose(np.asarray(to_valve_frame(flat, points)),
                               np.asarray(points_to_frame(points, TargetFrame(position=jnp.asarray(pos),
                                                                              yaw=jnp.asarray(0.7)))), atol=1e-14)
    with pytest.raises(ValueError, match="rpy"):
        valve_transform(np.zeros(2), pos)
    with pytest.raises(ValueError, match="transform"):
        to_valve_frame(np.eye(3), points)


def test_all_products_at_full_precision(seq, prior):
    from test_numerics import assert_all_products_full_precision
    assert_all_products_full_precision(lambda c: ekf_mod._filter(PARAMS, c, jnp.asarray(seq["camera_mask"]),
                                                                 jnp.asarray(seq["imu"]), jnp.asarray(seq["imu_mask"]),
                                                                 jnp.asarray(seq["rotation"]), prior).mean,
                                       jnp.nan_to_num(jnp.asarray(seq["camera"])))


def test_sensor_models_feed_the_filter_and_the_gate_rejects_their_outliers(seq, prior):
    """vjax.estimation.sensors' camera (10 Hz, 20 % drop-outs, 30 % outliers of up to 0.5 m) and AHRS feed
    the EKF: the gate drops every outlier large enough to matter and keeps most good samples."""
    from vjax.estimation.sensors import CameraConfig, IMUConfig, camera_measurements, imu_measurements
    k_cam, k_imu = jax.random.split(jax.random.key(7))
    camera, mask, outlier = camera_measurements(
        k_cam, CameraConfig(period=CAMERA_PERIOD, dropout_prob=0.2, outlier_prob=0.3, outlier_scale=0.5),
        jnp.asarray(seq["p"]) + jnp.array([0.0, 0.0, 1.0]))  # 1 m in front of the lens
    camera = np.asarray(camera) - np.array([0.0, 0.0, 1.0])
    imu, imu_mask = imu_measurements(k_imu, IMUConfig(), jnp.einsum("tji,tj->ti", seq["rotation"], seq["a"]))
    gated = EKFParams(camera_std=0.005, imu_std=0.5, jerk_psd=2.0, dt=DT)
    out = run(gated, seq, prior, camera=camera, camera_mask=np.asarray(mask), imu=np.asarray(imu),
              imu_mask=np.asarray(imu_mask))
    used, mask, outlier = np.asarray(out.camera_used), np.asarray(mask), np.asarray(outlier)
    offset = np.linalg.norm(np.nan_to_num(camera) - seq["p"], axis=1)
    big = outlier & (offset > 0.05)
    assert big.sum() >= 3 and not used[big].any()
    good = mask & ~outlier
    assert used[good].mean() > 0.9
    error = np.linalg.norm(np.asarray(out.mean[:, :3]) - seq["p"], axis=1)
    assert np.max(error[50:]) < 0.04


def _mission_filter(params, prior, camera, camera_mask, imu, velocity, velocity_mask, velocity_std):
    """:func:`vjax.mission.sensing.ekf_step` (the mission's filter step) scanned over ``(T, 3)`` camera, AHRS
    (valve frame, every step) and velocity samples; returns the means ``(T, 9)`` and covariances ``(T, 9, 9)``."""
    from vjax.mission import sensing

    def step(carry, inputs):
        zc, mc, za, zv, mv = inputs
        mean, cov, _ = sensing.ekf_step(params, *carry, zc, mc, za, jnp.ones((), bool), zv, velocity_std, mv)
        return (mean, cov), (mean, cov)

    camera = np.where(np.asarray(camera_mask)[:, None], camera, 0.0)
    _, (mean, cov) = jax.jit(lambda xs: jax.lax.scan(step, (prior[0], prior[1]), xs))(
        (camera, camera_mask, imu, velocity, velocity_mask))
    return np.asarray(mean), np.asarray(cov)


def _aided_run(seq, prior, velocity, velocity_mask, velocity_std=0.05):
    """:func:`_mission_filter` over ``seq`` (:data:`PARAMS`) with a velocity measurement per step."""
    return _mission_filter(PARAMS, (prior.mean, prior.cov), seq["camera"], seq["camera_mask"], seq["imu_valve"],
                           velocity, velocity_mask, velocity_std)


@pytest.fixture(scope="module")
def long_gap(seq):
    """``seq`` with a 2.5 s camera gap, the AHRS in the valve frame and a navigation velocity (0.05 m/s noise)."""
    rng = np.random.default_rng(1)
    t = DT * np.arange(1, T + 1)
    _, v, a = truth(t)
    mask = seq["camera_mask"].copy()
    mask[50:] = False
    return {**seq, "camera_mask": mask, "imu_valve": a + 0.5 * rng.standard_normal((T, 3)),
            "velocity": v + 0.05 * rng.standard_normal((T, 3)), "v": v}


def test_velocity_aid_equals_the_exact_kalman_filter(long_gap, prior):
    """The navigation aid of the mission's filter step: the stacked exact KF with the row H = [0 I 0]."""
    s = long_gap
    every_other = np.arange(T) % 2 == 0  # the aid's own mask
    mean, cov = _aided_run(s, prior, s["velocity"], every_other)
    f, q = (np.asarray(m) for m in transition_matrices(DT, 2.0))
    x, p = np.asarray(prior.mean).copy(), np.asarray(prior.cov).copy()
    eye, zero = np.eye(3), np.zeros((3, 3))
    for k in range(T):
        x, p = f @ x, f @ p @ f.T + q
        rows, zs, rs = [np.hstack([zero, zero, eye])], [s["imu_valve"][k]], [0.25] * 3
        if s["camera_mask"][k]:
            rows.append(np.hstack([eye, zero, zero]))
            zs.append(s["camera"][k])
            rs += [0.005 ** 2] * 3
        if every_other[k]:
            rows.append(np.hstack([zero, eye, zero]))
            zs.append(s["velocity"][k])
            rs += [0.05 ** 2] * 3
        h, z, r = np.vstack(rows), np.concatenate(zs), np.diag(rs)
        gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
        x = x + gain @ (z - h @ x)
        p = (np.eye(9) - gain @ h) @ p
        np.testing.assert_allclose(mean[k], x, rtol=1e-7, atol=1e-10, err_msg=f"step {k}")
    np.testing.assert_allclose(cov[-1], p, rtol=1e-6, atol=1e-12)


def test_velocity_aid_bounds_the_drift_through_a_long_gap(long_gap, prior):
    """Through a 2.5 s camera gap the AHRS alone lets the position error grow (its velocity error integrates);
    a 0.05 m/s velocity measurement holds it (seed 1: 0.9 cm against 57 cm at the gap's end, velocity errors
    after 2 s 0.05 against 0.35 m/s)."""
    s = long_gap
    aided, aided_cov = _aided_run(s, prior, s["velocity"], np.ones(T, bool))
    alone, alone_cov = _aided_run(s, prior, s["velocity"], np.zeros(T, bool))
    err = lambda m: np.linalg.norm(m[:, :3] - s["p"], axis=1)  # noqa: E731
    assert np.max(err(aided)[30:50]) < 0.02 and np.max(err(alone)[30:50]) < 0.02  # both at the camera's precision
    assert err(aided)[-1] < 0.03 and err(alone)[-1] > 0.2
    v_err = lambda m: np.max(np.linalg.norm(m[200:, 3:6] - s["v"][200:], axis=1))  # noqa: E731
    assert v_err(aided) < 0.1 < 0.2 < v_err(alone)
    # the aided covariance stays small and the filter consistent (errors within 4.5 standard deviations)
    assert aided_cov[-1, 0, 0] < 0.01 * alone_cov[-1, 0, 0]
    sd = np.sqrt(aided_cov[:, [0, 1, 2], [0, 1, 2]])
    assert np.max(np.abs(aided[:, :3] - s["p"]) / sd) < 4.5


def _gap_schedule(camera_mask, always_std, gap_s, gap_std, dt=DT, dtype=jnp.float64):
    """:func:`vjax.mission.sensing.aid_schedule` stepped as the mission steps it (the camera's age carried by
    :func:`vjax.mission.sensing.camera_age`, in ``dtype``: the mission's is float32)."""
    from vjax.mission import sensing

    def step(age, received):
        mask, std = sensing.aid_schedule(always_std, jnp.asarray(gap_s, dtype), gap_std, age, jnp.asarray(dt, dtype),
                                         received)
        return sensing.camera_age(age, jnp.asarray(dt, dtype), received).astype(dtype), (mask, std)

    _, (mask, std) = jax.lax.scan(step, jnp.zeros((), dtype), jnp.asarray(camera_mask))
    return np.asarray(mask), np.asarray(std)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("dt, gap_s", [(DT, 0.5), (0.05, 1.0), (0.05, 2.0), (0.025, 1.0), (0.01, 1.0)])
def test_gap_aid_starts_exactly_gap_s_after_the_last_sample(dt, gap_s, dtype):
    """The aid's first update comes gap_s / dt steps after the last camera sample, whatever the float32 sum of
    the steps rounds to (20 x 0.05 rounds above 1.0 in float32, 40 x 0.05 below 2.0)."""
    steps = int(round(gap_s / dt)) + 30
    camera = np.zeros(steps, bool)
    camera[:10:2] = True  # samples at steps 0, 2, ..., 8, then none
    mask, _ = _gap_schedule(camera, 0.0, gap_s, 0.05, dt, dtype)
    assert int(np.argmax(mask)) - 8 == int(round(gap_s / dt)) and mask[int(np.argmax(mask)):].all()
    steady = np.arange(steps) % 2 == 0  # a camera that keeps sampling: never any aid
    assert not _gap_schedule(steady, 0.0, gap_s, 0.05, dt, dtype)[0].any()  # never while the camera samples


def test_gap_aid_runs_the_2012_filter_while_the_camera_sees_and_bounds_the_gap(long_gap, prior):
    """``MissionConfig.ekf_gap_aid_s``: the aid's updates start ``gap_s`` after the last camera sample (here 0.5 s
    after the sample at step 40, 0.4 s into the gap of missed samples), so until then the estimate is the 2012
    filter's exactly; from then on the navigation velocity holds the drift (seed 1: the position error at the gap's
    end 2.6 cm against 57 cm for the AHRS alone)."""
    s = long_gap
    last = int(np.nonzero(s["camera_mask"])[0].max())
    mask, std = _gap_schedule(s["camera_mask"], 0.0, 0.5, 0.05)
    first = int(np.argmax(mask))
    assert mask[first:].all() and first - last == 50  # 0.5 s after the last sample
    np.testing.assert_allclose(std, 0.05)
    gap, _ = _aided_run(s, prior, s["velocity"], mask)
    alone, _ = _aided_run(s, prior, s["velocity"], np.zeros(T, bool))
    np.testing.assert_array_equal(gap[:first], alone[:first])
    err = lambda m: np.linalg.norm(m[:, :3] - s["p"], axis=1)  # noqa: E731
    assert err(gap)[-1] < 0.06 and err(alone)[-1] > 0.2 and err(gap)[-1] < 0.2 * err(alone)[-1]
    # always on (ekf_velocity_std > 0) wins over the gap schedule, with its own noise; gap_s inf: never
    mask_always, std_always = _gap_schedule(s["camera_mask"], 0.1, 0.5, 0.05)
    assert mask_always.all() and np.allclose(std_always, 0.1)
    assert not _gap_schedule(s["camera_mask"], 0.0, float("inf"), 0.05)[0].any()


def test_velocity_aid_rejects_a_partial_or_misshapen_aid(prior):
    from vjax.mission import sensing
    args = (PARAMS, prior.mean, prior.cov, jnp.zeros(3), jnp.ones((), bool), jnp.zeros(3), jnp.ones((), bool))
    with pytest.raises(ValueError, match="velocity_std"):
        sensing.ekf_step(*args, jnp.zeros(3))
    with pytest.raises(ValueError, match="z_velocity"):
        sensing.ekf_step(*args, jnp.zeros(2), 0.1, jnp.ones((), bool))
    with pytest.raises(ValueError, match="velocity_std"):
        sensing.ekf_step(*args, jnp.zeros(3), jnp.full(3, 0.1), jnp.ones((), bool))
    with pytest.raises(ValueError, match="z_velocity"):
        sensing.ekf_step(*args, jnp.array([0.0, jnp.nan, 0.0]), 0.1, jnp.ones((), bool))


@pytest.mark.parametrize("seed", [0, 1])
def test_relative_velocity_sees_an_oscillating_panel_and_the_aid_shrinks_it(seed):
    """The mission's filter settings (:class:`vjax.mission.mission.MissionConfig`: step, camera rate and noise, the
    filter's AHRS noise and jerk density) on the 2013 disturbance: the panel oscillates 5 cm at 0.25 Hz along the
    approach axis while the tip advances at 0.1 m/s. The panel's velocity as the robot estimates it (the tip's
    navigation velocity minus the estimated relative velocity: RFDM-2's relative movement input) follows the truth
    with the 2012 filter (regression slope 1.16 for seeds 0 and 1, RMSE 0.03 m/s against the 0.079 m/s peak), while
    the navigation aid (``MissionConfig.ekf_velocity_std``, its noise white about zero) shrinks it (slope 0.72): the
    aid's bias (docs/benchmarks.md, fifteenth session) measured; the 2012 filter itself is not blind to the panel's
    movement."""
    from vjax.mission import sensing
    from vjax.mission.mission import MissionConfig
    c = MissionConfig()
    dt, steps = c.dt, 400
    rng = np.random.default_rng(seed)
    t = dt * np.arange(1, steps + 1)
    w, amp = 2 * np.pi * c.oscillation_hz[1], c.oscillation_max_m
    panel_v = np.zeros((steps, 3))
    panel_v[:, 0] = amp * w * np.cos(w * t)
    panel_a = np.zeros((steps, 3))
    panel_a[:, 0] = -amp * w * w * np.sin(w * t)
    tip_v = np.tile([0.1, 0.0, 0.0], (steps, 1))
    p = np.array([-1.2, 0.02, 0.01]) + np.cumsum(tip_v * dt, 0) - amp * np.outer(np.sin(w * t), [1.0, 0.0, 0.0])
    mask = np.arange(steps) % c.camera_period_steps == 0
    camera = p + c.camera_std_m * rng.standard_normal((steps, 3))
    imu = -panel_a + c.imu_std * rng.standard_normal((steps, 3))  # the tip's own acceleration is 0
    nav = tip_v + c.nav_std_mps * rng.standard_normal((steps, 3))
    params = EKFParams(camera_std=c.camera_std_m, imu_std=c.ekf_imu_std, jerk_psd=c.jerk_psd, dt=dt)
    prior = sensing.ekf_init(jnp.asarray(p[0]), 0.1, jnp.float64)

    def estimate(aid_std, aid):  # the panel's estimated velocity along x
        mean, _ = _mission_filter(params, prior, camera, mask, imu, nav, np.full(steps, aid), aid_std)
        return nav[:, 0] - mean[:, 3]

    k = slice(steps // 5, None)  # after the first 4 s
    plain, aided = estimate(1.0, False), estimate(0.1, True)
    slope = lambda est: np.polyfit(panel_v[k, 0], est[k], 1)[0]  # noqa: E731
    peak = amp * w  # 0.079 m/s
    assert 0.9 < slope(plain) < 1.3, slope(plain)
    assert np.sqrt(np.mean((plain[k] - panel_v[k, 0]) ** 2)) < 0.45 * peak
    assert slope(aided) < 0.8 and slope(aided) < 0.7 * slope(plain), (slope(aided), slope(plain))


def _after_an_outlier(after: int, steps: int = 320):
    """The mission's filter (MissionConfig's step, noise and chi^2 gate; sensing.ekf_step, then sensing.gate_reset
    with ``after``) on a still valve seen every 4 steps: converged, then 2 samples missed (the covariance grows), then
    one outlier (0.13 m off) that the widened gate accepts, then correct samples again. Returns whether each of the
    samples after the outlier passed the gate, and the position errors [m] per step from the outlier on."""
    from vjax.estimation.ekf import EKFParams
    from vjax.mission import sensing
    from vjax.mission.mission import MissionConfig
    cfg = MissionConfig()
    params = EKFParams(camera_std=cfg.camera_std_m, imu_std=cfg.ekf_imu_std, jerk_psd=cfg.jerk_psd,
                       camera_gate=cfg.camera_gate, dt=cfg.dt)
    mean, cov = sensing.ekf_init(jnp.zeros(3, jnp.float32), 0.1)
    rejected, raw_v = jnp.zeros((), jnp.int32), jnp.zeros(3, jnp.float32)
    passed, errors = [], []
    for k in range(steps):
        received = k % 4 == 0 and not 196 <= k < 204
        z = jnp.array([-0.05, -0.1, -0.06], jnp.float32) if k == 204 else jnp.zeros(3, jnp.float32)
        mean, cov, used = sensing.ekf_step(params, mean, cov, z, jnp.asarray(received), jnp.zeros(3, jnp.float32),
                                           jnp.ones((), bool))
        mean, cov, rejected = sensing.gate_reset(mean, cov, rejected, z, jnp.asarray(received), used, raw_v, after)
        if k > 204 and received:
            passed.append(bool(used))
        if k >= 204:
            errors.append(float(jnp.linalg.norm(mean[:3])))
    return passed, np.array(errors)


def test_gate_reset_ends_the_lock_out_after_an_outlier():
    """``MissionConfig.ekf_gate_reset``: without it the gate rejects the 7 correct samples after an accepted
    outlier (1.4 s) before its covariance has grown past the error; restarting after 3 rejections in a row
    ends it at the third (the estimate back on the camera at once)."""
    passed, errors = _after_an_outlier(0)
    assert errors[0] > 0.1 and passed[:8] == [False] * 7 + [True]
    reset_passed, reset_errors = _after_an_outlier(3)
    assert reset_passed[:3] == [False] * 3 and reset_passed[3]
    assert reset_errors[3 * 4] < 0.01 < errors[3 * 4]  # the third rejected sample restarts the filter
    assert reset_errors[-1] < 0.01 and errors[-1] < 0.01  # both settle on the still valve


def test_gate_reset_counts_rejections_in_a_row_only():
    from vjax.mission import sensing
    mean, cov = sensing.ekf_init(jnp.ones(3, jnp.float32))
    z, v = jnp.full(3, 2.0, jnp.float32), jnp.array([0.1, 0.0, 0.0], jnp.float32)
    t, f = jnp.ones((), bool), jnp.zeros((), bool)
    count = jnp.zeros((), jnp.int32)
    for received, used, want in ((t, f, 1), (f, f, 1), (t, f, 2), (t, t, 0), (t, f, 1)):  # a used sample: back to 0
        m, c, count = sensing.gate_reset(mean, cov, count, z, received, used, v, 3)
        assert int(count) == want
        np.testing.assert_array_equal(np.asarray(m), np.asarray(mean))
    m, c, count = sensing.gate_reset(mean, cov, jnp.asarray(2, jnp.int32), z, t, f, v, 3)  # the third: restart
    mean0, cov0 = sensing.ekf_init(z)
    np.testing.assert_allclose(np.asarray(m), np.asarray(mean0.at[3:6].set(v)))
    np.testing.assert_allclose(np.asarray(c), np.asarray(cov0))
    assert int(count) == 0
    m, c, count = sensing.gate_reset(mean, cov, jnp.asarray(50, jnp.int32), z, t, f, v, 0)  # 0: never
    np.testing.assert_array_equal(np.asarray(m), np.asarray(mean))
    assert int(count) == 51


def test_gate_reset_refuses_bad_inputs():
    from vjax.mission import sensing
    mean, cov = sensing.ekf_init(jnp.zeros(3, jnp.float32))
    good = dict(mean=mean, cov=cov, rejected=jnp.zeros((), jnp.int32), z_camera=jnp.zeros(3), received=True,
                used=False, raw_velocity=jnp.zeros(3), after=3)
    for name, bad, match in (("mean", jnp.zeros(6), "mean"), ("cov", jnp.eye(3), "cov"),
                             ("z_camera", jnp.array([0.0, jnp.nan, 0.0]), "z_camera"),
                             ("raw_velocity", jnp.zeros(2), "raw_velocity"), ("after", -1, "after"),
                             ("after", jnp.array([1, 2]), "after")):
        with pytest.raises(ValueError, match=match):
            sensing.gate_reset(**{**good, name: bad})
    jax.jit(lambda m: sensing.gate_reset(**{**good, "mean": m}))(mean)  # traced: the shapes still checked, no error
