"""Layer 3 run by the experiment itself: the mission's RFDM-2 / RFDM-3 tuned by apprenticeship in the MJX
mission world while the panel oscillates, and the tuned systems evaluated in missions (issue 12;
Ahmadzadeh et al. 2013 §VI, Kormushev et al., "Robot Learning for Persistent Autonomy" §3.7).

1. ``supervised``: N missions with ``MissionConfig(tutor=True, record=True)``: the tutor's command
   (:func:`vjax.tutor.human_policy_2` / ``_3`` on the robot's perceived inputs, the latter with the
   mission's force threshold ``MissionConfig.tutor_gamma_threshold``: an expert who knows the force of a
   free turn and of a blocked valve, :func:`vjax.tutor.expert_force_threshold`) is the decision; the
   conditions are :func:`vjax.mission.mission.sample_conditions`' (panel oscillation amplitude, frequency
   and phase -- the 2013 disturbance --, start pose, current, drop-outs, friction, blocked valves).
2. ``tune``: :func:`vjax.mission.layer3.tune_in_mission` on their traces (Adam on eq. 4 from the untuned
   systems); the tuned parameters are written to ``rfdm_tuned.json`` (read back, validated, by
   :func:`vjax.mission.layer3.load_tuned_rfdms`).
3. ``tutor_heldout``: the same supervised program on N held-out trial keys (the tutor's own success rate,
   and recorded inputs never used for fitting); ``untuned`` / ``tuned``: missions with the untuned and the
   tuned RFDMs deciding, on the same held-out keys and conditions (one program: the RFDMs are traced inputs).

Reported: each decider's success rate with its 95 % Wilson interval (all trials and the trials whose
valve is free), failure causes, and the RMSE of each RFDM to the tutor's commands (a) on the fitting
samples, (b) on the held-out supervised traces (the same recorded inputs for both RFDMs), (c) on the
inputs each RFDM met in its own missions (labelled by the tutor, the DAgger view). Two mission programs
are compiled (supervised; RFDM-decided). Files under ``--out``: ``summary.json``, ``rfdm_tuned.json``,
``trials.csv``, ``fig_rfdm_surfaces.png`` (tuned vs untuned vs the tutor), ``fig_decision_traces.png``
(decisions vs the tutor's commands and the fit's convergence). Every step is a resumable part.
``--install`` also stores the tuned pair as the package's :data:`vjax.mission.layer3.TUNED_FILE`, the RFDMs
the missions decide with by default (``experiments/valve_mission.py``; its ``untuned_rfdm`` ablation runs the
untuned pair). The supervised missions and the fit always start from the untuned RFDMs, so this experiment's
results do not depend on the installed file (its parts leave it out of their code fingerprint).

    python -m experiments.mission_tuning --quick
    python -m experiments.mission_tuning --install    # 64 + 64 trials x 90 s, 3000 Adam steps (~10 min, 2 CPU cores)
"""

from __future__ import annotations

import dataclasses
import sys
import time

import jax
import numpy as np

from experiments.common import (Parts, Progress, base_parser, cli, format_table, parse_args, positive_float, positive_int,
                                success_rate)
from experiments.valve_mission import cause_counts
from vjax.apprenticeship import comparison_grid, surface_rmse
from vjax.fuzzy import rfdm
from vjax.fuzzy.tsk import TSKParams, make_params, tsk_output
from vjax.io import save_figure, write_csv, write_json
from vjax.mission import layer1, layer3
from vjax.mission import mission as M
from vjax.mission import operational as op
from vjax.mission import plant
from vjax.tutor import FORCE_THRESHOLD, abort_gamma, turn_gammas

QUICK_TIME = ("4 + 4 trials x 60 s, 1000 Adam steps: one mission compilation (the tutor switch is traced); "
              "measured 2 min 58 s wall on 2 shared CPU cores (/usr/bin/time; 108 s of it the compilation)")
