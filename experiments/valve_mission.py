"""Randomised complete valve-turning missions and their ablations (issue 12; Kormushev et al., "Robot
Learning for Persistent Autonomy" §2-3, Carrera et al. 2014, Ahmadzadeh et al. 2013).

N trials of :func:`vjax.mission.mission.missions` (every trial's conditions drawn by
:func:`vjax.mission.mission.sample_conditions` from its key: panel pose uncertainty, panel oscillation
amplitude / frequency / phase, ocean current, camera drop-outs, valve friction, blocked valves), each
condition in ONE vmapped, jitted call on the same trial keys and conditions:

* ``main``: the full stack (RFDM-2/3 untuned, EKF, hybrid force/motion push, healthy thrusters);
* ``no_rfdm`` (plain DMP, decision 1), ``no_ekf`` (raw camera), ``no_force_control`` (position push);
* ``broken_thruster`` (the right surge thruster's health 0, allocation unaware of it) and
  ``broken_thruster_recovery`` (the health-aware re-allocation, ``MissionConfig.recovery``). The thruster
  is broken through the conditions' ``health`` (not ``MissionConfig.broken_thruster``, a static field):
  ``broken_thruster`` runs the main program;
* ``beyond``: the main program with the current and oscillation ranges doubled (the same draws scaled),
  for the degradation curve beyond the nominal ranges;
* ``episode``: a few trials re-run with ``record=True`` for the episode figure (in a run of at most
  ``RECORD_MAX`` trials the main run itself is recorded and no extra program is compiled).

Writes under ``--out``: ``summary.json`` (``trials``, ``success_rate`` with its 95 % Wilson interval,
``failure_causes``, ``ablations``, the table vs the 2014 paper's 80 %, ``wall_s``, ``compile_s``),
``trials.csv`` (every trial's conditions and outcome per condition), ``fig_success_vs_disturbance.png``
and ``fig_episode.png``. Every condition is a resumable part; ``--budget-s`` stops starting new ones, and
the same command run again finishes the rest.

    python -m experiments.valve_mission --quick
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import (Parts, Progress, base_parser, cli, format_table, parse_args,
                                positive_float, positive_int)
from vjax import validation
from vjax.fuzzy import rfdm
from vjax.io import save_figure, write_csv, write_json
from vjax.mission import layer1
from vjax.mission import mission as M
from vjax.mission import operational as op

QUICK_TIME = ("4 trials, only the conditions of the main program (main, broken_thruster, beyond: one "
              "compilation, about 100 CPU s); --only adds the other ablations (one compilation each)")
PAPER_SUCCESS = 0.80  # Carrera et al. 2014 / Kormushev et al. §3: 80 % of the valve turns in the real tank (4 valves)
GOAL = 0.90  # issue 12: at least 90 % under the paper's conditions
BROKEN_THRUSTER = 1  # the right (starboard) surge thruster, as experiments/fault_recovery.py
SHARED = ("main", "broken_thruster", "beyond")  # the conditions run by the main program (quick mode's default)
RECORD_MAX = 64  # runs of at most this many trials record the main run's traces (~0.5 MB per trial)
EPISODES = 4  # trials re-run with record=True for the episode figure
BEYOND = 2.0  # the "beyond" condition's current / oscillation ranges, times the nominal maxima
CONDITIONS = {  # name -> (MissionConfig overrides, thruster broken, what it removes)
    "main": ({}, False, "the full stack"),
    "no_rfdm": ({"use_rfdm": False}, False, "RFDM-2/3 (plain DMP, decision 1, no abort)"),
    "no_ekf": ({"use_ekf": False}, False, "the EKF (raw camera position and finite-difference velocity)"),
    "no_force_control": ({"use_force_control": False}, False, "hybrid force/motion (position push into the handle)"),
    "broken_thruster": ({}, True, "a thruster (right surge broken, allocation unaware)"),
    "broken_thruster_recovery": ({"recovery": True}, True, "a thruster, with the health-aware re-allocation"),
    "beyond": ({}, False, f"nothing: current and oscillation ranges x{BEYOND:g} (degradation curve)"),
}
ABLATIONS = ("no_rfdm", "no_ekf", "no_force_control", "broken_thruster", "broken_thruster_recovery")


# ------------------------------------------------------------------------------------------ statistics


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % for the default ``z``); (nan, nan) for 0 trials."""
    if trials <= 0:
        return float("nan"), float("nan")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def rate(success) -> dict:
    """``{success_rate, interval, n}`` of a boolean array (rate nan for none)."""
    success = np.asarray(success, bool)
    n, k = int(success.size), int(success.sum())
    return {"success_rate": k / n if n else float("nan"), "interval": list(wilson_interval(k, n)), "n": n}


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


