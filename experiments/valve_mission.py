"""Randomised complete valve-turning missions and their ablations (issue 12; Kormushev et al., "Robot
Learning for Persistent Autonomy" §2-3, Carrera et al. 2012 and 2014, Ahmadzadeh et al. 2013).

N trials of :func:`vjax.mission.mission.missions` (every trial's conditions drawn by
:func:`vjax.mission.mission.sample_conditions` from its key: panel pose uncertainty, panel oscillation
amplitude / frequency / phase, ocean current, camera drop-outs, valve friction, blocked valves), each
condition in ONE vmapped, jitted call on the same trial keys and conditions:

* ``main``: the full stack (RFDM-2/3 tuned by layer 3: the installed :data:`vjax.mission.layer3.TUNED_FILE`
  of ``experiments/mission_tuning.py --install``, or ``--rfdm``'s file; the 2012 EKF with the navigation aid
  through camera gaps, hybrid force/motion push, healthy thrusters) under the randomised disturbance (current up
  to ``current_max_mps``, panel oscillation up to ``oscillation_max_m``, valves blocked with
  ``blocked_probability``);
* ``paper``: the 2014 paper's tank conditions (Carrera et al. 2014: a controlled water tank, no current, a
  fixed panel; a perturbed environment is its future work): the same trials with no current, no oscillation
  and no blocked valve (:data:`PAPER_OVERRIDES`), sensor noise, camera drop-outs and the pose uncertainty as
  nominal. Its success rate is the one compared with the paper's 80 % and the 90 % goal (``paper_comparison``);
  numbers only, so it runs the main program;
* ``no_rfdm`` (plain DMP, decision 1), ``untuned_rfdm`` (the untuned RFDM-2 / RFDM-3 of
  :mod:`vjax.fuzzy.rfdm` decide: what layer 3's tuning contributes), ``no_ekf`` (raw camera),
  ``no_force_control`` (position push);
* ``broken_thruster`` (the right surge thruster's health 0, allocation unaware of it),
  ``broken_thruster_recovery`` (the learned recovery policy, ``MissionConfig.recovery`` 1:
  :mod:`vjax.mission.recovery`, searched in the MJX missions by ``experiments/mission_recovery.py``) and
  ``broken_thruster_reallocation`` (the health-aware re-allocation, ``recovery`` 2) and
  ``broken_thruster_tip_point`` (the model-based tip-point control, ``recovery`` 3:
  :func:`vjax.mission.recovery.tip_point_thrust`); ``paper_broken_thruster``, ``paper_broken_thruster_recovery``
  and ``paper_broken_thruster_tip_point``: the same three under the tank's conditions (``paper``'s trials). The thruster
  is broken through the conditions' ``health``. The ablation switches are traced config numbers
  (:data:`vjax.mission.mission.STATIC_FIELDS`), so every condition runs one program: in runs of more than
  ``RECORD_MAX`` trials the main one; in smaller runs (whose SHARED conditions are recorded) the ablations
  share one unrecorded program;
* ``heavy_dropout`` and ``heavy_dropout_no_ekf``: the main trials with the camera drop-out drawn up to
  :data:`HEAVY_DROPOUT` (the same draws scaled), with and without the EKF: what its gap filling contributes
  where the nominal drop-outs (up to 20 %) leave the raw camera good enough;
* ``no_gap_aid`` and ``heavy_dropout_no_gap_aid``: the main and the heavy drop-out trials with the 2012 EKF alone
  (``MissionConfig.ekf_gap_aid_s`` inf): without the navigation aid that the default filter fuses through camera
  gaps of 0.5 s or more (:func:`vjax.mission.sensing.aid_schedule`); ``gap_aid_1s`` and
  ``heavy_dropout_gap_aid_1s``: the same with the aid from gaps of :data:`LONG_GAP_AID` on (the former default);
* ``gate_reset``: the main trials with the EKF restarted at the camera after :data:`GATE_RESET` gate rejections in a
  row (``MissionConfig.ekf_gate_reset``, not in the 2012 filter; off by default until measured);
* ``nav_aid`` and ``heavy_dropout_nav_aid``: the main and the heavy drop-out trials with the EKF's navigation
  aid at every step (``MissionConfig.ekf_velocity_std`` = :data:`NAV_AID`, not in the 2012 filter): the tip's own velocity
  from navigation bounds the velocity error that dead-reckoning the AHRS builds up through camera gaps (and, its
  noise modelling the panel's velocity as white, shrinks the relative movement input: see NAV_AID);
* ``strong_oscillation`` and ``strong_oscillation_no_rfdm``: the main trials with the panel oscillation redrawn
  at the top of its nominal range (:data:`STRONG_OSCILLATION`: 4-5 cm at 0.20-0.25 Hz, the push on the vehicle
  largest; :func:`strong_oscillation`), with the RFDM and with the plain DMP: where the RFDM's decisions cost or
  save the most;
* ``no_joint_margin`` and ``strong_oscillation_no_joint_margin``: the main and the strong-oscillation trials with
  eq. 11's joint limits at the arm's stops (``MissionConfig.joint_margin_rad`` 0 instead of its default
  :data:`JOINT_MARGIN`; ``experiments/strong_oscillation.py``: why the margin);
* ``beyond``: the main program with the current and oscillation ranges doubled (the same draws scaled),
  for the degradation curve beyond the nominal ranges;
* ``episode``: a few trials re-run with ``record=True`` for the episode figures, with :data:`HANDMADE` rows
  appended (a slow and a strong panel oscillation) that make RFDM-2 answer r < 0 during the approach (the 2013
  retract-and-resume). In a run of at most ``RECORD_MAX`` trials the main-program runs themselves are recorded,
  no extra program is compiled, and the hand-made rows run (part ``retract``: padded to the run's trials, the
  same program) only if no recorded random mission retracts, resumes and succeeds.

Writes under ``--out``: ``summary.json`` (``trials``, ``success_rate`` with its 95 % Wilson interval,
``failure_causes``, ``ablations``, ``paper_conditions``, the table vs the 2014 paper's 80 %, ``ekf``,
``retract_resume``, ``render``, ``wall_s`` (this invocation's), ``compile_s``, ``parts_s_total`` (every part's
compile + run time, also those a resumed run read back)), ``trials.csv`` (every trial's conditions and
outcome per condition) and the figures (:mod:`experiments.mission_figures`):
``fig_success_vs_disturbance.png``, ``fig_episode.png``, ``fig_reproduction_8dof.png`` (2014 Fig. 10-12: the
8 DoF in the valve frame, the demonstrations vs the closed-loop reproduction), ``fig_ekf.png`` (2012: truth,
camera samples, EKF, gaps), ``fig_retract_resume.png`` (2013 Fig. 5), ``fig_rendered_episode.png`` and
``frames/*.png`` (``--frames`` MuJoCo frames of the plotted episode, default 8; MUJOCO_GL=egl is set when unset
and there is no display; without a GL context the summary's ``render.error`` says why). Every condition is a
resumable part; ``--budget-s`` stops starting new ones, and the same command run again finishes the rest.

    python -m experiments.valve_mission --quick
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__" and not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # MuJoCo reads it when first imported (below): headless OpenGL for the frames

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import mission_figures as mf
from experiments.common import (Parts, Progress, base_parser, bounded, cli, format_table, parse_args,
                                positive_float, positive_int, success_rate)
from experiments.mission_figures import plot_curves, plot_episode  # noqa: F401 (public names of this module)
from vjax import validation
from vjax.fuzzy import rfdm
from vjax.io import write_csv, write_json
from vjax.mission import layer1, layer3
from vjax.mission import mission as M
from vjax.mission import operational as op
from vjax.mission import plant

QUICK_TIME = ("4 trials, only the conditions of the main program (main, paper, broken_thruster, beyond: one "
              "compilation, about 100 CPU s); --only adds the other ablations (one more compilation, shared by them)")
PAPER_SUCCESS = 0.80  # Carrera et al. 2014 / Kormushev et al. §3: 80 % of the valve turns in the real tank (4 valves)
GOAL = 0.90  # issue 12: at least 90 % under the paper's conditions
BROKEN_THRUSTER = 1  # the right (starboard) surge thruster, as experiments/fault_recovery.py
SHARED = ("main", "paper", "broken_thruster", "beyond")  # the conditions run by the main program (quick mode's default)
RECORD_MAX = 64  # runs of at most this many trials record the main run's traces (~0.5 MB per trial)
EPISODES = 4  # trials re-run with record=True for the episode figure
BEYOND = 2.0  # the "beyond" condition's current / oscillation ranges, times the nominal maxima
HEAVY_DROPOUT = 0.8  # the heavy_dropout conditions' camera drop-out maximum (nominal MissionConfig.dropout_max 0.2)
# [m/s] the nav_aid conditions' MissionConfig.ekf_velocity_std: the panel's speed the filter cannot see, bounded by
# the nominal oscillation's 0.05 m x 2 pi 0.25 Hz = 0.079 m/s, and the navigation's 0.01 m/s (chosen from that bound;
# a probe on seed 1, 64 trials at HEAVY_DROPOUT, turned 55, 56 and 56 of 56 free valves with 0.05, 0.1 and 0.2).
# Not the default: the aid's measurement treats the panel's velocity as white noise about zero, so it pulls the
# estimated relative velocity toward the tip's own and shrinks the relative movement input RFDM-2 reads (the
# fifteenth session's probe, the HANDMADE rows: movement max 0.80 -> 0.38 and 1.01 -> 0.60, true peaks ~0.47 and
# ~0.94): the RFDM then retracts less, and neither hand-made row retracts-and-resumes (2013 Fig. 5) any more
NAV_AID = 0.1
# [s] the gap_aid_1s conditions' MissionConfig.ekf_gap_aid_s: the twenty-first session's default, the navigation aid
# from camera gaps of 5 camera periods (0.2 s each) on; the default is 0.5 s since the twenty-second session (its
# comment: the measurements)
LONG_GAP_AID = 1.0
# [-] the gate_reset condition's MissionConfig.ekf_gate_reset (default 0: never): the EKF restarted at the camera after
# 3 gate rejections in a row (0.6 s at the camera's rate); its comment says why (trial 49 of seed 0)
GATE_RESET = 3
# the strong_oscillation conditions' ranges: amplitude [m] and frequency [Hz], the top of the nominal 0-0.05 m and
# 0.05-0.25 Hz (MissionConfig.oscillation_max_m / oscillation_hz), as the sets of MissionConfig.force_gain's comment
STRONG_OSCILLATION = ((0.04, 0.05), (0.20, 0.25))
# [rad] MissionConfig.joint_margin_rad's default (its comment: the measurements), removed by the no_joint_margin
# conditions
JOINT_MARGIN = M.MissionConfig.joint_margin_rad
# Carrera et al. 2014 / Kormushev et al. §3: the tank (no current, a fixed panel, the valves free); sensor noise,
# camera drop-outs and the pose uncertainty stay as nominal. Numbers only: the main program runs it.
PAPER_OVERRIDES = {"current_max_mps": 0.0, "oscillation_max_m": 0.0, "blocked_probability": 0.0}
CONDITIONS = {  # name -> (MissionConfig overrides, thruster broken, what it removes)
    "main": ({}, False, "the full stack"),
    "paper": (PAPER_OVERRIDES, False, "the disturbances: the 2014 tank (no current, fixed panel, no blocked valve)"),
    "no_rfdm": ({"use_rfdm": False}, False, "RFDM-2/3 (plain DMP, decision 1, no abort)"),
    "untuned_rfdm": ({}, False, "layer 3's tuning (the untuned RFDM-2 / RFDM-3 decide)"),
    "no_ekf": ({"use_ekf": False}, False, "the EKF (raw camera position and finite-difference velocity)"),
    "no_force_control": ({"use_force_control": False}, False, "hybrid force/motion (position push into the handle)"),
    "broken_thruster": ({}, True, "a thruster (right surge broken, allocation unaware)"),
    "broken_thruster_recovery": ({"recovery": 1}, True, "a thruster, with the learned recovery policy"),
    "broken_thruster_reallocation": ({"recovery": 2}, True, "a thruster, with the health-aware re-allocation"),
    "broken_thruster_tip_point": ({"recovery": 3}, True, "a thruster, with tip-point control (heading free, "
                                                         "aligned on the held tip)"),
    "paper_broken_thruster": (PAPER_OVERRIDES, True, "the tank's conditions with a thruster broken (no recovery)"),
    "paper_broken_thruster_recovery": ({**PAPER_OVERRIDES, "recovery": 1}, True,
                                       "the tank's conditions with a thruster broken, the learned recovery policy"),
    "paper_broken_thruster_tip_point": ({**PAPER_OVERRIDES, "recovery": 3}, True,
                                        "the tank's conditions with a thruster broken, tip-point control"),
    "heavy_dropout": ({"dropout_max": HEAVY_DROPOUT}, False, f"nothing: camera drop-outs up to {HEAVY_DROPOUT:.0%} "
                                                              "(the EKF's gap filling under test)"),
    "heavy_dropout_no_ekf": ({"dropout_max": HEAVY_DROPOUT, "use_ekf": False}, False,
                             f"the EKF, with camera drop-outs up to {HEAVY_DROPOUT:.0%}"),
    "no_gap_aid": ({"ekf_gap_aid_s": float("inf")}, False,
                   "the navigation aid through camera gaps (the 2012 EKF alone)"),
    "heavy_dropout_no_gap_aid": ({"dropout_max": HEAVY_DROPOUT, "ekf_gap_aid_s": float("inf")}, False,
                                 f"the navigation aid through camera gaps, with camera drop-outs up to {HEAVY_DROPOUT:.0%}"),
    "gap_aid_1s": ({"ekf_gap_aid_s": LONG_GAP_AID}, False,
                   f"the aid from shorter gaps (from gaps of {LONG_GAP_AID:g} s, the former default, not 0.5 s)"),
    "heavy_dropout_gap_aid_1s": ({"dropout_max": HEAVY_DROPOUT, "ekf_gap_aid_s": LONG_GAP_AID}, False,
                                 f"the aid from shorter gaps (from {LONG_GAP_AID:g} s), with camera drop-outs up to "
                                 f"{HEAVY_DROPOUT:.0%}"),
    "gate_reset": ({"ekf_gate_reset": GATE_RESET}, False,
                   f"nothing: the EKF restarted at the camera after {GATE_RESET} gate rejections in a row (added)"),
    "nav_aid": ({"ekf_velocity_std": NAV_AID}, False, "nothing: the EKF with the navigation aid (added)"),
    "heavy_dropout_nav_aid": ({"dropout_max": HEAVY_DROPOUT, "ekf_velocity_std": NAV_AID}, False,
                              f"nothing: the navigation aid (added), with camera drop-outs up to {HEAVY_DROPOUT:.0%}"),
    "strong_oscillation": ({}, False, "nothing: the panel oscillation at the top of its range (4-5 cm, 0.20-0.25 Hz)"),
    "strong_oscillation_no_rfdm": ({"use_rfdm": False}, False,
                                   "RFDM-2/3 (plain DMP), under the strongest oscillation"),
    "no_joint_margin": ({"joint_margin_rad": 0.0}, False,
                        f"eq. 11's joint-limit margin ({JOINT_MARGIN:g} rad inside the stops; the limits at the stops)"),
    "strong_oscillation_no_joint_margin": ({"joint_margin_rad": 0.0}, False,
                                           "the joint-limit margin, under the strongest oscillation"),
    "beyond": ({}, False, f"nothing: current and oscillation ranges x{BEYOND:g} (degradation curve)"),
}
ABLATIONS = ("no_rfdm", "untuned_rfdm", "no_ekf", "no_force_control", "broken_thruster", "broken_thruster_recovery",
             "broken_thruster_reallocation", "broken_thruster_tip_point", "paper_broken_thruster",
             "paper_broken_thruster_recovery", "paper_broken_thruster_tip_point", "heavy_dropout",
             "heavy_dropout_no_ekf", "no_gap_aid", "heavy_dropout_no_gap_aid", "gap_aid_1s",
             "heavy_dropout_gap_aid_1s", "gate_reset", "nav_aid", "heavy_dropout_nav_aid",
             "strong_oscillation",
             "strong_oscillation_no_rfdm", "no_joint_margin", "strong_oscillation_no_joint_margin")
# Hand-made rows of the episode batch that make RFDM-2 answer r < 0 during the approach (2013 Fig. 5): the relative
# movement input is the valve's low-passed speed / movement_scale (0.1 m/s); the untuned RFDM-2 answers about
# 0.94 - 1.9 m for a movement m in [0, 1] with a fresh camera (Table I: Small -> Forward, Medium -> Stop, Big ->
# Backward), so r < 0 above m ~ 0.5. A panel oscillating by a sin(w t + phi) moves at up to a w |(1, cos(phi)/2, 0)|
# m/s: 0.15 m at 0.05 Hz (phi = pi/2: calm at the start) peaks at ~0.05 m/s (m up to ~0.9 with the estimate's
# noise): the approach retracts near the speed peaks and goes on between them (seed 0 with the mission of commit
# d824f7b: the valve turned at ~65 s; later mission versions may differ, summary.json says what happened);
# 0.15 m at 0.1 Hz (phi = 0) peaks at ~0.1 m/s: the approach retracts and resumes twice per period without net
# progress (the RFDM waits for a calm panel; seed 0: a timeout). Trial 0's start pose and friction, no current,
# healthy thrusters, the valves free, nominal camera drop-out.
HANDMADE = (
    ("slow panel oscillation, 0.15 m at 0.05 Hz, calm at the start",
     {"oscillation_m": 0.15, "oscillation_hz": 0.05, "oscillation_phase": float(np.pi / 2)}),
    ("strong panel oscillation, 0.15 m at 0.1 Hz", {"oscillation_m": 0.15, "oscillation_hz": 0.1,
                                                    "oscillation_phase": 0.0}),
)


# ------------------------------------------------------------------------------------------ statistics


def cause_counts(cause) -> dict:
    """Counts per cause name (:data:`vjax.mission.mission.CAUSES`; ``none`` = every valve turned)."""
    cause = np.asarray(cause, int)
    return {name: int((cause == i).sum()) for i, name in enumerate(M.CAUSES) if (cause == i).any()}


# ---------------------------------------------------------------------------------------- the missions


def mission_config(valves=(1,), horizon_s: float | None = None, **overrides) -> M.MissionConfig:
    """The experiment's :class:`MissionConfig`: ``valves``, a horizon of 90 s per valve by default."""
    horizon = 90.0 * len(valves) if horizon_s is None else horizon_s
    return M.MissionConfig(valves=tuple(valves), horizon_s=horizon, **overrides)