PAPER_SUCCESS = 0.80  # Carrera et al. 2014: 80 % of the tank's valve turns
TRACE_FIELDS = ("time", "mode", "decision", "inputs2", "inputs3", "near", "active")
HELDOUT_STREAM = 1  # fold_in tag of the held-out trial keys (the fitting keys use the seed's own stream)


def trial_inputs(seed: int, trials: int, config: M.MissionConfig, stream: int = 0):
    """``(keys (N, 2), conditions)`` of one key stream (0: fitting, ``HELDOUT_STREAM``: held-out)."""
    base = jax.random.PRNGKey(seed)
    keys = jax.random.split(base if stream == 0 else jax.random.fold_in(base, stream), trials)
    conditions = jax.jit(jax.vmap(lambda k: M.sample_conditions(jax.random.split(k)[0], config)))(keys)
    return keys, conditions


def compact_trace(trace: dict) -> dict:
    """The fields of ``TRACE_FIELDS`` as nested lists (rounded to 1e-5: the JSON of a part stays small)."""
    out = {}
    for f in TRACE_FIELDS:
        a = np.asarray(trace[f])
        out[f] = a.astype(int).tolist() if a.dtype == bool or np.issubdtype(a.dtype, np.integer) else np.round(
            a.astype(float), 5).tolist()
    return out


def as_trace(record: dict) -> dict:
    """A stored compact trace back as arrays (bool masks)."""
    t = {f: np.asarray(record["trace"][f]) for f in TRACE_FIELDS}
    t["near"], t["active"] = t["near"].astype(bool), t["active"].astype(bool)
    t["inputs2"], t["inputs3"] = t["inputs2"].astype(np.float32), t["inputs3"].astype(np.float32)
    return t


def params_from_record(record: dict, rules) -> TSKParams:
    return make_params(record["centres"], record["widths"], record["outputs"], rules)


def params_record(p: TSKParams) -> dict:
    return {"centres": [np.asarray(c).tolist() for c in p.centres], "widths": [np.asarray(s).tolist() for s in p.widths],
            "outputs": np.asarray(p.outputs).tolist()}


def label_check(trace: dict, force_threshold: float) -> float:
    """max |recorded decision - the tutor's label| over the active steps of a supervised trace (0 up to
    rounding when the recorded decision is the tutor's command, i.e. when ``force_threshold`` is the one the
    supervised missions ran with)."""
    s = layer3.mission_samples(trace, force_threshold)
    y = np.where(np.asarray(s["w2"]) > 0, np.asarray(s["y2"]), np.asarray(s["y3"]))
    active = np.asarray(trace["active"]).reshape(-1)
    d = np.asarray(trace["decision"]).reshape(-1)
    return float(np.max(np.abs(d - y)[active])) if active.any() else float("nan")


def tutor_in_contact(trace: dict, abort_threshold: float) -> dict:
    """In supervised traces: the median gamma over the TURN steps and the fraction of the contact (PUSH / TURN)
    steps on which the tutor's command is below the mission's abort threshold."""
    mode, decision = np.asarray(trace["mode"]), np.asarray(trace["decision"])
    active = np.asarray(trace["active"], bool)
    turn = (mode == op.TURN) & active
    contact = ((mode == op.PUSH) | (mode == op.TURN)) & active
    gamma = np.asarray(trace["inputs3"])[..., 2]
    return {"gamma_turn_median": float(np.median(gamma[turn])) if turn.any() else None,
            "below_abort_fraction": float(np.mean(decision[contact] < abort_threshold)) if contact.any() else None,
            "contact_steps": int(contact.sum())}