def skill_and_rfdms():
    """The recorded 8-DoF skill and the untuned RFDM-2 / RFDM-3 (what the mission tests use)."""
    model, _, _ = layer1.recorded_skill()
    return model, rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()


def compile_missions(keys, config: M.MissionConfig, model, rfdm2, rfdm3, conditions, options=None):
    """``(run, compile_s)``: the vmapped mission program of ``config`` for these shapes compiled ahead of
    time (``options``: XLA compiler options), and a ``run()`` that calls it on these inputs.

    Uses the program :func:`vjax.mission.mission.missions` runs (its static / numeric config split), so
    configs that differ only in numbers share one compilation, in this process and in JAX's persistent
    cache."""
    start = time.perf_counter()
    lowered, call = M.lower_missions(keys, config, model, rfdm2, rfdm3, conditions)
    compiled = lowered.compile(options)
    compile_s = time.perf_counter() - start

    def run():
        return jax.block_until_ready(call(compiled))

    return run, compile_s


OUTCOME_FIELDS = ("success", "cause", "valves_turned", "valves_blocked", "blocked_correct", "time_s", "retries")
TRACE_FIELDS = ("time", "mode", "decision", "p_true", "p_hat", "received", "normal_force", "force", "gamma",
                "valve_angle", "phase", "pose", "movement")


def outcome_record(out: M.Outcome, compile_s: float, run_s: float) -> dict:
    record = {f: np.asarray(getattr(out, f)).tolist() for f in OUTCOME_FIELDS}
    record.update(compile_s=compile_s, run_s=run_s)
    return record


def episode_records(trace: dict, indices) -> list:
    """The recorded fields (``TRACE_FIELDS``) of trials ``indices``, cut at the mission's end (DONE)."""
    episodes = []
    for i in indices:
        mode = np.asarray(trace["mode"][i])
        end = int(np.argmax(mode == op.DONE)) + 1 if (mode == op.DONE).any() else mode.size
        episodes.append({"trial": int(i), **{f: np.asarray(trace[f][i][:end]).tolist() for f in TRACE_FIELDS}})
    return episodes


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
    summary = {**rate(success), "failure_causes": cause_counts(cause)}
    summary["free_valves"] = rate(success[free])
    summary["correct_outcome"] = rate(success | blocked_ok)
    summary["time_s_median_success"] = float(np.median(np.asarray(record["time_s"])[success])) if success.any() else None
    summary.update(compile_s=record["compile_s"], run_s=record["run_s"],
                   removed=CONDITIONS[name][2])
    return summary


def paper_table(main: dict) -> tuple[str, dict]:
    free = main["free_valves"]
    lo, hi = free["interval"]
    verdict = ("met" if lo >= GOAL else "met by the point estimate, not by the 95 % interval's lower bound"
               if free["success_rate"] >= GOAL else "MISSED")
    rows = [["Carrera et al. 2014 (real tank, 4 valves)", f"{PAPER_SUCCESS:.0%}", "-", "-"],
            ["vjax, trials with every mission valve free", f"{free['success_rate']:.1%}", f"[{lo:.1%}, {hi:.1%}]",
             free["n"]],
            ["vjax, all trials (a blocked valve = not turned)", f"{main['success_rate']:.1%}",
             f"[{main['interval'][0]:.1%}, {main['interval'][1]:.1%}]", main["n"]],
            ["vjax, correct outcome (turned, or blocked and reported)", f"{main['correct_outcome']['success_rate']:.1%}",
             "[{:.1%}, {:.1%}]".format(*main["correct_outcome"]["interval"]), main["correct_outcome"]["n"]]]
    text = format_table(["", "success", "95 % Wilson", "trials"], rows)
    return text, {"paper_success_rate": PAPER_SUCCESS, "goal": GOAL, "measured": free["success_rate"],
                  "interval": [lo, hi], "verdict": verdict, "rows": rows,
                  "basis": "trials whose mission valves are all free (a locked valve cannot be turned); "
                           "vjax's disturbances are randomised up to the documented maxima"}


