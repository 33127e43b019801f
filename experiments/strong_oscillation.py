"""Why the RFDM turns fewer valves than the plain DMP under the strongest panel oscillation (issue 12).

``valve_mission``'s ``strong_oscillation`` condition (the panel oscillating 4-5 cm at 0.20-0.25 Hz, Ahmadzadeh et
al. 2013's moving-valve case pushed to the top of the mission's range) is run with the untuned RFDMs and with the
plain DMP (``use_rfdm=False``: decision 1, no abort) on the same trials. The trials the RFDM loses and the plain DMP
turns are then run again recorded, beside as many trials both turned, and each recorded mission is summarised at its
first contact (the first PUSH step: its time, the DMP's phase, the normal force, whether a force above
``MissionConfig.contact_threshold_n`` or the skill's end started it, the tip's offset from the handle in the valve
frame) and at its end (the arm's joint angles and which are at a limit of ``vjax.sim.mjcf.JOINT_LIMITS``, the largest
raw F/T force, the mode the mission ended in).

These runs put eq. 11's joint limits at the arm's stops (``MissionConfig.joint_margin_rad`` 0, as when the losses
were found); the same trials are also run at the default margin ``valve_mission.JOINT_MARGIN`` (0.05 rad inside the
stops), with the RFDM and with the plain DMP: the lost trials the margin turns, and the turned ones it loses.

Writes ``summary.json`` (per-trial facts and group medians), ``trials.csv`` (the four runs' outcomes) and
``fig_strong_oscillation.png`` (force and arm joints of the first lost trial, RFDM against plain DMP; only where
the RFDM lost one) under ``--out``; resumable (the runs' outcomes and the recorded facts are stored parts).

    python -m experiments.strong_oscillation [--trials 128] [--record 8] [--seed 0] [--quick] [--out DIR]
"""

from __future__ import annotations

import dataclasses
import sys

import jax
import numpy as np

from experiments import valve_mission as vm
from experiments.common import Parts, Progress, base_parser, bounded, cli, format_table, parse_args
from vjax.io import save_figure, write_csv, write_json
from vjax.mission import mission as M
from vjax.mission import operational as op
from vjax.sim import mjcf

QUICK_TIME = "111 s on a 2-core CPU with a warm compilation cache (8 trials, 4 runs; recorded only where the RFDM loses one)"
ARM_QPOS = slice(7, 11)  # the arm's 4 joints in the mission world's qpos (after the vehicle's free joint)
LIMIT_TOLERANCE = 0.01  # [rad] a joint this close to a limit is at it


def live_steps(trace: dict) -> int:
    """The number of steps before a recorded mission ended (its trace is frozen after the end: time stops)."""
    t = np.asarray(trace["time"])
    moving = np.nonzero(np.diff(t) > 0)[0]
    return int(moving[-1]) + 2 if len(moving) else 1


def joints_at_limits(q, limits=mjcf.JOINT_LIMITS, tolerance: float = LIMIT_TOLERANCE) -> list[str]:
    """Names like ``"joint2 upper"`` of the arm joints ``q`` (rad, one per limit entry; None: unlimited) within
    ``tolerance`` of a limit (or past it)."""
    q = np.asarray(q, float)
    if q.shape != (len(limits),):
        raise ValueError(f"joints_at_limits: q must have shape ({len(limits)},), got {q.shape}")
    found = []
    for j, (value, limit) in enumerate(zip(q, limits)):
        if limit is None:
            continue
        if value <= limit[0] + tolerance:
            found.append(f"joint{j + 1} lower")
        if value >= limit[1] - tolerance:
            found.append(f"joint{j + 1} upper")
    return found


def mission_facts(trace: dict, contact_threshold_n: float, limits=mjcf.JOINT_LIMITS) -> dict:
    """One recorded mission (a dict of ``valve_mission.TRACE_FIELDS`` arrays with a leading step axis) at its
    first contact and at its end (module docstring). ``contact`` is None for a mission that never reached PUSH."""
    n = live_steps(trace)
    mode = np.asarray(trace["mode"])[:n]
    force = np.linalg.norm(np.asarray(trace["force"])[:n], axis=-1)
    q = np.asarray(trace["qpos"])[:n, ARM_QPOS]
    end = {"time_s": float(np.asarray(trace["time"])[n - 1]), "mode": op.MODE_NAMES[int(mode[-1])],
           "arm_rad": q[-1].round(4).tolist(), "at_limit": joints_at_limits(q[-1], limits),
           "max_force_n": float(force.max())}
    contact = None
    if (mode == op.PUSH).any():
        k = int(np.argmax(mode == op.PUSH))
        normal = float(np.asarray(trace["normal_force"])[k])
        contact = {"time_s": float(np.asarray(trace["time"])[k]), "phase": float(np.asarray(trace["phase"])[k]),
                   "normal_force_n": normal, "by": "force" if normal > contact_threshold_n else "skill end",
                   "tip_offset_m": np.asarray(trace["p_true"])[k].round(4).tolist(),
                   "tip_distance_m": float(np.linalg.norm(np.asarray(trace["p_true"])[k]))}
    turn = mode == op.TURN
    end["turn_s"] = float(turn.sum() * (np.asarray(trace["time"])[1] - np.asarray(trace["time"])[0])) if n > 1 else 0.0
    return {"contact": contact, "end": end}