def trial_inputs(seed: int, trials: int, config: M.MissionConfig):
    """``(keys (N, 2), conditions)``: the trial keys and their conditions, as :func:`missions` draws them."""
    validation.check_int("trials", trials, 1)
    keys = jax.random.split(jax.random.PRNGKey(seed), trials)
    conditions = jax.jit(jax.vmap(lambda k: M.sample_conditions(jax.random.split(k)[0], config)))(keys)
    return keys, conditions


def break_thruster(conditions: M.Conditions, thruster: int = BROKEN_THRUSTER) -> M.Conditions:
    return conditions._replace(health=conditions.health.at[:, thruster].set(0.0))


def strong_oscillation(conditions: M.Conditions, seed: int, ranges=STRONG_OSCILLATION) -> M.Conditions:
    """``conditions`` with each trial's panel oscillation amplitude and frequency redrawn uniformly in ``ranges``
    (``((m_lo, m_hi), (hz_lo, hz_hi))``) from a key of their own (``seed`` folded with 2,000,000: independent of the
    trial keys); the phase and every other draw kept. ``.at[].set`` keeps the arrays' dtypes and weak types, so the
    batch runs the main program."""
    (m_lo, m_hi), (hz_lo, hz_hi) = ranges
    if not 0.0 <= m_lo <= m_hi or not 0.0 < hz_lo <= hz_hi:  # NaN fails these too
        raise ValueError(f"ranges: expected 0 <= m_lo <= m_hi and 0 < hz_lo <= hz_hi, got {ranges!r}")
    validation.check_int("seed", seed, 0)
    n = np.shape(getattr(conditions, "oscillation_m", None))[:1]
    M.check_conditions(conditions, n)  # batched: (N,) leading axis
    n = n[0]
    k_m, k_hz = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 2_000_000))
    amplitude = jax.random.uniform(k_m, (n,), minval=m_lo, maxval=m_hi)
    frequency = jax.random.uniform(k_hz, (n,), minval=hz_lo, maxval=hz_hi)
    return conditions._replace(oscillation_m=conditions.oscillation_m.at[:].set(amplitude),
                               oscillation_hz=conditions.oscillation_hz.at[:].set(frequency))


