"""The valve-turning mission's figures and the analyses behind them (issue 12; used by
``experiments/valve_mission.py``, which runs the missions).

Pure helpers (NumPy, no mission compiled; tested in tests/test_mission_figures.py):

* :func:`episode_end`: the recorded steps of a mission, up to and including DONE or its final state.
* :func:`camera_gaps`, :func:`held_camera`, :func:`estimate_errors`, :func:`pooled_errors`: the camera's
  gaps and the RMSE of the EKF estimate and of the raw camera (its last sample held) against the truth
  (Carrera et al. 2012, the EKF of the tip relative to the valve filling the camera's gaps).
* :func:`retract_segments`, :func:`best_retract_resume`: where the RFDM's decision r < 0 made the DMP run
  backward during the approach and the approach then went on (Ahmadzadeh et al. 2013, Fig. 5).
* :func:`frame_indices`: the steps to render (events of the operational FSM and evenly spaced fill).

Figures (each a labelled PNG through :func:`vjax.io.save_figure`): :func:`plot_curves` (success vs
disturbance), :func:`plot_episode` (one episode's overview), :func:`plot_reproduction_8dof` (Carrera et al.
2014 Fig. 10-12: the 8 DoF in the valve frame: the demonstrations, the DMP's reference and the robot's
pose in a closed-loop episode), :func:`plot_ekf` (2012: truth, camera samples, EKF, gaps shaded),
:func:`plot_retract_resume` (2013 Fig. 5: decision, phase, distance, mode) and :func:`render_frames`
(PNG frames and a contact sheet of an episode's MuJoCo ``qpos`` through :mod:`vjax.sim.render`).
"""

from __future__ import annotations

import numpy as np

from vjax.io import save_figure
from vjax.mission import operational as op

ANALYSIS_VERSION = 3  # bump when a helper below changes what is stored in valve_mission's resumable parts
POSE_LABELS = ("vehicle x [m]", "vehicle y [m]", "vehicle z [m]", "vehicle yaw [rad]",
               "end-effector x [m]", "end-effector y [m]", "end-effector z [m]", "end-effector roll [rad]")
AXES = ("x", "y", "z")
MIN_RETREAT_S = 0.5  # [s] a retraction counts when it undid at least this much of the learned motion (phase)
GAP_FACTOR = 1.5  # a camera gap: no sample for more than this many camera periods


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ------------------------------------------------------------------------------------------ analyses


def episode_end(mode, time=None) -> int:
    """The number of recorded steps of a mission: up to and including the first DONE (all if none), and with
    ``time (T,)`` [s] the recorded clock, before its first repeated value: a mission that ends by a failure
    (collision, force limit, lost valve) never reaches DONE, but from then on the scan carries its final state
    unchanged, clock included, so without ``time`` the frozen steps would count as part of the episode."""
    mode = np.asarray(mode)
    done = mode == op.DONE
    end = int(np.argmax(done)) + 1 if done.any() else int(mode.size)
    if time is not None:
        time = np.asarray(time)
        if time.shape != mode.shape:
            raise ValueError(f"time: expected the shape of mode {mode.shape}, got {time.shape}")
        frozen = np.nonzero(time[1:] == time[:-1])[0]
        if frozen.size:
            end = min(end, int(frozen[0]) + 1)
    return end


def camera_gaps(time, received, period_s: float, factor: float = GAP_FACTOR) -> np.ndarray:
    """``(K, 2)`` [s] the intervals with no camera sample for longer than ``factor * period_s``: from the
    last sample before (or the first step) to the next sample (or the last step).

    ``time (T,)`` increasing [s], ``received (T,)`` bool (a sample at that step)."""
    time = np.asarray(time, float)
    received = np.asarray(received, bool)
    if time.shape != received.shape or time.ndim != 1:
        raise ValueError(f"time, received: expected two (T,) arrays, got {time.shape} and {received.shape}")
    if period_s <= 0:
        raise ValueError(f"period_s: expected > 0, got {period_s}")
    if time.size == 0:
        return np.zeros((0, 2))
    marks = np.concatenate([[time[0]], time[received], [time[-1]]])
    starts, ends = marks[:-1], marks[1:]
    keep = ends - starts > factor * period_s
    return np.stack([starts[keep], ends[keep]], axis=1) if keep.any() else np.zeros((0, 2))