def _num(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


# ------------------------------------------------------------------------------------------------ figures


def plot_surfaces(out, untuned, tuned, samples: dict, force_threshold: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 41
    axis = np.linspace(0, 1, n)
    g2 = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)  # (movement, delay)
    fig, axes = plt.subplots(3, 3, figsize=(13, 11), constrained_layout=True)
    panels = [("RFDM-2", g2, lambda x: layer3.tutor_targets(x, np.zeros((len(x), 3)), force_threshold)[0],
               rfdm.RFDM2_RULES, 0, ("relative movement", "sensor delay"), (0, 1), samples["x2"])]
    for gamma in (0.1, 0.6):
        g3 = np.stack([*np.meshgrid(axis, axis, indexing="ij"), np.full((n, n), gamma)], -1).reshape(-1, 3)
        near = samples["x3"][np.abs(samples["x3"][:, 2] - gamma) < 0.15]
        panels.append((f"RFDM-3, gamma = {gamma:g}", g3,
                       lambda x: layer3.tutor_targets(np.zeros((len(x), 2)), x, force_threshold)[1], rfdm.RFDM3_RULES, 1,
                       ("distance", "relative movement"), (0, 1), near))
    for row, (title, grid, tutor, rules, which, labels, cols, pts) in enumerate(panels):
        surfaces = [("untuned", np.asarray(tsk_output(untuned[which], rules, grid))),
                    ("tuned in the mission", np.asarray(tsk_output(tuned[which], rules, grid))),
                    ("tutor (human_policy)", np.asarray(tutor(grid)))]
        for col, (name, z) in enumerate(surfaces):
            ax = axes[row, col]
            im = ax.imshow(z.reshape(n, n).T, origin="lower", extent=(0, 1, 0, 1), vmin=-1, vmax=1, cmap="RdBu",
                           aspect="auto")
            if len(pts):
                sub = pts[:: max(1, len(pts) // 1500)]
                ax.plot(sub[:, cols[0]], sub[:, cols[1]], ".", ms=1.5, color="k", alpha=0.4,
                        label="fitting samples" if col == 0 else None)
            ax.set_title(f"{title}: {name}", fontsize=9)
            ax.set_xlabel(labels[0])
            ax.set_ylabel(labels[1])
            if col == 0 and len(pts):
                ax.legend(fontsize=7, loc="upper right")
        fig.colorbar(im, ax=axes[row].tolist(), shrink=0.8, label="decision r (+1 advance, -1 retract)")
    fig.suptitle("Layer 3 in the mission: RFDM surfaces untuned / tuned on the supervised missions / the tutor\n"
                 "(dots: the fitting samples; RFDM-3 sees distances < near_m / distance_scale only)", fontsize=10)
    save_figure(fig, out / "fig_rfdm_surfaces.png", dpi=80)
    plt.close(fig)


def plot_traces(out, heldout: dict, trial: int, untuned, tuned, own: dict, info: dict, force_threshold: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(11, 10))
    ax = axes[0]
    t = {k: v[trial] for k, v in heldout.items()}
    end = int(np.argmax(t["mode"] == op.DONE)) if (t["mode"] == op.DONE).any() else t["mode"].size
    time_s = t["time"][:end]

    def rfdm_out(pair):
        r2 = np.asarray(tsk_output(pair[0], rfdm.RFDM2_RULES, t["inputs2"][:end]))
        r3 = np.asarray(tsk_output(pair[1], rfdm.RFDM3_RULES, t["inputs3"][:end]))
        return np.where(t["near"][:end], r3, r2)

    active = t["active"][:end]
    ax.plot(time_s, np.where(active, t["decision"][:end], np.nan), "k", lw=2, label="tutor's command (recorded)")
    ax.plot(time_s, np.where(active, rfdm_out(untuned), np.nan), lw=1, label="untuned RFDM on the same inputs")
    ax.plot(time_s, np.where(active, rfdm_out(tuned), np.nan), lw=1, label="tuned RFDM on the same inputs")
    ax.fill_between(time_s, -1.05, 1.05, where=t["near"][:end], color="0.9", label="near / contact (RFDM-3)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("decision r")
    ax.set_title(f"held-out supervised mission {trial}: decisions on the recorded inputs (RETRACT steps omitted)",
                 fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    ax = axes[1]
    for name, record in own.items():
        tr = as_trace(record)
        k = min(trial, tr["time"].shape[0] - 1)
        m = tr["mode"][k]
        stop = int(np.argmax(m == op.DONE)) if (m == op.DONE).any() else m.size
        act = tr["active"][k][:stop]
        s2, s3 = layer3.tutor_targets(tr["inputs2"][k][:stop], tr["inputs3"][k][:stop], force_threshold)
        label = np.where(tr["near"][k][:stop], np.asarray(s3), np.asarray(s2))
        line, = ax.plot(tr["time"][k][:stop], np.where(act, tr["decision"][k][:stop], np.nan), lw=1,
                        label=f"{name} RFDM's decision in its own mission")
        ax.plot(tr["time"][k][:stop], np.where(act, label, np.nan), "--", lw=0.8, color=line.get_color(),
                label=f"tutor's label of those inputs ({name})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("decision r")
    ax.set_title(f"held-out trial {trial} decided by the RFDMs (same key and conditions)", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    ax = axes[2]
    for tag in ("2", "3"):
        h = np.asarray(info[f"history{tag}"])
        ax.semilogy(np.linspace(0, info["iterations"], len(h)), h, label=f"RFDM-{tag} ({info[f'samples{tag}']} samples)")
    ax.set_xlabel("Adam iteration")
    ax.set_ylabel("weighted mean objective (eq. 4)")
    ax.set_title("convergence of the fit", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "fig_decision_traces.png", dpi=80)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------ main


def main(argv=None):
    parser = base_parser(__doc__, "results/mission_tuning", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--trials", type=positive_int, default=None,
                        help="supervised (fitting) missions, and as many held-out evaluation missions (default 64, quick 4)")
    parser.add_argument("--horizon-s", type=positive_float, default=None, help="mission horizon (default 90 s, quick 60 s)")
    parser.add_argument("--valve", type=int, default=1, choices=range(4), help="the mission's valve")
    parser.add_argument("--iterations", type=positive_int, default=None, help="Adam steps per RFDM (default 3000, quick 1000)")
    parser.add_argument("--learning-rate", type=positive_float, default=0.05, help="Adam's initial step (cosine decay)")
    parser.add_argument("--install", action="store_true",
                        help=f"store the tuned RFDMs as {layer3.TUNED_FILE} (the missions' default deciders)")
    args = parse_args(parser, argv)
    progress = Progress("mission_tuning")
    # the installed pair is this experiment's output (every RFDM it runs is passed explicitly)
    parts = Parts(args, __file__, progress, ignore=("install",), exclude_files=(layer3.TUNED_FILE,))
    trials = args.trials or (4 if args.quick else 64)
    horizon = args.horizon_s or (60.0 if args.quick else 90.0)
    iterations = args.iterations or (1000 if args.quick else 3000)
    base = M.MissionConfig(valves=(args.valve,), horizon_s=horizon, record=True)
    supervised_cfg = dataclasses.replace(base, tutor=True)
    threshold = supervised_cfg.tutor_gamma_threshold  # the tutor's force threshold (derived in MissionConfig)
    model = layer1.recorded_skill()[0]
    untuned2, untuned3 = rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()  # layer 3 starts from the untuned systems
    fit_keys, fit_cond = trial_inputs(args.seed, trials, base)
    eval_keys, eval_cond = trial_inputs(args.seed, trials, base, HELDOUT_STREAM)
    device = jax.devices()[0].device_kind
    start = time.perf_counter()
    programs = {}  # static config -> its compiled program
    progress(f"{trials} supervised + {trials} held-out trials, valve {args.valve}, horizon {horizon:g} s "
             f"({base.num_steps} steps); device {device}")

    def run_missions(name, config, keys, conditions, r2, r3):
        """The missions of ``config`` on these keys and conditions with RFDMs ``r2``, ``r3``: one compilation
        per static config in this process (the RFDMs and the keys are arguments of the compiled program)."""
        t0 = time.perf_counter()
        if config not in programs:
            progress(f"{name}: compiling")
            lowered, _ = M.lower_missions(keys, config, model, r2, r3, conditions)
            programs[config] = lowered.compile()
        compiled = programs[config]
        run = lambda: jax.block_until_ready(M.call_compiled(compiled, keys, config, model, r2, r3, conditions))  # noqa: E731
        progress(f"{name}: running")
        t1 = time.perf_counter()
        out = run()
        run_s = time.perf_counter() - t1
        record = {f: np.asarray(getattr(out, f)).tolist() for f in M.OUTCOME_FIELDS}
        record.update(trace=compact_trace(out.trace), compile_s=t1 - t0, run_s=run_s)
        progress(f"{name}: {np.mean(record['success']):.0%} success, causes {cause_counts(out.cause)} "
                 f"(compile {t1 - t0:.1f} s, run {run_s:.1f} s)")
        return record

    settings = dict(trials=trials, horizon_s=horizon, valve=args.valve, device=device, tutor_gamma_threshold=threshold)
    sup = parts.get("supervised", lambda: run_missions("supervised", supervised_cfg, fit_keys, fit_cond,
                                                       untuned2, untuned3), **settings)
    traces = as_trace(sup)

    def tune():
        t0 = time.perf_counter()
        r2, r3, info = layer3.tune_in_mission(traces, iterations, args.learning_rate, force_threshold=threshold)
        return {"rfdm2": params_record(r2), "rfdm3": params_record(r3), "info": info, "tune_s": time.perf_counter() - t0}

    tuned_rec = parts.get("tune", tune, iterations=iterations, learning_rate=args.learning_rate, **settings)
    tuned = (params_from_record(tuned_rec["rfdm2"], rfdm.RFDM2_RULES), params_from_record(tuned_rec["rfdm3"], rfdm.RFDM3_RULES))
    untuned = (untuned2, untuned3)
    info = dict(tuned_rec["info"], iterations=iterations, learning_rate=args.learning_rate)
    progress(f"tuned: RMSE on the fitting samples RFDM-2 {info['untuned_rmse2']:.3f} -> {info['rmse2']:.3f} "
             f"({info['samples2']} samples), RFDM-3 {info['untuned_rmse3']:.3f} -> {info['rmse3']:.3f} "
             f"({info['samples3']} samples)")
    out = args.out
    file_info = {"source": "experiments/mission_tuning.py", "seed": args.seed, "trials": trials, "horizon_s": horizon,
                 "valve": args.valve, "iterations": iterations, "learning_rate": args.learning_rate,
                 **{k: v for k, v in info.items() if not k.startswith("history")}}
    layer3.save_tuned_rfdms(out / "rfdm_tuned.json", *tuned, info=file_info)
    reloaded = layer3.load_tuned_rfdms(out / "rfdm_tuned.json")  # the file is what valve_mission will read
    heldout = parts.get("tutor_heldout", lambda: run_missions("tutor_heldout", supervised_cfg, eval_keys, eval_cond,
                                                              untuned2, untuned3), **settings)
    records = {"tutor": heldout}
    records["untuned"] = parts.get("untuned", lambda: run_missions("untuned", base, eval_keys, eval_cond, *untuned),
                                   **settings)
    records["tuned"] = parts.get("tuned", lambda: run_missions("tuned", base, eval_keys, eval_cond, *reloaded),
                                 file=str(out / "rfdm_tuned.json"), tuned=tuned_rec["rfdm2"]["outputs"], **settings)
    wall = time.perf_counter() - start

    # ---- report
    locked = np.asarray(eval_cond.locked)[:, args.valve] > 0.5
    held_trace = as_trace(heldout)
    rmse = {}
    for name, pair in (("untuned", untuned), ("tuned", reloaded)):
        fit2, fit3 = layer3.decision_rmse(*pair, traces, threshold)
        held2, held3 = layer3.decision_rmse(*pair, held_trace, threshold)
        own2, own3 = layer3.decision_rmse(*pair, as_trace(records[name]), threshold)
        rmse[name] = {"fitting_samples": {"rfdm2": fit2, "rfdm3": fit3},
                      "heldout_supervised": {"rfdm2": held2, "rfdm3": held3},
                      "own_missions": {"rfdm2": own2, "rfdm3": own3}}
    surf = {"rfdm2": float(surface_rmse(untuned[0], tuned[0], rfdm.RFDM2_RULES, comparison_grid(rfdm.RFDM2_RULES))),
            "rfdm3": float(surface_rmse(untuned[1], tuned[1], rfdm.RFDM3_RULES, comparison_grid(rfdm.RFDM3_RULES)))}
    deciders = {}
    for name, rec in records.items():
        success = np.asarray(rec["success"], bool)
        deciders[name] = {**success_rate(success), "free_valve": success_rate(success[~locked]),
                          "failure_causes": cause_counts(rec["cause"]),
                          "blocked_reported": int(np.sum(rec["valves_blocked"])),
                          "blocked_correct": bool(np.all(rec["blocked_correct"])),
                          "retries": int(np.sum(rec["retries"])),
                          "time_s_median_success": float(np.median(np.asarray(rec["time_s"])[success])) if success.any() else None,
                          "compile_s": rec["compile_s"], "run_s": rec["run_s"]}
    rows = [["Carrera et al. 2014 (real tank)", f"{PAPER_SUCCESS:.0%}", "-", "-", "-", "-"]]
    for name in ("tutor", "untuned", "tuned"):
        d = deciders[name]
        r = rmse.get(name, {}).get("heldout_supervised", {})
        rows.append([f"vjax, {name} decides", f"{d['success_rate']:.0%}", "[{:.0%}, {:.0%}]".format(*d["interval"]),
                     f"{d['free_valve']['success_rate']:.0%} (n={d['free_valve']['n']})",
                     f"{r['rfdm2']:.3f}" if r else "0 (reference)", f"{r['rfdm3']:.3f}" if r else "0 (reference)"])
    table = format_table(["", "success", "95 % Wilson", "free valve", "RMSE-2 held-out", "RMSE-3 held-out"], rows)
    print("\nLayer 3 in the mission (held-out trials; RMSE to the tutor's commands on the held-out supervised inputs):\n"
          + table + "\n")
    notes = [
        "The tutor is vjax.tutor.human_policy_2/3 acting at once and without noise (no reaction delay, no motor "
        "noise), so the fit needs no reaction alignment; its labels equal the recorded supervised decisions "
        f"(max |difference| {label_check(traces, threshold):.2e} over the active steps).",
        "Samples: RFDM-2 = active & not near, RFDM-3 = active & near (near: within near_m of the valve or in "
        "contact); RETRACT steps (decision fixed at -1) and steps after the mission's end are excluded.",
        "The RFDMs are traced inputs of the mission program: untuned and tuned run the same compiled program "
        "on the same held-out keys and conditions, and so do the supervised missions (tutor=True: a traced switch).",
        "The 2013 paper tuned RFDM-2 to a human tutor on a real arm and reported surface RMSEs; there is no "
        "paper number for mission success after tuning. The tank's 80 % (2014) was with hand-set decisions.",
    ]
    contact = tutor_in_contact(traces, base.abort_threshold)
    in_contact = {name: tutor_in_contact(as_trace(rec), base.abort_threshold) for name, rec in records.items()}
    damping = float(np.asarray(plant.make_world(base.timestep, base.substeps).default_params().valve_damping_nms)[args.valve])
    free, blocked = turn_gammas(base.desired_force_n, base.beta, base.force_max_n, base.friction_range_nm[1], damping,
                                base.roll_rate, base.grasp_torque_max_nm)
    retract = abort_gamma(threshold, base.abort_threshold)
    notes.append(
        f"The tutor's force threshold is {threshold:.3f} (MissionConfig.tutor_gamma_threshold, derived from the mission's "
        f"physics; the offline sessions' tutor has {FORCE_THRESHOLD:g}): its calm command reaches the abort threshold "
        f"({base.abort_threshold:g}) at gamma {retract:.2f}, midway between a free turn's {free:.2f} (top of the friction "
        f"range) and a blocked valve's {blocked:.2f}. In the supervised missions the TURN steps read gamma "
        f"{_num(contact['gamma_turn_median'], '.2f')} (median) and the tutor's command is below the abort threshold on "
        f"{_num(contact['below_abort_fraction'], '.0%')} of the contact steps (in_contact in summary.json: the same "
        "per decider in its own held-out missions).")
    if deciders["tutor"]["success_rate"] < deciders["untuned"]["success_rate"]:
        notes.append("The tutor decides worse than the untuned RFDMs on these held-out trials; the tuned RFDMs reproduce "
                     "the tutor (the RMSEs above), so layer 3 can only be as good as its tutor.")
    if trials < 30:
        notes.append(f"{trials} trials per decider: the Wilson intervals are wide; the quick run shows the path, "
                     "not a result.")
    summary = {"trials": trials, "heldout_trials": trials, "seed": args.seed, "valve": args.valve, "horizon_s": horizon,
               "device": device, "wall_s": wall, "deciders": deciders, "decision_rmse": rmse,
               "surface_rmse_tuned_vs_untuned": surf,
               "fit": {k: v for k, v in info.items() if not k.startswith("history")}, "tune_s": tuned_rec["tune_s"],
               "heldout_blocked_trials": int(locked.sum()), "tutor_in_contact": contact, "in_contact": in_contact,
               "tutor_gamma_threshold": threshold, "free_turn_gamma": free, "blocked_gamma": blocked,
               "tutor_retract_gamma": retract, "rfdm_file": str(out / "rfdm_tuned.json"),
               "paper_success_rate": PAPER_SUCCESS, "paper_table": rows, "notes": notes}
    write_json(out / "summary.json", summary)
    header = ["decider", "trial", "success", "cause", "valves_turned", "valves_blocked", "time_s", "retries", "locked",
              "oscillation_m", "oscillation_hz"]
    csv_rows = []
    for name, rec in records.items():
        for i in range(trials):
            csv_rows.append([name, i, int(rec["success"][i]), M.CAUSES[int(rec["cause"][i])], rec["valves_turned"][i],
                             rec["valves_blocked"][i], round(float(rec["time_s"][i]), 2), rec["retries"][i],
                             int(locked[i]), round(float(eval_cond.oscillation_m[i]), 4),
                             round(float(eval_cond.oscillation_hz[i]), 4)])
    write_csv(out / "trials.csv", header, csv_rows)
    s = layer3.mission_samples(traces, threshold)
    samples = {"x2": np.asarray(s["x2"])[np.asarray(s["w2"]) > 0], "x3": np.asarray(s["x3"])[np.asarray(s["w3"]) > 0]}
    plot_surfaces(out, untuned, reloaded, samples, threshold)
    pick = int(np.argmax(np.asarray(heldout["success"], bool))) if np.any(heldout["success"]) else 0
    plot_traces(out, held_trace, pick, untuned, reloaded, {n: records[n] for n in ("untuned", "tuned")}, info, threshold)
    if args.install:
        layer3.save_tuned_rfdms(layer3.TUNED_FILE, *reloaded, info=file_info)
        progress(f"installed the tuned RFDMs as {layer3.TUNED_FILE}")
    progress(f"wrote {out / 'summary.json'}, {out / 'rfdm_tuned.json'} (wall {wall:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(cli(main))