UNTUNED_CONDITIONS = ("untuned_rfdm",)  # the conditions decided by the untuned RFDMs (the others: the tuned pair)


RECORDED_BATCHES = ("episode", "retract")  # the recorded batches beside the conditions (main's program and RFDMs)


def condition_rfdms(name: str, tuned):
    """``(rfdm2, rfdm3)`` that decide condition ``name`` (a key of :data:`CONDITIONS` or one of
    :data:`RECORDED_BATCHES`): the untuned systems of :mod:`vjax.fuzzy.rfdm` in :data:`UNTUNED_CONDITIONS`, else
    ``tuned`` (the run's layer-3 pair). ValueError for an unknown name."""
    if name not in CONDITIONS and name not in RECORDED_BATCHES:
        raise ValueError(f"name: expected a condition of valve_mission.CONDITIONS or one of {RECORDED_BATCHES}, "
                         f"got {name!r}")
    return (rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()) if name in UNTUNED_CONDITIONS else tuple(tuned)


def skill_and_rfdms(tuned: bool = True):
    """``(model, rfdm2, rfdm3)``: the recorded 8-DoF skill and the mission's RFDM-2 / RFDM-3: layer 3's tuned pair
    installed in the package (:func:`vjax.mission.layer3.installed_rfdms`; default) or, ``tuned=False``, the untuned
    systems of :mod:`vjax.fuzzy.rfdm` (Table I and the chapter's RFDM-3)."""
    model, _, _ = layer1.recorded_skill()
    pair = layer3.installed_rfdms() if tuned else (rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned())
    return (model, *pair)