def held_camera(camera, received):
    """``(held (T, 3), valid (T,))``: the last camera sample held until the next (the raw camera
    without a filter); ``valid`` is False before the first sample."""
    camera = np.asarray(camera, float)
    received = np.asarray(received, bool)
    if camera.ndim != 2 or camera.shape[0] != received.shape[0]:
        raise ValueError(f"camera, received: expected (T, 3) and (T,), got {camera.shape} and {received.shape}")
    index = np.where(received, np.arange(received.size), -1)
    index = np.maximum.accumulate(index) if index.size else index
    valid = index >= 0
    held = np.where(valid[:, None], camera[np.maximum(index, 0)], np.nan)
    return held, valid


def estimate_errors(p_true, p_hat, camera, received, time=None, period_s: float | None = None) -> dict:
    """Squared-error sums of the EKF estimate and of the held camera against the truth, per axis, over the
    steps from the first camera sample on (both on the same steps), and over the steps inside camera gaps
    (:func:`camera_gaps`, where ``time`` and ``period_s`` are given). Returns a dict of ``steps`` and
    ``sse_ekf`` / ``sse_camera`` ``(3,)`` [m^2] (plus ``gap_steps``, ``gap_sse_ekf``, ``gap_sse_camera``);
    :func:`pooled_errors` turns one or several into RMSEs."""
    p_true, p_hat = np.asarray(p_true, float), np.asarray(p_hat, float)
    held, valid = held_camera(camera, received)
    if p_true.shape != p_hat.shape or p_true.shape != held.shape:
        raise ValueError(f"p_true, p_hat, camera: expected one (T, 3) shape, got {p_true.shape}, {p_hat.shape}, "
                         f"{held.shape}")
    result = {"steps": int(valid.sum()),
              "sse_ekf": ((p_hat - p_true)[valid] ** 2).sum(axis=0),
              "sse_camera": ((held - p_true)[valid] ** 2).sum(axis=0)}
    if time is not None and period_s is not None:
        time = np.asarray(time, float)
        gaps = camera_gaps(time, received, period_s)
        inside = np.zeros(time.size, bool)
        for lo, hi in gaps:
            inside |= (time > lo) & (time < hi)
        inside &= valid
        result.update(gap_steps=int(inside.sum()), gap_sse_ekf=((p_hat - p_true)[inside] ** 2).sum(axis=0),
                      gap_sse_camera=((held - p_true)[inside] ** 2).sum(axis=0))
    return result


def _rmse(sse, steps) -> dict:
    sse = np.asarray(sse, float)
    if steps <= 0:
        return {**{a: None for a in AXES}, "norm": None}
    return {**{a: float(np.sqrt(v / steps)) for a, v in zip(AXES, sse)}, "norm": float(np.sqrt(sse.sum() / steps))}


def pooled_errors(errors) -> dict:
    """RMSEs [m] per axis and of the 3-D error (``norm``) pooled over the steps of several
    :func:`estimate_errors` results: ``{steps, rmse_ekf_m, rmse_camera_held_m}`` (and the ``gaps_*``
    versions where the gap sums are present)."""
    errors = list(errors)
    steps = sum(e["steps"] for e in errors)
    out = {"steps": steps, "rmse_ekf_m": _rmse(sum(e["sse_ekf"] for e in errors), steps),
           "rmse_camera_held_m": _rmse(sum(e["sse_camera"] for e in errors), steps)}
    if errors and all("gap_steps" in e for e in errors):
        gap = sum(e["gap_steps"] for e in errors)
        out.update(gap_steps=gap, gaps_rmse_ekf_m=_rmse(sum(e["gap_sse_ekf"] for e in errors), gap),
                   gaps_rmse_camera_held_m=_rmse(sum(e["gap_sse_camera"] for e in errors), gap))
    return out


