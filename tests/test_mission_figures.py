"""experiments.mission_figures: the camera gaps, the EKF / held-camera RMSEs, the approach's retractions and
the frames to render, on hand-made traces with answers known by hand (no mission compiled)."""

import numpy as np
import pytest

from experiments import mission_figures as mf
from vjax.mission import operational as op

DT = 0.05


def test_camera_gaps_and_held_camera():
    t = np.arange(60) * DT  # 3 s
    received = np.zeros(60, bool)
    received[4:60:4] = True  # every 0.2 s from 0.2 s on
    received[17:40] = False  # samples at 0.8 s and then none until 2.0 s (step 40)
    gaps = mf.camera_gaps(t, received, period_s=0.2)
    # the start (0 -> 0.2 s) is one period: no gap; 0.8 s -> 2.0 s is one; the rest are one period apart
    assert gaps == pytest.approx(np.array([[16 * DT, 40 * DT]]))
    assert mf.camera_gaps(t, np.zeros(60, bool), 0.2) == pytest.approx(np.array([[0.0, t[-1]]]))
    camera = np.arange(60, dtype=float)[:, None] * np.ones(3)
    held, valid = mf.held_camera(camera, received)
    assert not valid[:4].any() and valid[4:].all()
    assert held[5, 0] == 4 and held[39, 0] == 16 and held[40, 0] == 40
    with pytest.raises(ValueError, match="period_s"):
        mf.camera_gaps(t, received, 0.0)


def test_estimate_errors_pooled_by_hand():
    n = 8
    t = np.arange(n) * DT
    p_true = np.zeros((n, 3))
    p_hat = np.full((n, 3), 0.01)
    camera = np.zeros((n, 3))
    camera[2] = (0.03, 0.0, -0.04)  # the first sample (held for steps 2-5), then an exact one at step 6
    received = np.zeros(n, bool)
    received[[2, 6]] = True
    e = mf.estimate_errors(p_true, p_hat, camera, received, t, period_s=DT)
    assert e["steps"] == 6  # from the first sample on
    pooled = mf.pooled_errors([e])
    assert pooled["rmse_ekf_m"]["x"] == pytest.approx(0.01)
    assert pooled["rmse_ekf_m"]["norm"] == pytest.approx(0.01 * np.sqrt(3))
    # held camera: 4 steps of (0.03, 0, -0.04), 2 exact ones
    assert pooled["rmse_camera_held_m"]["x"] == pytest.approx(np.sqrt(4 * 0.03 ** 2 / 6))
    assert pooled["rmse_camera_held_m"]["norm"] == pytest.approx(np.sqrt(4 * 0.05 ** 2 / 6))
    # the gap 2 -> 6 (0.2 s > 1.5 periods) holds steps 3, 4, 5 (the 6 -> 7 end is one period: no gap)
    assert pooled["gap_steps"] == 3
    assert pooled["gaps_rmse_camera_held_m"]["norm"] == pytest.approx(0.05)
    # pooling two episodes weighs them by their steps
    e2 = mf.estimate_errors(p_true[:3], np.full((3, 3), 0.04), camera[:3], received[:3])
    both = mf.pooled_errors([e, e2])
    assert both["steps"] == 7
    assert both["rmse_ekf_m"]["y"] == pytest.approx(np.sqrt((6 * 0.01 ** 2 + 0.04 ** 2) / 7))
    assert "gap_steps" not in both  # e2 has no gap sums
    assert mf.pooled_errors([])["rmse_ekf_m"]["norm"] is None


def _phase_trace(r, alpha=0.3):
    """The recorded phase before each step of s' = -alpha r s (exact per step), as the mission records it."""
    log_s = np.concatenate([[0.0], np.cumsum(-alpha * np.asarray(r) * DT)])[:-1]
    return np.exp(log_s)