CPU_CHUNK = 32  # trials vmapped together on the CPU (:func:`batch_size_for`)


def batch_size_for(trials: int, backend: str | None = None) -> int | None:
    """The ``batch_size`` of :func:`vjax.mission.mission.missions` for ``trials`` on ``backend`` (default JAX's):
    None (all at once) on an accelerator or for at most :data:`CPU_CHUNK` trials, else :data:`CPU_CHUNK`: on the
    2-core CPU one vmapped program of 256 trials or more never returned (XLA:CPU, jaxlib 0.10.2: every worker
    thread idle in its pool; docs/benchmarks.md), chunks of 32 run (the same outcomes)."""
    validation.check_int("trials", trials, 1)
    backend = jax.default_backend() if backend is None else backend
    return CPU_CHUNK if backend == "cpu" and trials > CPU_CHUNK else None


def compile_missions(keys, config: M.MissionConfig, model, rfdm2, rfdm3, conditions, options=None):
    """``(run, compile_s)``: the vmapped mission program of ``config`` for these shapes compiled ahead of
    time (``options``: XLA compiler options), and a ``run()`` that calls it on these inputs; the trials
    chunked as :func:`batch_size_for` says.

    Uses the program :func:`vjax.mission.mission.missions` runs (its static / numeric config split), so
    configs that differ only in numbers share one compilation, in this process and in JAX's persistent
    cache."""
    start = time.perf_counter()
    lowered, call = M.lower_missions(keys, config, model, rfdm2, rfdm3, conditions,
                                     batch_size=batch_size_for(len(keys)))
    compiled = lowered.compile(options)
    compile_s = time.perf_counter() - start

    def run():
        return jax.block_until_ready(call(compiled))

    return run, compile_s


def handmade_conditions(base: M.Conditions, seed: int, rows=HANDMADE):
    """``(keys (H, 2), conditions)``: the :data:`HANDMADE` rows (trial 0's start pose and friction, no current,
    healthy thrusters, the valves free, and each row's overrides) with keys of their own. Built from ``base``'s
    arrays by ``.at[].set`` (their dtypes and weak types kept), so a batch with them runs ``base``'s program."""
    h = len(rows)
    c = jax.tree.map(lambda a: jnp.repeat(a[:1], h, axis=0), base)
    c = c._replace(current_ned=c.current_ned.at[:].set(0.0), health=c.health.at[:].set(1.0),
                   locked=c.locked.at[:].set(0.0))
    for i, (_, overrides) in enumerate(rows):
        c = c._replace(**{k: getattr(c, k).at[i].set(v) for k, v in overrides.items()})
    keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(seed), 1_000_000 + i) for i in range(h)])
    return keys, c


def concat_inputs(*parts):
    """``(keys, conditions)`` pairs joined along the trial axis."""
    keys = jnp.concatenate([k for k, _ in parts])
    conditions = jax.tree.map(lambda *a: jnp.concatenate(a), *[c for _, c in parts])
    return keys, conditions


def take(conditions: M.Conditions, indices) -> M.Conditions:
    return jax.tree.map(lambda a: a[np.asarray(indices, int)], conditions)


TRACE_FIELDS = ("time", "mode", "decision", "p_true", "p_hat", "camera", "received", "normal_force", "force",
                "gamma", "valve_angle", "phase", "reference", "pose", "movement", "inputs2", "qpos")


def outcome_record(out: M.Outcome, compile_s: float, run_s: float) -> dict:
    record = {f: np.asarray(getattr(out, f)).tolist() for f in M.OUTCOME_FIELDS}
    record.update(compile_s=compile_s, run_s=run_s)
    return record


def episode_records(trace: dict, rows, labels=None) -> list:
    """The recorded fields (``TRACE_FIELDS``) of the batch rows ``rows``, cut at the mission's end (DONE, or the
    final state of a failure: :func:`experiments.mission_figures.episode_end`);
    ``labels``: each episode's ``trial`` (default the row: the trial index where the batch is all trials)."""
    episodes = []
    for n, i in enumerate(rows):
        end = mf.episode_end(trace["mode"][i], trace["time"][i])
        label = int(i) if labels is None else labels[n]
        episodes.append({"trial": label, **{f: np.asarray(trace[f][i][:end]).tolist() for f in TRACE_FIELDS}})
    return episodes


def retract_search(trace: dict, rows, labels, alpha: float, success) -> dict:
    """The approach's retractions (:func:`experiments.mission_figures.retract_segments`, ``alpha``: the DMP's phase
    constant) in batch rows ``rows`` (labelled ``labels``; ``success``: the batch's outcomes): ``{searched, found:
    [{trial, segment, segments, success}], best}`` where ``best`` is the row whose counted retraction is the largest,
    a successful mission first, with its episode record, or None."""
    found, rank = [], {}
    for i, label in zip(rows, labels):
        end = mf.episode_end(trace["mode"][i], trace["time"][i])
        cut = {k: np.asarray(trace[k][i][:end]) for k in ("time", "mode", "decision", "phase", "reference")}
        segments = mf.retract_segments(cut["time"], cut["mode"], cut["decision"], cut["phase"], alpha, cut["reference"])
        seg = mf.best_retract_resume(segments)
        if seg is not None:
            found.append({"trial": label, "segment": seg, "segments": sum(s["counts"] for s in segments),
                          "success": bool(success[i])})
            rank[len(found) - 1] = i
    result = {"searched": list(labels), "found": found, "best": None}
    if found:
        n = max(range(len(found)), key=lambda k: (found[k]["success"], found[k]["segment"]["retreat_s"]))
        result["best"] = {**found[n], "episode": episode_records(trace, [rank[n]], [found[n]["trial"]])[0]}
    return result


def pick_episodes(main: dict, count: int = EPISODES) -> list:
    """Trial indices for the episode figure: the first success, the first reported blocked valve, the first
    other failure, then the next trials."""
    success, cause = np.asarray(main["success"], bool), np.asarray(main["cause"], int)
    picks = []
    for mask in (success, cause == M.BLOCKED_VALVE, (~success) & (cause != M.BLOCKED_VALVE)):
        if mask.any():
            picks.append(int(np.argmax(mask)))
    picks += [i for i in range(success.size) if i not in picks]
    return picks[:count]


# ------------------------------------------------------------------------------------------- reporting


def summarise(name: str, record: dict, free) -> dict:
    success = np.asarray(record["success"], bool)
    cause = np.asarray(record["cause"], int)
    blocked_ok = (cause == M.BLOCKED_VALVE) & np.asarray(record["blocked_correct"], bool)
    summary = {**success_rate(success), "failure_causes": cause_counts(cause)}
    summary["free_valves"] = success_rate(success[free])
    summary["correct_outcome"] = success_rate(success | blocked_ok)
    summary["time_s_median_success"] = float(np.median(np.asarray(record["time_s"])[success])) if success.any() else None
    summary.update(compile_s=record["compile_s"], run_s=record["run_s"],
                   removed=CONDITIONS[name][2])
    return summary


def paired_time(main: dict, other: dict) -> dict | None:
    """The time cost of a condition against ``main`` on the same trials: over the ``n`` trials that both turned,
    the median and mean of ``time_s(other) - time_s(main)`` [s] and the mean's 95 % normal interval (None when
    no trial succeeded in both). A part that succeeds no more often can still make the mission faster."""
    both = np.asarray(main["success"], bool) & np.asarray(other["success"], bool)
    if not both.any():
        return None
    diff = np.asarray(other["time_s"], float)[both] - np.asarray(main["time_s"], float)[both]
    half = 1.96 * float(np.std(diff, ddof=1)) / np.sqrt(diff.size) if diff.size > 1 else float("nan")
    return {"n": int(diff.size), "median_s": float(np.median(diff)), "mean_s": float(np.mean(diff)),
            "mean_interval_s": [float(np.mean(diff)) - half, float(np.mean(diff)) + half]}