def retract_segments(time, mode, decision, phase, alpha: float, reference=None,
                     min_retreat_s: float = MIN_RETREAT_S) -> list:
    """The retractions of the approach: each maximal run of APPROACH steps with the decision r < 0 (the DMP's
    phase runs backward, s' = -alpha r s), as a dict: ``start_s``, ``end_s`` [s], ``min_decision``,
    ``phase_rise`` (the phase's largest rise over the run), ``retreat_s`` (that rise as seconds of the learned
    motion undone, ln(s_max / s_start) / ``alpha``), ``retreat_m`` (the path length [m] the DMP's tip reference
    travelled over the run, where ``reference (T, 8)`` is given, else nan), ``resumed`` (progress again: a later
    APPROACH step whose phase is below the run's peak by ``min_retreat_s`` of the learned motion, or a later PUSH),
    ``resume_s`` (its time, or None) and ``counts`` (``resumed`` and ``retreat_s >= min_retreat_s``)."""
    time, mode = np.asarray(time, float), np.asarray(mode)
    decision, phase = np.asarray(decision, float), np.asarray(phase, float)
    if not alpha > 0:
        raise ValueError(f"alpha: expected the DMP's phase constant > 0 [1/s], got {alpha}")
    back = (mode == op.APPROACH) & (decision < 0)
    tip = None if reference is None else np.asarray(reference, float)[:, 4:7]
    segments, i, n = [], 0, back.size
    while i < n:
        if not back[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and back[j + 1]:
            j += 1
        stop = min(j + 2, n)  # the step after the run shows the last backward step's effect
        rise = float(phase[i:stop].max() - phase[i])
        retreat_s = float(np.log(phase[i:stop].max() / phase[i]) / alpha)
        retreat_m = float(np.linalg.norm(np.diff(tip[i:stop], axis=0), axis=1).sum()) if tip is not None else float("nan")
        later = np.arange(j + 1, n)
        # progress again: the approach's phase below its peak by min_retreat_s of the learned motion, or a contact
        target = phase[i:stop].max() * np.exp(-alpha * min_retreat_s) * (1 + 1e-9)
        progress = ((mode[later] == op.APPROACH) & (phase[later] <= target)) | (mode[later] == op.PUSH)
        resumed = bool(progress.any())
        resume_s = float(time[later[np.argmax(progress)]]) if resumed else None
        segments.append({"start_s": float(time[i]), "end_s": float(time[j]), "min_decision": float(decision[i:j + 1].min()),
                         "phase_rise": rise, "retreat_s": retreat_s, "retreat_m": retreat_m, "resumed": resumed,
                         "resume_s": resume_s, "counts": bool(resumed and retreat_s >= min_retreat_s)})
        i = j + 1
    return segments


def best_retract_resume(segments) -> dict | None:
    """The segment of :func:`retract_segments` that counts with the largest retreat (``retreat_s``), or None."""
    counted = [s for s in segments if s["counts"]]
    return max(counted, key=lambda s: s["retreat_s"]) if counted else None


def frame_indices(mode, count: int) -> np.ndarray:
    """``count`` (or fewer) sorted step indices of an episode ``mode (T,)`` to render: the first step, the
    first step of each later mode segment (contact, turn, retract, ...) and the last step, filled with evenly
    spaced steps."""
    mode = np.asarray(mode)
    if mode.size == 0 or count < 1:
        return np.zeros(0, int)
    changes = [0, *list(np.flatnonzero(np.diff(mode) != 0) + 1), mode.size - 1]
    picks = sorted(set(changes))[:count]
    for k in np.linspace(0, mode.size - 1, count + 2)[1:-1].round().astype(int):
        if len(picks) >= count:
            break
        if all(abs(k - p) > mode.size / (3 * count) for p in picks):
            picks.append(int(k))
    return np.array(sorted(set(picks)), int)


# ------------------------------------------------------------------------------------------- figures


def _shade_modes(ax, t, mode):
    """Light background spans: contact (PUSH, TURN) grey, RETRACT orange."""
    mode = np.asarray(mode)
    for which, colour in (((op.PUSH, op.TURN), "0.85"), ((op.RETRACT,), "moccasin")):
        inside = np.isin(mode, which)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
        for lo, hi in zip(edges[::2], edges[1::2]):
            ax.axvspan(t[lo], t[min(hi, t.size - 1)], color=colour, lw=0, zorder=0)


def plot_curves(out, curves: dict, paper=None, gap_goal=None) -> None:
    """Success rate (free-valve trials, 95 % Wilson) binned by current speed and by oscillation amplitude;
    ``paper``: the paper-conditions rate dict (``success_rate``, ``interval``), drawn at 0;
    ``gap_goal``: ``(paper_rate, goal)`` lines."""
    plt = pyplot()
    paper_rate, goal = gap_goal if gap_goal is not None else (None, None)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, xlabel in ((axes[0], "current_mps", "ocean current speed [m/s]"),
                            (axes[1], "oscillation_m", "panel oscillation amplitude [m]")):
        bins = curves[key]["bins"]
        x = np.array([(b["lo"] + b["hi"]) / 2 for b in bins])
        y = np.array([b["success_rate"] for b in bins])
        lo = np.array([b["interval"][0] for b in bins])
        hi = np.array([b["interval"][1] for b in bins])
        ax.errorbar(x, y, yerr=[np.nan_to_num(y - lo), np.nan_to_num(hi - y)], marker="o", capsize=3,
                    label="vjax, randomised disturbance (free-valve trials, 95 % Wilson)")
        for b, xi in zip(bins, x):
            ax.annotate(f"n={b['n']}", (xi, 0.02), ha="center", fontsize=7)
        if paper is not None:
            p = paper["success_rate"]
            ax.errorbar([0.0], [p], yerr=[[p - paper["interval"][0]], [paper["interval"][1] - p]], marker="s",
                        color="tab:green", capsize=3, ls="none",
                        label=f"vjax, paper conditions (no current, fixed panel; n={paper['n']})")
        if paper_rate is not None:
            ax.axhline(paper_rate, color="tab:red", ls="--", lw=1, label=f"2014 paper, real tank: {paper_rate:.0%}")
            ax.axhline(goal, color="k", ls=":", lw=1, label=f"goal {goal:.0%}")
        ax.axvline(curves[key]["nominal_max"], color="0.5", lw=0.8, label="nominal maximum")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("mission success rate")
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Valve-turning success vs disturbance (randomised trials binned; runs: {', '.join(curves['runs'])})",
                 fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "fig_success_vs_disturbance.png", dpi=90)
    plt.close(fig)