def test_retract_segments_on_a_known_retraction():
    alpha = 0.3
    r = np.r_[np.ones(40), -0.6 * np.ones(20), np.ones(40)]  # forward 2 s, backward at 0.6 of the rate for 1 s, forward
    mode = np.full(r.size, op.APPROACH)
    mode[90:] = op.PUSH
    t = np.arange(r.size) * DT
    phase = _phase_trace(r, alpha)
    reference = np.zeros((r.size, 8))
    reference[:, 4] = np.log(phase)  # a tip reference moving with log(s): its path length is known
    segments = mf.retract_segments(t, mode, r, phase, alpha, reference)
    assert len(segments) == 1
    s = segments[0]
    assert (s["start_s"], s["end_s"]) == (pytest.approx(40 * DT), pytest.approx(59 * DT))
    assert s["retreat_s"] == pytest.approx(20 * 0.6 * DT)  # 1 s at r = -0.6 undoes 0.6 s of the motion
    assert s["retreat_m"] == pytest.approx(alpha * 0.6)
    assert s["phase_rise"] == pytest.approx(phase[60] - phase[40])
    # progress again once the phase is 0.5 s of the learned motion below its peak (step 60): 10 forward steps on
    assert s["resumed"] and s["resume_s"] == pytest.approx(70 * DT) and s["counts"]
    assert mf.best_retract_resume(segments) == s
    # a smaller retraction than min_retreat_s does not count; none without a resume; RETRACT mode is not searched
    assert not mf.retract_segments(t, mode, r, phase, alpha, min_retreat_s=0.7)[0]["counts"]
    r2 = np.r_[np.ones(40), -np.ones(60)]
    stuck = mf.retract_segments(t, np.full(100, op.APPROACH), r2, _phase_trace(r2, alpha), alpha)
    assert len(stuck) == 1 and not stuck[0]["resumed"] and stuck[0]["resume_s"] is None
    assert mf.best_retract_resume(stuck) is None
    # a retraction followed by a forward blip (less progress than min_retreat_s) and a drift back: not resumed
    r3 = np.r_[np.ones(40), -np.ones(20), np.ones(5), -np.ones(35)]
    blip = mf.retract_segments(t, np.full(100, op.APPROACH), r3, _phase_trace(r3, alpha), alpha)
    assert len(blip) == 2 and not blip[0]["resumed"] and not blip[1]["resumed"]
    assert mf.retract_segments(t, np.full(100, op.RETRACT), -np.ones(100), phase, alpha) == []
    with pytest.raises(ValueError, match="alpha"):
        mf.retract_segments(t, mode, r, phase, 0.0)


def test_frame_indices_events_then_fill():
    mode = np.r_[np.full(40, op.APPROACH), np.full(10, op.PUSH), np.full(10, op.TURN), np.full(39, op.RETRACT),
                 [op.DONE]]
    picks = mf.frame_indices(mode, 8)
    assert set([0, 40, 50, 60, 99]) <= set(picks.tolist()) and len(picks) == 8
    assert np.all(np.diff(picks) > 0)
    assert mf.frame_indices(mode, 3).tolist() == [0, 40, 50]
    assert mf.episode_end(mode) == 100 and mf.episode_end(mode[:50]) == 50
    # a failure never reaches DONE: the scan carries its final state (the clock too) to the horizon
    failed = np.r_[np.full(40, op.APPROACH), np.full(60, op.PUSH)]
    clock = np.r_[np.arange(62) * 0.05, np.full(38, 61 * 0.05)]  # the final state recorded from step 61 on
    assert mf.episode_end(failed) == 100 and mf.episode_end(failed, clock) == 62
    assert mf.episode_end(mode, np.arange(100) * 0.05) == 100  # a clock that runs changes nothing
    with pytest.raises(ValueError, match="time"):
        mf.episode_end(mode, clock[:50])


def test_figures_are_written(tmp_path):
    """The episode figures draw from a hand-made episode (the keys valve_mission records)."""
    n = 100
    r = np.r_[np.ones(40), -np.ones(20), np.ones(40)]
    mode = np.r_[np.full(70, op.APPROACH), np.full(10, op.PUSH), np.full(10, op.TURN), np.full(10, op.RETRACT)]
    t = np.arange(n) * DT
    p_true = np.stack([np.linspace(-1, 0, n), np.zeros(n), np.zeros(n)], axis=1)
    received = np.arange(n) % 4 == 0
    episode = {"trial": 3, "time": t, "mode": mode, "decision": r, "phase": _phase_trace(r), "p_true": p_true,
               "p_hat": p_true + 0.01, "camera": p_true, "received": received, "pose": np.zeros((n, 8)),
               "reference": np.zeros((n, 8)), "inputs2": np.zeros((n, 2))}
    seg = mf.retract_segments(t, mode, r, episode["phase"], 0.3)[0]
    mf.plot_ekf(tmp_path, episode, 0.2, "success")
    mf.plot_retract_resume(tmp_path, episode, seg, "test")
    mf.plot_reproduction_8dof(tmp_path, t[:50], np.zeros((3, 50, 8)), episode, "success")
    for name in ("fig_ekf.png", "fig_retract_resume.png", "fig_reproduction_8dof.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