def binned_rates(values, success, edges) -> list:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        mask = (values >= lo) & (values < hi) if hi != edges[-1] else (values >= lo) & (values <= hi)
        r = rate(success[mask])
        out.append({"lo": float(lo), "hi": float(hi), **r})
    return out


def degradation_curves(config, conditions_by_name: dict, records: dict, free_by_name: dict, bins: int) -> dict:
    """Success rate (free-valve trials) binned by current speed and by oscillation amplitude, over the main run
    and (where run) the ``beyond`` run together."""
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


def plot_curves(out, curves: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, xlabel in ((axes[0], "current_mps", "ocean current speed [m/s]"),
                            (axes[1], "oscillation_m", "panel oscillation amplitude [m]")):
        bins = curves[key]["bins"]
        x = np.array([(b["lo"] + b["hi"]) / 2 for b in bins])
        y = np.array([b["success_rate"] for b in bins])
        lo = np.array([b["interval"][0] for b in bins])
        hi = np.array([b["interval"][1] for b in bins])
        ax.errorbar(x, y, yerr=[np.nan_to_num(y - lo), np.nan_to_num(hi - y)], marker="o", capsize=3,
                    label="vjax (free-valve trials, 95 % Wilson)")
        for b, xi in zip(bins, x):
            ax.annotate(f"n={b['n']}", (xi, 0.02), ha="center", fontsize=7)
        ax.axhline(PAPER_SUCCESS, color="tab:red", ls="--", lw=1, label="2014 paper, real tank: 80 %")
        ax.axhline(GOAL, color="k", ls=":", lw=1, label="goal 90 %")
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


def plot_episode(out, episode: dict, config: M.MissionConfig, outcome: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


# ------------------------------------------------------------------------------------------------ main


def main(argv=None):
    parser = base_parser(__doc__, "results/valve_mission", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--trials", type=positive_int, default=None, help="randomised trials (default 1000, quick 16)")
    parser.add_argument("--valves", type=int, nargs="+", default=[1], choices=range(4),
                        help="the valves of each mission, in order")
    parser.add_argument("--horizon-s", type=positive_float, default=None, help="mission horizon (default 90 s per valve)")
    parser.add_argument("--bins", type=positive_int, default=5, help="bins of each degradation curve")
    parser.add_argument("--only", nargs="+", default=None, choices=tuple(CONDITIONS) + ("episode",),
                        help="run only these conditions (the others are reported from stored parts if any)")
    parser.add_argument("--budget-s", type=positive_float, default=None,
                        help="start no new condition when the seconds spent plus the dearest condition computed so far "
                             "(compile + run) exceed this (rerun the same command to finish the rest)")
    args = parse_args(parser, argv)
    progress = Progress("valve_mission")
    parts = Parts(args, __file__, progress, ignore=("budget_s",))
    options = None  # XLA's defaults: level 0 (compiler_options) saves ~15 % of the compile, doubles the run
    trials = args.trials or (4 if args.quick else 1000)
    config = mission_config(tuple(args.valves), args.horizon_s)
    selected = args.only or (SHARED if args.quick else tuple(CONDITIONS) + ("episode",))
    record_main = trials <= RECORD_MAX
    model, rfdm2, rfdm3 = skill_and_rfdms()
    keys, base = trial_inputs(args.seed, trials, config)
    beyond_config = dataclasses.replace(config, current_max_mps=config.current_max_mps * BEYOND,
                                        oscillation_max_m=config.oscillation_max_m * BEYOND)
    conditions = {name: break_thruster(base) if broken else base for name, (_, broken, _) in CONDITIONS.items()}
    conditions["beyond"] = trial_inputs(args.seed, trials, beyond_config)[1]
    locked = np.asarray(base.locked)[:, list(config.valves)]
    free = locked.sum(axis=1) == 0
    start, notes, records = time.perf_counter(), [], {}
    traces = {}
    progress(f"{trials} trials, valves {config.valves}, horizon {config.horizon_s:g} s "
             f"({config.num_steps} control steps of {config.dt:g} s); {int((~free).sum())} trials with a blocked valve; "
             f"device {jax.devices()[0].device_kind}")

    def compute(name, overrides, record=False, indices=None):
        cfg = dataclasses.replace(config, **overrides, record=record)
        k, c = keys, conditions[name if name in CONDITIONS else "main"]
        if indices is not None:
            k, c = k[np.asarray(indices)], jax.tree.map(lambda a: a[np.asarray(indices)], c)
        progress(f"{name}: compiling ({len(k)} trials)")
        run, compile_s = compile_missions(k, cfg, model, rfdm2, rfdm3, c, options)
        progress(f"{name}: compiled in {compile_s:.1f} s, running")
        t0 = time.perf_counter()
        out = run()
        run_s = time.perf_counter() - t0
        result = outcome_record(out, compile_s, run_s)
        costs.append(compile_s + run_s)
        success = np.asarray(out.success)
        progress(f"{name}: {success.mean():.1%} success in {run_s:.1f} s; causes {cause_counts(out.cause)}")
        if record:
            result["episodes"] = episode_records(out.trace, indices if indices is not None else pick_episodes(result))
        return result

    costs = []  # [s] compile + run of each condition computed in this call

    def over_budget(name):
        """--budget-s: no new condition when the time spent plus the dearest condition so far exceeds it."""
        if args.budget_s is None:
            return False
        return time.perf_counter() - start + (max(costs) if costs else 0.0) > args.budget_s

    order = ["main", "broken_thruster", *[a for a in ABLATIONS if a != "broken_thruster"], "beyond"]
    skipped = []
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
        recorded = record_main and name in ("main", "broken_thruster", "beyond")  # one program
        records[name] = parts.get(name, lambda: compute(name, overrides, record=recorded), trials=trials,
                                  valves=config.valves, horizon_s=config.horizon_s, record=recorded,
                                  overrides=repr(overrides), broken=broken, xla=options,
                                  device=jax.devices()[0].device_kind)
    if "main" in records:
        if "episodes" in records["main"]:
            traces = records["main"]["episodes"]
        elif ("episode" in selected or parts.path("episode").exists()) and not (
                over_budget("episode") and not parts.path("episode").exists()):
            picks = pick_episodes(records["main"])
            ep = parts.get("episode", lambda: compute("episode", {}, record=True, indices=picks), trials=trials,
                           valves=config.valves, horizon_s=config.horizon_s, picks=picks, xla=options,
                           device=jax.devices()[0].device_kind)
            traces = ep["episodes"]
        else:
            skipped.append("episode")
    wall = time.perf_counter() - start

    summary = {"trials": trials, "seed": args.seed, "valves": list(config.valves), "horizon_s": config.horizon_s,
               "device": jax.devices()[0].device_kind, "wall_s": wall,
               "randomisation": {k: getattr(config, k) for k in ("start_std_m", "start_yaw_std", "oscillation_max_m",
                                                                   "oscillation_hz", "current_max_mps", "dropout_max",
                                                                   "friction_range_nm", "blocked_probability")},
               "trials_with_blocked_valve": int((~free).sum()), "rfdm": "untuned RFDM-2 / RFDM-3 (vjax.fuzzy.rfdm)",
               "broken_thruster": BROKEN_THRUSTER}
    free_by_name = {"main": free, "beyond": free}
    per = {name: summarise(name, rec, free) for name, rec in records.items()}
    if "main" in per:
        m = per["main"]
        summary.update(success_rate=m["success_rate"], interval=m["interval"], failure_causes=m["failure_causes"],
                       success_rate_free_valves=m["free_valves"], correct_outcome=m["correct_outcome"],
                       compile_s=m["compile_s"], run_s=m["run_s"])
        table, verdict = paper_table(m)
        summary["paper_comparison"] = verdict
        print("\nvs the paper (goal >= 90 %):\n" + table + f"\nverdict: {verdict['verdict']}\n")
    summary["ablations"] = {name: {k: per[name][k] for k in ("success_rate", "interval", "failure_causes",
                                                               "free_valves", "correct_outcome", "compile_s",
                                                               "run_s", "removed")}
                            for name in ABLATIONS if name in per}
    if "main" in per and summary["ablations"]:
        rows = [[name, per[name]["success_rate"], per[name]["free_valves"]["success_rate"],
                 "[{:.3f}, {:.3f}]".format(*per[name]["interval"]),
                 ", ".join(f"{k} {v}" for k, v in per[name]["failure_causes"].items())]
                for name in ("main", *ABLATIONS) if name in per]
        print(format_table(["condition", "success", "free valves", "95 % Wilson", "causes"], rows, "{:.3f}"))
    if "beyond" in per:
        summary["beyond"] = {k: per["beyond"][k] for k in ("success_rate", "interval", "failure_causes", "free_valves")}
    compile_total = sum(r["compile_s"] for r in records.values())
    summary["compile_s_total"] = compile_total
    skipped += [n for n in (*order, "episode") if n not in records and n not in skipped
                and not (n == "episode" and traces)]
    if skipped:
        notes.append("Not run in this call (--budget-s, --only, or quick mode's one-program default): "
                     + ", ".join(skipped) + "; run the same command again (with --only NAME ...) to compute them.")
    notes.append("A thruster is broken through the trial conditions' health (MissionConfig.broken_thruster is a "
                 "static field): broken_thruster runs the main program; each other ablation is its own program "
                 "(use_rfdm / use_ekf / use_force_control / recovery are static), compiled once.")
    notes.append("success_rate counts a trial with a blocked mission valve as not turned (cause blocked_valve "
                 "when reported); the paper comparison uses the trials with every mission valve free.")
    if config.valves != (0, 1, 2, 3):
        notes.append(f"Each trial is a mission over valves {list(config.valves)} (the paper's tank run: 4 valves).")
    out = args.out
    if "main" in records:
        curves = degradation_curves(config, conditions, records, free_by_name, args.bins)
        summary["degradation"] = curves
        plot_curves(out, curves)
        if "beyond" not in records:
            notes.append("The degradation curve covers only the nominal ranges (the beyond run is missing).")
        header = ["condition", "trial", "success", "cause", "valves_turned", "time_s", "retries", "current_mps",
                  "oscillation_m", "oscillation_hz", "dropout", "blocked"]
        rows = []
        for name, rec in records.items():
            c = conditions[name]
            speed = np.linalg.norm(np.asarray(c.current_ned), axis=1)
            for i in range(trials):
                rows.append([name, i, int(rec["success"][i]), M.CAUSES[int(rec["cause"][i])], rec["valves_turned"][i],
                             round(float(rec["time_s"][i]), 3), rec["retries"][i], round(float(speed[i]), 4),
                             round(float(c.oscillation_m[i]), 4), round(float(c.oscillation_hz[i]), 4),
                             round(float(c.dropout[i]), 4), int(locked[i].sum())])
        write_csv(out / "trials.csv", header, rows)
    if traces:
        ep = traces[0]
        rec = records["main"]
        outcome = M.CAUSES[int(rec["cause"][ep["trial"]])].replace("none", "success")
        plot_episode(out, ep, config, outcome)
        summary["episode"] = {"trials": [e["trial"] for e in traces], "plotted": ep["trial"], "outcome": outcome,
                              "source": "main run (recorded)" if record_main else "re-run with record=True"}
        retract_resume = any(np.any((np.asarray(e["decision"]) < 0) & (np.asarray(e["mode"]) == op.APPROACH))
                             for e in traces)
        notes.append("Episode figure: the first recorded trial (a success where there is one). RFDM retract-and-resume "
                     "during the approach (r < 0 in APPROACH) " + ("occurs" if retract_resume else "does not occur")
                     + " in the recorded episodes.")
    notes.append("Not produced here (the mission core gives no such output or it belongs to other scripts): the "
                 "8-DoF reproduction vs the demonstrations, the EKF-vs-camera figure beyond the episode panel, a "
                 "rendered episode, the persistent-autonomy multi-valve run.")
    summary["notes"] = notes
    write_json(out / "summary.json", summary)
    progress(f"wrote {out / 'summary.json'} (wall {wall:.1f} s, compile {compile_total:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(cli(main))