def _pct(r: dict) -> list:
    return [f"{r['success_rate']:.1%}", "[{:.1%}, {:.1%}]".format(*r["interval"]), r["n"]]


def paper_table(main: dict | None, paper: dict | None = None) -> tuple[str, dict]:
    """The table vs the 2014 paper's 80 % and the 90 % goal. The compared number is the ``paper`` condition's
    (the tank's conditions: no current, fixed panel, valves free); the ``main`` rows (randomised disturbance)
    stand beside it. Without ``paper`` the verdict falls back to ``main``'s free-valve trials (said in
    ``basis``)."""
    compared = paper["free_valves"] if paper is not None else main["free_valves"]
    lo, hi = compared["interval"]
    verdict = ("met" if lo >= GOAL else "met by the point estimate, not by the 95 % interval's lower bound"
               if compared["success_rate"] >= GOAL else "MISSED")
    rows = [["Carrera et al. 2014", "real tank, no current, fixed panel, 4 valves", f"{PAPER_SUCCESS:.0%}", "-", "-"]]
    if paper is not None:
        rows.append(["vjax, paper conditions (COMPARED)", "no current, no oscillation, no blocked valve; "
                     "sensor noise, drop-outs, pose uncertainty nominal", *_pct(paper["free_valves"])])
    if main is not None:
        rows += [["vjax, randomised disturbance", "trials with every mission valve free", *_pct(main["free_valves"])],
                 ["vjax, randomised disturbance", "all trials (a blocked valve = not turned)", *_pct(main)],
                 ["vjax, randomised disturbance", "correct outcome (turned, or blocked and reported)",
                  *_pct(main["correct_outcome"])]]
    text = format_table(["", "conditions", "success", "95 % Wilson", "trials"], rows)
    basis = ("the paper condition (the 2014 tank: no current, a fixed panel, every valve free; sensor noise, camera "
             "drop-outs and the start pose uncertainty as nominal); the randomised-disturbance rows (current up to "
             "the documented maximum, panel oscillation, blocked valves) are beside it, not compared"
             if paper is not None else
             "the paper condition was not run: the main run's trials with every mission valve free, under the "
             "randomised disturbance (harder than the paper's tank)")
    return text, {"paper_success_rate": PAPER_SUCCESS, "goal": GOAL, "measured": compared["success_rate"],
                  "interval": [lo, hi], "n": compared["n"], "verdict": verdict,
                  "compared_condition": "paper" if paper is not None else "main (free valves)", "rows": rows,
                  "basis": basis}


def binned_rates(values, success, edges) -> list:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        mask = (values >= lo) & (values < hi) if hi != edges[-1] else (values >= lo) & (values <= hi)
        r = success_rate(success[mask])
        out.append({"lo": float(lo), "hi": float(hi), **r})
    return out


def degradation_curves(config, conditions_by_name: dict, records: dict, free_by_name: dict, bins: int) -> dict:
    """Success rate (free-valve trials) binned by current speed and by oscillation amplitude, over the main run
    and the ``beyond`` run together (either where only one ran)."""
    names = [n for n in ("main", "beyond") if n in records]
    speed = np.concatenate([np.linalg.norm(np.asarray(conditions_by_name[n].current_ned), axis=1) for n in names])
    amp = np.concatenate([np.asarray(conditions_by_name[n].oscillation_m) for n in names])
    success = np.concatenate([np.asarray(records[n]["success"], bool) for n in names])
    free = np.concatenate([free_by_name[n] for n in names])
    scale = BEYOND if "beyond" in records else 1.0
    curves = {}
    for label, values, top in (("current_mps", speed, config.current_max_mps * scale),
                               ("oscillation_m", amp, config.oscillation_max_m * scale)):
        edges = np.linspace(0.0, top, bins + 1)
        curves[label] = {"nominal_max": config.current_max_mps if label == "current_mps" else config.oscillation_max_m,
                         "bins": binned_rates(values[free], success[free], edges)}
    curves["runs"] = names
    return curves


# ------------------------------------------------------------------------------------------------ main


def ekf_section(episodes, period_s: float, source: str) -> dict:
    """The ``ekf`` summary: RMSEs [m] of the EKF estimate and of the raw camera (its last sample held) against the
    truth, pooled over the recorded random episodes (from each one's first camera sample on), and inside the camera
    gaps (no sample for more than 1.5 camera periods)."""
    errors = [mf.estimate_errors(e["p_true"], e["p_hat"], e["camera"], e["received"], e["time"], period_s)
              for e in episodes]
    pooled = mf.pooled_errors(errors)
    per = [{"trial": e["trial"], **mf.pooled_errors([err])} for e, err in zip(episodes, errors)]
    received = np.concatenate([np.asarray(e["received"], bool) for e in episodes]) if episodes else np.zeros(0, bool)
    return {"source": source, "trials": [e["trial"] for e in episodes], **pooled, "per_episode": per,
            "camera_samples": int(received.sum()), "camera_period_s": period_s,
            "what": "tip - handle in the valve frame (m); camera: z_cam where received (with outliers), held between "
                    "samples; EKF: the constant-acceleration filter's position (Carrera et al. 2012)"}