def group_medians(facts: list[dict]) -> dict:
    """Medians over missions of the numbers of :func:`mission_facts` (contacts by force counted)."""
    contacts = [f["contact"] for f in facts if f["contact"] is not None]
    med = (lambda xs: float(np.median(xs)) if len(xs) else None)  # noqa: E731
    return {"missions": len(facts), "contacts_by_force": sum(c["by"] == "force" for c in contacts),
            "contact_phase": med([c["phase"] for c in contacts]),
            "contact_normal_force_n": med([c["normal_force_n"] for c in contacts]),
            "contact_tip_z_m": med([c["tip_offset_m"][2] for c in contacts]),
            "end_elbow_rad": med([f["end"]["arm_rad"][2] for f in facts]),
            "end_max_force_n": med([f["end"]["max_force_n"] for f in facts]),
            "ended_with_a_joint_at_a_limit": sum(bool(f["end"]["at_limit"]) for f in facts)}


def plot_series(trace: dict) -> dict:
    """The plotted series of one recorded mission until its end: time [s], raw |F| [N], arm joints 2 and 3 [rad]."""
    n = live_steps(trace)
    q = np.asarray(trace["qpos"])[:n, ARM_QPOS]
    return {"time_s": np.asarray(trace["time"])[:n].tolist(),
            "force_n": np.linalg.norm(np.asarray(trace["force"])[:n], axis=-1).tolist(),
            "joint2_rad": q[:, 1].tolist(), "joint3_rad": q[:, 2].tolist()}