def plot_episode(out, episode: dict, config, outcome: str) -> None:
    """One episode's overview: top view, the tip relative to the handle, decision / phase, forces, valve
    angle, the operational FSM (``fig_episode.png``)."""
    plt = pyplot()
    e = {k: np.asarray(v) for k, v in episode.items() if k != "trial"}
    t = e["time"]
    fig, axes = plt.subplots(3, 2, figsize=(11, 9))
    ax = axes[0, 0]
    pose = e["pose"]  # valve frame: vehicle x, y, z, yaw, tip x, y, z, roll
    ax.plot(pose[:, 0], pose[:, 1], label="vehicle (valve frame)")
    ax.plot(pose[:, 4], pose[:, 5], label="tip (valve frame)")
    ax.plot(e["p_true"][:, 0], e["p_true"][:, 1], "--", lw=0.8, label="tip - handle (truth)")
    ax.plot(e["p_hat"][:, 0], e["p_hat"][:, 1], ":", lw=0.8, label="tip - handle (estimate)")
    ax.plot(0, 0, "k*", ms=10, label="handle")
    ax.set_xlabel("north x [m]")
    ax.set_ylabel("east y [m]")
    ax.set_title("top view", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[0, 1]
    ax.plot(t, e["p_true"][:, 0], label="x truth")
    ax.plot(t, e["p_hat"][:, 0], "--", label="x estimate")
    ax.plot(t, np.linalg.norm(e["p_true"][:, 1:], axis=1), label="lateral |y, z| truth")
    got = e["received"].astype(bool)
    ax.plot(t[got], np.zeros(got.sum()) - 0.05, "|", ms=4, color="0.5", label="camera samples")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tip relative to the handle [m]")
    ax.legend(fontsize=7)
    ax = axes[1, 0]
    ax.plot(t, e["decision"], label="decision r(t) (RFDM; -1 in retract)")
    ax.plot(t, e["phase"], label="DMP phase s")
    ax.plot(t, e["movement"], lw=0.8, label="relative movement input")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[-]")
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    ax.plot(t, e["normal_force"], label="F/T normal force")
    ax.plot(t, np.linalg.norm(e["force"], axis=1), lw=0.8, label="|F|")
    ax.axhline(config.desired_force_n, color="k", ls=":", lw=1, label=f"desired {config.desired_force_n:g} N")
    ax.axhline(config.force_limit_n, color="tab:red", ls="--", lw=1, label=f"limit {config.force_limit_n:g} N (low-passed)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force [N]")
    ax.legend(fontsize=7)
    ax = axes[2, 0]
    ax.plot(t, e["valve_angle"], label="valve angle")
    ax.axhline(config.turn_angle_rad, color="k", ls=":", lw=1, label="turn goal")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[rad]")
    ax.legend(fontsize=7)
    ax = axes[2, 1]
    ax.step(t, e["mode"], where="post")
    ax.set_yticks(range(len(op.MODE_NAMES)), op.MODE_NAMES)
    ax.set_xlabel("time [s]")
    ax.set_title("operational FSM", fontsize=9)
    fig.suptitle(f"Episode: trial {episode['trial']} ({outcome})", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "fig_episode.png", dpi=90)
    plt.close(fig)


def plot_reproduction_8dof(out, demo_times, demos, episode: dict, outcome: str) -> None:
    """Carrera et al. 2014 Fig. 10-12: the 8 DoF in the valve frame against time: the demonstrations
    ``demos (M, T_d, 8)`` at ``demo_times (T_d,)`` [s], the DMP's reference and the robot's pose in the
    closed-loop ``episode`` (``fig_reproduction_8dof.png``)."""
    plt = pyplot()
    t = np.asarray(episode["time"])
    pose, ref, mode = (np.asarray(episode[k]) for k in ("pose", "reference", "mode"))
    demos = np.asarray(demos)
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.5), sharex=True)
    for k, ax in enumerate(axes.ravel()):
        _shade_modes(ax, t, mode)
        for m, demo in enumerate(demos):
            ax.plot(demo_times, demo[:, k], color="0.55", lw=0.9, label="demonstrations" if m == 0 else None)
        ax.plot(t, ref[:, k], "--", color="tab:blue", lw=1.2, label="DMP reference (closed loop)")
        ax.plot(t, pose[:, k], color="tab:orange", lw=1.2, label="robot (closed loop)")
        ax.set_ylabel(POSE_LABELS[k])
        ax.grid(alpha=0.3)
        if k >= 4:
            ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    axes[0, 1].plot([], [], color="0.85", lw=6, label="contact (push, turn)")
    axes[0, 1].plot([], [], color="moccasin", lw=6, label="retract (phase backward)")
    axes[0, 1].legend(fontsize=7, loc="best")
    fig.suptitle(f"8-DoF skill in the valve frame (x north toward the panel, z down; origin at the handle):\n"
                 f"{len(demos)} tele-operated demonstrations vs the closed-loop reproduction, trial "
                 f"{episode['trial']} ({outcome}); the reference is in the estimated valve frame", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig_reproduction_8dof.png", dpi=90)
    plt.close(fig)


def plot_ekf(out, episode: dict, period_s: float, outcome: str, rmse: dict | None = None) -> None:
    """Carrera et al. 2012's EKF figure: per axis of tip - handle in the valve frame, the truth, the
    camera samples (only where received), the EKF estimate, the camera gaps shaded; a fourth panel with
    the 3-D errors of the EKF and of the held camera (``fig_ekf.png``)."""
    plt = pyplot()
    t = np.asarray(episode["time"])
    p_true, p_hat, camera = (np.asarray(episode[k], float) for k in ("p_true", "p_hat", "camera"))
    received = np.asarray(episode["received"], bool)
    gaps = camera_gaps(t, received, period_s)
    held, valid = held_camera(camera, received)
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for k, ax in enumerate(axes[:3]):
        for m, (lo, hi) in enumerate(gaps):
            ax.axvspan(lo, hi, color="0.88", lw=0, zorder=0, label="camera gap" if m == 0 else None)
        ax.plot(t, p_true[:, k], color="k", lw=1.2, label="truth")
        ax.plot(t[received], camera[received, k], ".", ms=3, color="tab:blue", label="camera samples")
        ax.plot(t, p_hat[:, k], color="tab:orange", lw=1.0, label="EKF estimate")
        ax.set_ylabel(f"tip - handle {AXES[k]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best", ncol=4)
    ax = axes[3]
    for lo, hi in gaps:
        ax.axvspan(lo, hi, color="0.88", lw=0, zorder=0)
    ax.semilogy(t[valid], np.linalg.norm(held - p_true, axis=1)[valid] + 1e-6, color="tab:blue", lw=0.8,
                label="raw camera, last sample held")
    ax.semilogy(t[valid], np.linalg.norm(p_hat - p_true, axis=1)[valid] + 1e-6, color="tab:orange", lw=0.8,
                label="EKF")
    ax.set_ylabel("|error| [m]")
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    text = ""
    if rmse is not None and rmse.get("rmse_ekf_m", {}).get("norm") is not None:
        text = (f"; RMSE over the recorded episodes: EKF {rmse['rmse_ekf_m']['norm'] * 1000:.1f} mm, "
                f"held camera {rmse['rmse_camera_held_m']['norm'] * 1000:.1f} mm")
    fig.suptitle(f"EKF of the tip relative to the valve (valve frame), trial {episode['trial']} ({outcome}): "
                 f"camera every {period_s:g} s with drop-outs, outliers and field-of-view loss,\nfused with the "
                 f"AHRS/IMU{text}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig_ekf.png", dpi=90)
    plt.close(fig)


def plot_retract_resume(out, episode: dict, segment: dict | None, title: str) -> None:
    """Ahmadzadeh et al. 2013 Fig. 5 analogue: the RFDM's decision and its inputs, the DMP phase, the
    distance to the valve and the operational mode over time, the retractions of the approach shaded
    (``fig_retract_resume.png``)."""
    plt = pyplot()
    t = np.asarray(episode["time"])
    mode, decision, phase = (np.asarray(episode[k]) for k in ("mode", "decision", "phase"))
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    back = (mode == op.APPROACH) & (decision < 0)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], back.astype(int), [0]])))
    for n, ax in enumerate(axes):
        for m, (lo, hi) in enumerate(zip(edges[::2], edges[1::2])):
            ax.axvspan(t[lo], t[min(hi, t.size - 1)], color="mistyrose", lw=0, zorder=0,
                       label="approach with r < 0 (retracting)" if m == 0 and n == 0 else None)
        ax.grid(alpha=0.3)
    ax = axes[0]
    ax.plot(t, decision, color="tab:red", lw=1.0, label="decision r (RFDM-2 far, RFDM-3 near; -1 in retract)")
    if "inputs2" in episode:
        inputs2 = np.asarray(episode["inputs2"])
        ax.plot(t, inputs2[:, 0], lw=0.8, color="tab:purple", label="RFDM-2 input: relative movement")
        ax.plot(t, inputs2[:, 1], lw=0.8, color="tab:cyan", label="RFDM-2 input: sensor delay")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylabel("[-]")
    ax.set_ylim(-1.1, 1.1)
    ax.legend(fontsize=7, loc="lower left", ncol=2)
    ax = axes[1]
    ax.plot(t, phase, color="tab:blue", label="DMP phase s (falls forward, rises backward)")
    ax.set_ylabel("phase s [-]")
    ax.legend(fontsize=7, loc="best")
    ax = axes[2]
    ax.plot(t, np.linalg.norm(np.asarray(episode["p_true"]), axis=1), color="k", label="|tip - handle| truth")
    ax.plot(t, np.linalg.norm(np.asarray(episode["p_hat"]), axis=1), "--", color="tab:orange",
            label="|tip - handle| EKF estimate")
    if "reference" in episode:
        ax.plot(t, np.linalg.norm(np.asarray(episode["reference"])[:, 4:7], axis=1), ":", color="tab:blue",
                label="|DMP tip reference|")
    ax.set_ylabel("distance to the valve [m]")
    ax.legend(fontsize=7, loc="best")
    ax = axes[3]
    ax.step(t, mode, where="post", color="tab:green")
    ax.set_yticks(range(len(op.MODE_NAMES)), op.MODE_NAMES)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("operational mode")
    if segment is not None:
        axes[0].axvline(segment["start_s"], color="tab:red", ls=":", lw=1)
        if segment["resume_s"] is not None:
            axes[0].axvline(segment["resume_s"], color="tab:green", ls=":", lw=1)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig_retract_resume.png", dpi=90)
    plt.close(fig)