def main(argv=None):
    parser = base_parser(__doc__, "results/valve_mission", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--trials", type=positive_int, default=None, help="randomised trials (default 1000, quick 4)")
    parser.add_argument("--valves", type=int, nargs="+", default=[1], choices=range(4),
                        help="the valves of each mission, in order")
    parser.add_argument("--horizon-s", type=positive_float, default=None, help="mission horizon (default 90 s per valve)")
    parser.add_argument("--bins", type=positive_int, default=5, help="bins of each degradation curve")
    parser.add_argument("--only", nargs="+", default=None, choices=tuple(CONDITIONS) + ("episode",),
                        help="run only these conditions (the others are reported from stored parts if any)")
    parser.add_argument("--budget-s", type=positive_float, default=None,
                        help="start no new condition when the seconds spent plus the dearest condition computed so far "
                             "(compile + run) exceed this (rerun the same command to finish the rest)")
    parser.add_argument("--rfdm", type=Path, default=None,
                        help="a tuned RFDM-2 / RFDM-3 file (experiments/mission_tuning.py's rfdm_tuned.json); "
                             "default: the installed one, vjax/mission/rfdm_tuned.json")
    parser.add_argument("--frames", type=bounded(int, 0, 64), default=8,
                        help="rendered frames of the plotted episode (0: none)")
    args = parse_args(parser, argv)
    progress = Progress("valve_mission")
    parts = Parts(args, __file__, progress, ignore=("budget_s", "frames"))
    options = None  # XLA's defaults: level 0 (compiler_options) saves ~15 % of the compile, doubles the run
    trials = args.trials or (4 if args.quick else 1000)
    config = mission_config(tuple(args.valves), args.horizon_s)
    selected = args.only or (SHARED if args.quick else tuple(CONDITIONS) + ("episode",))
    record_main = trials <= RECORD_MAX
    model, demo_times, demos = layer1.recorded_skill()
    rfdm_file = layer3.TUNED_FILE if args.rfdm is None else args.rfdm
    rfdm2, rfdm3 = layer3.installed_rfdms(rfdm_file)
    rfdm_label = (f"tuned RFDM-2 / RFDM-3 (layer 3, {'installed ' if args.rfdm is None else ''}{rfdm_file}); "
                  f"untuned (vjax.fuzzy.rfdm) in {', '.join(UNTUNED_CONDITIONS)}")

    def rfdm_key(name):  # parts keyed by the values of the RFDMs that decide
        return repr([np.asarray(leaf).tolist() for leaf in jax.tree.leaves(condition_rfdms(name, (rfdm2, rfdm3)))])
    keys, base = trial_inputs(args.seed, trials, config)
    beyond_config = dataclasses.replace(config, current_max_mps=config.current_max_mps * BEYOND,
                                        oscillation_max_m=config.oscillation_max_m * BEYOND)
    paper_config = dataclasses.replace(config, **PAPER_OVERRIDES)
    conditions = {name: break_thruster(base) if broken else base for name, (_, broken, _) in CONDITIONS.items()}
    conditions["beyond"] = trial_inputs(args.seed, trials, beyond_config)[1]
    conditions["paper"] = trial_inputs(args.seed, trials, paper_config)[1]
    for name in ("paper_broken_thruster", "paper_broken_thruster_recovery", "paper_broken_thruster_tip_point"):
        conditions[name] = break_thruster(conditions["paper"])
    heavy = trial_inputs(args.seed, trials, dataclasses.replace(config, dropout_max=HEAVY_DROPOUT))[1]
    for name in ("heavy_dropout", "heavy_dropout_no_ekf", "heavy_dropout_no_gap_aid", "heavy_dropout_gap_aid_1s",
                 "heavy_dropout_nav_aid"):
        conditions[name] = heavy  # the same draws, drop-outs x4
    for name in ("strong_oscillation", "strong_oscillation_no_rfdm", "strong_oscillation_no_joint_margin"):
        conditions[name] = strong_oscillation(base, args.seed)
    hand_keys, hand_conditions = handmade_conditions(base, args.seed)
    hand_labels = [f"handmade-{h}" for h in range(len(HANDMADE))]
    locked = {name: np.asarray(c.locked)[:, list(config.valves)] for name, c in conditions.items()}
    free_by_name = {name: lk.sum(axis=1) == 0 for name, lk in locked.items()}
    free = free_by_name["main"]
    start, notes, records = time.perf_counter(), [], {}
    traces = []
    progress(f"{trials} trials, valves {config.valves}, horizon {config.horizon_s:g} s "
             f"({config.num_steps} control steps of {config.dt:g} s); {int((~free).sum())} trials with a blocked valve; "
             f"device {jax.devices()[0].device_kind}")

    def compute(name, overrides, record=False, batch=None, rows=None, labels=None, search=None):
        """One condition's missions. ``batch``: other ``(keys, conditions)`` than all trials of ``name``;
        ``rows`` / ``labels``: the recorded batch rows to keep as episodes and their trial labels (default the
        picks of :func:`pick_episodes`); ``search``: the rows (default all) searched for a retract-and-resume."""
        cfg = dataclasses.replace(config, **overrides, record=record)
        k, c = batch if batch is not None else (keys, conditions[name])
        progress(f"{name}: compiling ({len(k)} trials)")
        run, compile_s = compile_missions(k, cfg, model, *condition_rfdms(name, (rfdm2, rfdm3)), c, options)
        progress(f"{name}: compiled in {compile_s:.1f} s, running")
        t0 = time.perf_counter()
        out = run()
        run_s = time.perf_counter() - t0
        result = outcome_record(out, compile_s, run_s)
        costs.append(compile_s + run_s)
        success = np.asarray(out.success)
        progress(f"{name}: {success.mean():.1%} success in {run_s:.1f} s; causes {cause_counts(out.cause)}")
        if record:
            trace = {f: np.asarray(out.trace[f]) for f in TRACE_FIELDS}
            keep = list(rows) if rows is not None else pick_episodes(result)
            result["episodes"] = episode_records(trace, keep, labels)
            scan = list(search) if search is not None else list(range(len(k)))
            result["retract"] = retract_search(trace, scan, [result_label(i, rows, labels) for i in scan],
                                               float(model.alpha), success)
        return result

    def result_label(i, rows, labels):
        if labels is None:
            return int(i)
        return labels[list(rows).index(i)] if i in list(rows) else int(i)

    costs = []  # [s] compile + run of each condition computed in this call

    def over_budget(name):
        """--budget-s: no new condition when the time spent plus the dearest condition so far exceeds it."""
        if args.budget_s is None:
            return False
        return time.perf_counter() - start + (max(costs) if costs else 0.0) > args.budget_s

    order = ["main", "paper", "broken_thruster", *[a for a in ABLATIONS if a != "broken_thruster"], "beyond"]
    skipped = []
    part_settings = dict(trials=trials, valves=config.valves, horizon_s=config.horizon_s, xla=options,
                         device=jax.devices()[0].device_kind, analysis=mf.ANALYSIS_VERSION,
                         trace_fields=TRACE_FIELDS)
    for name in order:
        if name not in selected and not parts.path(name).exists():
            continue
        if over_budget(name) and not parts.path(name).exists():
            skipped.append(name)
            continue
        overrides, broken, _ = CONDITIONS[name]
        if name == "beyond":
            overrides = dict(current_max_mps=beyond_config.current_max_mps,
                             oscillation_max_m=beyond_config.oscillation_max_m)
        recorded = record_main and name in SHARED  # one program
        keep = None if name == "main" else ()  # the episodes of main's picks (the others: only their retractions)
        records[name] = parts.get(name, lambda: compute(name, overrides, record=recorded, rows=keep), record=recorded,
                                  overrides=repr(overrides), broken=broken, rfdm=rfdm_key(name), **part_settings)
    # the retract-and-resume episode: candidates {condition, trial, segment, segments, success, episode}; a successful
    # mission first, then a healthy vehicle (a broken thruster's drift reads as valve movement), a random trial before
    # a hand-made row, then the largest retraction
    candidates, found_log, hand_outcomes, handmade_run = [], [], {}, False

    def collect(condition, result, episodes=None):
        for f in result["found"]:
            found_log.append({"condition": condition, **f})
            if episodes is not None:
                candidates.append({"condition": condition, **f,
                                   "episode": next(e for e in episodes if e["trial"] == f["trial"])})
        if episodes is None and result["best"] is not None:
            candidates.append({"condition": condition, **result["best"]})

    if "main" in records:
        if "episodes" in records["main"]:
            traces = records["main"]["episodes"]
            for name in SHARED:  # the recorded random trials of the main program's runs
                if name in records and "retract" in records[name]:
                    collect(name, records[name]["retract"])
            if not any(c["success"] for c in candidates) and not (over_budget("retract")
                                                                  and not parts.path("retract").exists()):
                # no recorded random mission retracts, resumes and succeeds: the hand-made rows, padded with the first
                # trials to the main program's batch (the same compiled program)
                n_hand = min(len(HANDMADE), trials)
                pad = list(range(trials - n_hand))
                batch = concat_inputs((hand_keys[:n_hand], take(hand_conditions, range(n_hand))),
                                      (keys[np.asarray(pad, int)], take(base, pad)))
                rec = parts.get("retract", lambda: compute("retract", {}, record=True, batch=batch,
                                                           rows=list(range(n_hand)), labels=hand_labels[:n_hand],
                                                           search=list(range(n_hand))),
                                record=True, handmade=repr(HANDMADE), seed=args.seed, rfdm=rfdm_key("retract"),
                                **part_settings)
                collect("handmade", rec["retract"], rec["episodes"])
                hand_outcomes = {lab: M.CAUSES[int(rec["cause"][n])] for n, lab in enumerate(hand_labels[:n_hand])}
                handmade_run = True
            elif not any(c["success"] for c in candidates):
                skipped.append("retract")
        elif ("episode" in selected or parts.path("episode").exists()) and not (
                over_budget("episode") and not parts.path("episode").exists()):
            picks = pick_episodes(records["main"])
            batch = concat_inputs((keys[np.asarray(picks)], take(base, picks)), (hand_keys, hand_conditions))
            rows = list(range(len(picks) + len(HANDMADE)))
            labels = [*picks, *hand_labels]
            ep = parts.get("episode", lambda: compute("episode", {}, record=True, batch=batch, rows=rows, labels=labels),
                           picks=picks, handmade=repr(HANDMADE), seed=args.seed, rfdm=rfdm_key("episode"),
                           **part_settings)
            traces = [e for e in ep["episodes"] if not str(e["trial"]).startswith("handmade")]
            collect("episode", ep["retract"], ep["episodes"])
            hand_outcomes = {lab: M.CAUSES[int(ep["cause"][n])] for n, lab in enumerate(labels)
                             if str(lab).startswith("handmade")}
            handmade_run = True
        else:
            skipped.append("episode")
    for c in candidates:
        c["handmade"] = str(c["trial"]).startswith("handmade")
        run = c["condition"] if c["condition"] in records else "main"
        c["outcome"] = (hand_outcomes.get(str(c["trial"])) if c["handmade"] else
                        M.CAUSES[int(records[run]["cause"][int(c["trial"])])])
    retract = max(candidates, key=lambda c: (c["success"], c["condition"] != "broken_thruster", not c["handmade"],
                                             c["segment"]["retreat_s"]), default=None)
    wall = time.perf_counter() - start

    summary = {"trials": trials, "seed": args.seed, "valves": list(config.valves), "horizon_s": config.horizon_s,
               "device": jax.devices()[0].device_kind, "wall_s": wall,
               "randomisation": {k: getattr(config, k) for k in ("start_std_m", "start_yaw_std", "oscillation_max_m",
                                                                   "oscillation_hz", "current_max_mps", "dropout_max",
                                                                   "friction_range_nm", "blocked_probability")},
               "trials_with_blocked_valve": int((~free).sum()), "rfdm": rfdm_label,
               "rfdm_tuning": layer3.installed_info(rfdm_file),
               "broken_thruster": BROKEN_THRUSTER}
    per = {name: summarise(name, rec, free_by_name[name]) for name, rec in records.items()}
    keys_out = ("success_rate", "interval", "failure_causes", "free_valves", "correct_outcome", "compile_s", "run_s",
                "removed")
    if "main" in per:
        m = per["main"]
        summary.update(success_rate=m["success_rate"], interval=m["interval"], failure_causes=m["failure_causes"],
                       success_rate_free_valves=m["free_valves"], correct_outcome=m["correct_outcome"],
                       compile_s=m["compile_s"], run_s=m["run_s"])
    if "paper" in per:
        summary["paper_conditions"] = {
            **{k: per["paper"][k] for k in keys_out if k != "removed"},
            "overrides": PAPER_OVERRIDES, "time_s_median_success": per["paper"]["time_s_median_success"],
            "what": "the 2014 paper's tank (Carrera et al. 2014, Kormushev et al. §3: a controlled water tank, no "
                    "current, a fixed panel; a perturbed environment is the paper's future work): the main run's "
                    "trials and draws with no current, no panel oscillation and no blocked valve; sensor noise, "
                    "camera drop-outs and outliers, the start pose uncertainty, valve friction as nominal. The rate "
                    "compared with the paper's 80 % and the 90 % goal."}
    if "main" in per or "paper" in per:
        table, verdict = paper_table(per.get("main"), per.get("paper"))
        summary["paper_comparison"] = verdict
        print("\nvs the paper (goal >= 90 % under the paper's conditions):\n" + table
              + f"\nverdict: {verdict['verdict']} ({verdict['compared_condition']})\n")
    summary["ablations"] = {name: {k: per[name][k] for k in (*keys_out, "time_s_median_success")}
                            for name in ABLATIONS if name in per}
    if "main" in records:
        for name in summary["ablations"]:
            summary["ablations"][name]["time_s_vs_main"] = paired_time(records["main"], records[name])
    if "main" in per and (summary["ablations"] or "paper" in per):
        def slower(name):
            t = paired_time(records["main"], records[name]) if name in ABLATIONS else None
            return "-" if t is None else f"{t['median_s']:+.1f} / {t['mean_s']:+.1f} (n {t['n']})"
        rows = [[name, per[name]["success_rate"], per[name]["free_valves"]["success_rate"],
                 "[{:.3f}, {:.3f}]".format(*per[name]["interval"]), slower(name),
                 ", ".join(f"{k} {v}" for k, v in per[name]["failure_causes"].items())]
                for name in ("main", "paper", *ABLATIONS) if name in per]
        print(format_table(["condition", "success", "free valves", "95 % Wilson",
                            "time vs main [s] median / mean", "causes"], rows, "{:.3f}"))
    if "beyond" in per:
        summary["beyond"] = {k: per["beyond"][k] for k in ("success_rate", "interval", "failure_causes", "free_valves")}
    compile_total = sum(r["compile_s"] for r in records.values())
    summary["compile_s_total"] = compile_total
    # wall_s is this invocation's; a resumed run reads its finished parts back, so the parts' own times add up
    summary["parts_s_total"] = sum(r["compile_s"] + r["run_s"] for r in records.values())
    skipped += [n for n in (*order, "episode") if n not in records and n not in skipped
                and not (n == "episode" and traces)]
    if skipped:
        notes.append("Not run in this call (--budget-s, --only, or quick mode's one-program default): "
                     + ", ".join(skipped) + "; run the same command again (with --only NAME ...) to compute them.")
    notes.append("Every condition runs the main program: the ablation switches (use_rfdm / use_ekf / "
                 "use_force_control / recovery) are traced config numbers and a thruster is broken through the trial "
                 "conditions' health, so each condition costs its run time only (quick mode runs the SHARED ones).")
    notes.append("success_rate counts a trial with a blocked mission valve as not turned (cause blocked_valve "
                 "when reported). paper_comparison compares the paper condition (no current, fixed panel, valves "
                 "free) with the paper's 80 % and the 90 % goal; the randomised-disturbance (main) rows stand beside "
                 "it and are harder than the paper's tank.")
    if config.valves != (0, 1, 2, 3):
        notes.append(f"Each trial is a mission over valves {list(config.valves)} (the paper's tank run: 4 valves).")
    out = args.out
    if "main" in records or "beyond" in records:
        curves = degradation_curves(config, conditions, records, free_by_name, args.bins)
        summary["degradation"] = curves
        plot_curves(out, curves, per["paper"]["free_valves"] if "paper" in per else None, (PAPER_SUCCESS, GOAL))
        if "beyond" not in records:
            notes.append("The degradation curve covers only the nominal ranges (the beyond run is missing).")
        if "main" not in records:
            notes.append("The degradation curve is the beyond run's alone (its draws span the nominal ranges too).")
        header = ["condition", "trial", "success", "cause", "valves_turned", "time_s", "retries", "current_mps",
                  "oscillation_m", "oscillation_hz", "dropout", "blocked"]
        rows = []
        for name, rec in records.items():
            # NumPy once per condition: indexing a device array per row costs a device round trip each (on the
            # H100 the 26,000 rows of 26 conditions took minutes)
            c = jax.tree.map(np.asarray, conditions[name])
            speed = np.linalg.norm(c.current_ned, axis=1)
            for i in range(trials):
                rows.append([name, i, int(rec["success"][i]), M.CAUSES[int(rec["cause"][i])], rec["valves_turned"][i],
                             round(float(rec["time_s"][i]), 3), rec["retries"][i],
                             round(float(speed[i]), 4), round(float(c.oscillation_m[i]), 4),
                             round(float(c.oscillation_hz[i]), 4), round(float(c.dropout[i]), 4),
                             int(locked[name][i].sum())])
        write_csv(out / "trials.csv", header, rows)
    period_s = config.camera_period_steps * config.dt
    if traces:
        ep = traces[0]
        rec = records["main"]
        outcome = M.CAUSES[int(rec["cause"][ep["trial"]])].replace("none", "success")
        plot_episode(out, ep, config, outcome)
        summary["episode"] = {"trials": [e["trial"] for e in traces], "plotted": ep["trial"], "outcome": outcome,
                              "source": "main run (recorded)" if record_main else "re-run with record=True"}
        mf.plot_reproduction_8dof(out, demo_times, demos, ep, outcome)
        summary["reproduction_8dof"] = {
            "trial": ep["trial"], "demonstrations": int(len(demos)), "demonstration_s": float(demo_times[-1]),
            "file": "vjax/mission/demonstrations.npz (vjax.mission.layer1.recorded_skill)",
            "at_first_contact": at_first_contact(ep, demos),
            "approach_tracking_rmse_m": approach_tracking(ep)}
        summary["ekf"] = ekf_section(traces, period_s, summary["episode"]["source"] + ", condition main")
        mf.plot_ekf(out, ep, period_s, outcome, summary["ekf"])
    summary["retract_resume"] = {
        "found": found_log, "handmade_run": handmade_run,
        "handmade_rows": {lab: {"what": desc, "overrides": ov} for lab, (desc, ov) in zip(hand_labels, HANDMADE)},
        "handmade_outcomes": hand_outcomes,
        "criterion": f"an APPROACH run with the decision r < 0 that undid at least {mf.MIN_RETREAT_S:g} s of the learned "
                     "motion (phase), followed by progress again (the phase below its peak by as much) or a contact"}
    if retract is not None:
        label, seg = retract["trial"], retract["segment"]
        how = (f"hand-made row {label}: {HANDMADE[int(str(label).split('-')[1])][0]}" if retract["handmade"]
               else f"random trial {label} of the main run, re-run recorded" if retract["condition"] == "episode"
               else f"random trial {label} of the {retract['condition']} run")
        outcome = retract["outcome"].replace("none", "success")
        summary["retract_resume"]["plotted"] = {k: retract[k] for k in ("condition", "trial", "segment", "segments",
                                                                         "success", "handmade")}
        summary["retract_resume"]["plotted"].update(conditions=how, outcome=outcome)
        mf.plot_retract_resume(out, retract["episode"], seg,
                               f"Retract and resume driven by the tuned RFDM (2013 Fig. 5): {how} ({outcome})\n"
                               f"largest retraction {seg['start_s']:.1f}-{seg['end_s']:.1f} s: r down to "
                               f"{seg['min_decision']:.2f}, {seg['retreat_s']:.1f} s of the learned motion undone (tip "
                               f"reference {seg['retreat_m'] * 100:.1f} cm back along its path); progress again at "
                               f"{seg['resume_s']:.1f} s; {retract['segments']} such retraction(s)")
        notes.append(f"Retract-and-resume figure: {how} ({outcome}); {retract['segments']} retraction(s) during the "
                     f"approach that undid at least {mf.MIN_RETREAT_S:g} s of the learned motion and were followed by "
                     f"progress. Recorded random trials with one: {sum(f['trial'] not in hand_outcomes for f in found_log)}"
                     + (f"; the hand-made rows were run ({', '.join(f'{k}: {v}' for k, v in hand_outcomes.items())})"
                        if handmade_run else "") + ".")
    elif traces:
        notes.append("Retract-and-resume: no recorded episode (random or hand-made) has an approach retraction undoing "
                     f"at least {mf.MIN_RETREAT_S:g} s of the learned motion followed by progress; "
                     "fig_retract_resume.png not written.")
    not_produced = ["the persistent-autonomy run over the 4 valves with panel re-configurations (that is "
                    "experiments/persistent_autonomy.py)", "an MP4 of the rendered episode (PNG frames and a contact "
                    "sheet only)"]
    if not traces:
        not_produced.insert(0, "the episode figures (8-DoF reproduction, EKF, rendered frames): no recorded episode")
    if args.frames <= 0:
        not_produced.append("the rendered episode (--frames 0)")
    notes.append("Not produced here: " + "; ".join(not_produced) + ".")
    summary["notes"] = notes
    write_json(out / "summary.json", summary)
    if traces and args.frames > 0:  # last (and the summary written before): a GL start can fail in many ways
        ep = traces[0]
        rendering = mf.render_frames(out, plant.make_world(config.timestep, config.substeps).mj_model, ep, args.frames)
        rendering.update(trial=ep["trial"], MUJOCO_GL=os.environ.get("MUJOCO_GL"))
        summary["render"] = rendering
        if "error" in rendering:
            notes.insert(-1, f"Rendered episode skipped: {rendering['error']}")
        progress("render: " + (f"skipped ({rendering['error']})" if "error" in rendering
                               else f"{len(rendering['frames'])} frames, contact sheet {rendering['contact_sheet']}"))
        write_json(out / "summary.json", summary)
    progress(f"wrote {out / 'summary.json'} (wall {wall:.1f} s, compile {compile_total:.1f} s, parts "
             f"{summary['parts_s_total']:.1f} s)")
    return 0


def at_first_contact(episode: dict, demos) -> dict | None:
    """At the episode's first contact (the first PUSH step): the time [s], the distances [m] of the robot's vehicle
    position and tip from the DMP's reference, and of the tip from the demonstrations' mean end point (all in the
    valve frame); None without a contact."""
    mode = np.asarray(episode["mode"])
    if not (mode == op.PUSH).any():
        return None
    k = int(np.argmax(mode == op.PUSH))
    pose, ref = np.asarray(episode["pose"])[k], np.asarray(episode["reference"])[k]
    demo_end = np.asarray(demos)[:, -1].mean(axis=0)
    return {"time_s": float(np.asarray(episode["time"])[k]),
            "vehicle_vs_reference_m": float(np.linalg.norm(pose[:3] - ref[:3])),
            "tip_vs_reference_m": float(np.linalg.norm(pose[4:7] - ref[4:7])),
            "tip_vs_demonstrations_end_m": float(np.linalg.norm(pose[4:7] - demo_end[4:7]))}


def approach_tracking(episode: dict) -> dict:
    """RMSE [m] of the robot's pose against the DMP's reference during the approach (vehicle x, y, z and tip x, y,
    z; the reference is in the estimated valve frame, the pose in the true one)."""
    mode = np.asarray(episode["mode"])
    pose, ref = np.asarray(episode["pose"]), np.asarray(episode["reference"])
    a = mode == op.APPROACH
    if not a.any():
        return {"vehicle": None, "tip": None}
    err = pose[a] - ref[a]
    return {"vehicle": float(np.sqrt((err[:, :3] ** 2).sum(axis=1).mean())),
            "tip": float(np.sqrt((err[:, 4:7] ** 2).sum(axis=1).mean()))}


if __name__ == "__main__":
    sys.exit(cli(main))