def plot(path, trial: int, series: dict, limits=mjcf.JOINT_LIMITS) -> None:
    """Force and arm joints 2-3 against time of one trial, one line per run (``series``: run -> plot_series)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for who, s in series.items():
        axes[0].plot(s["time_s"], s["force_n"], label=who)
        axes[1].plot(s["time_s"], s["joint2_rad"], label=who)
        axes[2].plot(s["time_s"], s["joint3_rad"], label=who)
    axes[0].set_ylabel("raw |F| at the F/T sensor [N]")
    for ax, j in ((axes[1], 1), (axes[2], 2)):
        for bound in limits[j]:
            ax.axhline(bound, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"arm joint {j + 1} [rad] (limits dotted)")
    axes[2].set_xlabel("mission time [s]")
    axes[0].set_title(f"strongest oscillation, trial {trial}: lost by the RFDM, turned by the plain DMP")
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = base_parser(__doc__, "results/strong_oscillation", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--trials", type=bounded(int, 1), default=None, help="trials (default 128, quick 8)")
    parser.add_argument("--record", type=bounded(int, 1, vm.RECORD_MAX), default=None,
                        help="lost trials recorded (and as many turned by both; default 8, quick 2)")
    args = parse_args(parser, argv)
    progress = Progress("strong_oscillation")
    parts = Parts(args, __file__, progress)
    trials = args.trials or (8 if args.quick else 128)
    record = args.record or (2 if args.quick else 8)
    # the runs "rfdm" and "plain" (and the recorded ones) at the limits of the stops, as when the RFDM's losses were
    # found; the "_margin" runs at MissionConfig's default margin (vm.JOINT_MARGIN)
    config = dataclasses.replace(vm.mission_config((1,), None), joint_margin_rad=0.0)
    keys, base = vm.trial_inputs(args.seed, trials, config)
    conditions = vm.strong_oscillation(base, args.seed)
    model, rfdm2, rfdm3 = vm.skill_and_rfdms()  # the mission's RFDMs (layer 3's installed pair)
    runs = {"rfdm": True, "plain": False}  # recorded
    margined = {"rfdm_margin": True, "plain_margin": False}  # joint limits inside the stops (outcomes only)

    def outcomes(use_rfdm: bool, margin: float = 0.0) -> dict:
        cfg = dataclasses.replace(config, use_rfdm=use_rfdm, joint_margin_rad=margin)
        run, compile_s = vm.compile_missions(keys, cfg, model, rfdm2, rfdm3, conditions)
        out = run()
        return {f: np.asarray(getattr(out, f)).tolist() for f in M.OUTCOME_FIELDS} | {"compile_s": compile_s}

    results = {}
    for who, use in (runs | margined).items():
        margin = vm.JOINT_MARGIN if who in margined else 0.0
        progress(f"{who}: {trials} missions")
        results[who] = parts.get(f"outcomes_{who}", lambda use=use, margin=margin: outcomes(use, margin),
                                 trials=trials, joint_margin_rad=margin)
        progress(f"{who}: {sum(results[who]['success'])}/{trials} turned")
    rs, ps = np.asarray(results["rfdm"]["success"]), np.asarray(results["plain"]["success"])
    lost = np.nonzero(~rs & ps)[0][:record]
    both = np.nonzero(rs & ps)[0][:len(lost)]
    rows = np.concatenate([lost, both]).astype(int)
    facts, series = {}, {}
    if len(rows):
        sub_keys, sub = keys[rows], jax.tree.map(lambda a: a[rows], conditions)

        def recorded(use_rfdm: bool) -> dict:
            cfg = dataclasses.replace(config, use_rfdm=use_rfdm, record=True)
            run, _ = vm.compile_missions(sub_keys, cfg, model, rfdm2, rfdm3, sub)
            trace = {f: np.asarray(v) for f, v in run().trace.items() if f in vm.TRACE_FIELDS}
            each = [{f: v[i] for f, v in trace.items()} for i in range(len(rows))]
            return {"facts": [mission_facts(t, config.contact_threshold_n) for t in each],
                    "plotted": plot_series(each[0])}

        for who, use in runs.items():
            progress(f"{who}: recording trials {rows.tolist()}")
            stored = parts.get(f"recorded_{who}", lambda use=use: recorded(use), rows=rows.tolist())
            facts[who], series[who] = stored["facts"], stored["plotted"]
        if len(lost):
            plot(args.out / "fig_strong_oscillation.png", int(rows[0]), series)
    groups = {}
    for who in runs:
        for label, pick in (("lost_by_rfdm", slice(0, len(lost))), ("turned_by_both", slice(len(lost), None))):
            groups[f"{who}/{label}"] = group_medians(facts.get(who, [])[pick])
    ms = np.asarray(results["rfdm_margin"]["success"])
    summary = {"trials": trials, "seed": args.seed, "oscillation": vm.STRONG_OSCILLATION,
               "joint_margin_rad": vm.JOINT_MARGIN,
               "turned": {who: int(np.sum(results[who]["success"])) for who in results},
               "causes": {who: {c: int(np.sum(np.asarray(results[who]["cause"]) == i)) for i, c in enumerate(M.CAUSES)
                                if np.any(np.asarray(results[who]["cause"]) == i)} for who in results},
               "lost_by_rfdm": np.nonzero(~rs & ps)[0].tolist(), "lost_by_plain": np.nonzero(rs & ~ps)[0].tolist(),
               "lost_by_rfdm_turned_with_margin": np.nonzero(~rs & ps & ms)[0].tolist(),
               "turned_by_rfdm_lost_with_margin": np.nonzero(rs & ~ms)[0].tolist(),
               "recorded_trials": rows.tolist(), "groups": groups,
               "per_trial": {who: dict(zip(map(str, rows.tolist()), facts.get(who, []))) for who in runs}}
    write_json(args.out / "summary.json", summary)
    fields = ("success", "cause", "time_s")
    write_csv(args.out / "trials.csv", ["trial"] + [f"{who}_{f}" for who in results for f in fields],
              [[i] + [v for who in results for v in (int(results[who]["success"][i]),
                                                     M.CAUSES[results[who]["cause"][i]], round(results[who]["time_s"][i], 2))]
               for i in range(trials)])
    header = ["group", "missions", "contacts by force", "contact phase", "contact |F| N", "tip z at contact m",
              "elbow at end rad", "max |F| N", "ended at a joint limit"]
    t = summary["turned"]
    print(f"turned: RFDM {t['rfdm']}/{trials}, plain DMP {t['plain']}/{trials}; lost by the RFDM only: "
          f"{summary['lost_by_rfdm']}; with the joint limits {vm.JOINT_MARGIN:g} rad inside the stops: RFDM "
          f"{t['rfdm_margin']}/{trials}, plain DMP {t['plain_margin']}/{trials}")
    print(format_table(header, [[k] + list(v.values()) for k, v in groups.items()], "{:.3g}"))
    return summary


if __name__ == "__main__":
    sys.exit(cli(main))