def render_frames(out, mj_model, episode: dict, count: int = 8, height: int = 240, width: int = 320,
                  camera=None) -> dict:
    """PNG frames ``OUT/frames/frame_*.png`` and a contact sheet ``OUT/fig_rendered_episode.png`` of
    ``count`` steps (:func:`frame_indices`) of an episode's MuJoCo ``qpos`` through
    :func:`vjax.sim.render.render_episode`. Returns a summary dict, or ``{"error": message}`` where no GL
    context exists (:class:`vjax.sim.render.RenderUnavailable`)."""
    import matplotlib.image

    from vjax.sim import render

    t, mode, qpos = (np.asarray(episode[k]) for k in ("time", "mode", "qpos"))
    picks = frame_indices(mode, count)
    camera_name = camera if isinstance(camera, str) else "a free camera tracking the vehicle"
    if camera is None:
        camera = render.tracking_camera(mj_model, distance=3.5, azimuth=140.0, elevation=-20.0)  # arm and panel face
    try:
        frames = render.render_episode(mj_model, qpos[picks], height=height, width=width, camera=camera)
    except render.RenderUnavailable as error:
        return {"error": str(error)}
    folder = out / "frames"
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("frame_*.png"):  # an earlier run's frames (another episode) would mix in
        old.unlink()
    names = []
    for k, frame in zip(picks, frames):
        name = f"frame_{int(k):05d}.png"
        matplotlib.image.imsave(folder / name, frame)
        names.append(f"frames/{name}")
    plt = pyplot()
    cols = min(4, len(frames))
    rows = -(-len(frames) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, k, frame in zip(axes.ravel(), picks, frames):
        ax.imshow(frame)
        ax.set_title(f"t = {t[k]:.1f} s, {op.MODE_NAMES[int(mode[k])]}", fontsize=8)
    fig.suptitle(f"Rendered episode, trial {episode['trial']} (MuJoCo, camera tracking the vehicle; the world in "
                 "the panel's frame, so the panel's oscillation is not drawn)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig_rendered_episode.png", dpi=90)
    plt.close(fig)
    return {"frames": names, "steps": [int(k) for k in picks], "times_s": [float(t[k]) for k in picks],
            "contact_sheet": "fig_rendered_episode.png", "size": [height, width], "camera": camera_name}
