"""Benchmark of complete valve-turning missions (issue 12; :mod:`vjax.mission`, Kormushev et al.,
"Robot Learning for Persistent Autonomy" §2-3): complete missions per second of N randomised trials in
one vmapped, jitted :func:`vjax.mission.mission.missions` program (the full stack: sensing, EKF, RFDM-2/3,
8-DoF DMP, FSM, hybrid force/motion, MJX world with contacts), each mission its whole horizon (90 s at
the 0.05 s control step: 1,800 control steps of 5 MuJoCo steps), beside the compile time of each N.

Goal on one H100: 1,000 complete missions in under 60 s (the row N = 1,024; the verdict uses its run
time, compilation excluded and reported beside it). Sizes run in order of priority (1,024 first, then the
largest down); a size whose predicted compile + run (from the rows so far) would overrun ``--budget-s`` is
skipped and named in the notes.
Appends the table to docs/benchmarks.md (unless ``--no-report``) and writes ``mission.md`` and
``mission.json`` under ``--out``.

    python -m benchmarks.mission [--quick] [--no-report] [--sizes N ...] [--budget-s S] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks.common import add_row, append_report, goal_device_note, report_failure
from experiments.common import enable_compilation_cache
from experiments.valve_mission import compile_missions, mission_config, skill_and_rfdms, trial_inputs

GOAL_MISSIONS, GOAL_S, GOAL_N = 1000, 60.0, 1024
HEADER = ["N", "horizon s", "compile s", "run s", "missions/s", "s per 1000", "success", "finite"]


def plan(sizes) -> list:
    """The sizes in order of priority: the goal size (the smallest N >= 1,000), then the rest, largest first."""
    goal = [n for n in sorted(sizes) if n >= GOAL_MISSIONS][:1]
    return goal + sorted((n for n in sizes if n not in goal), reverse=True)


def predicted(rows, n: int) -> float:
    """[s] the expected compile + run of size ``n`` from the rows so far: the last compile time plus ``n``
    missions at the rate of the largest N measured (0 before any row)."""
    if not rows:
        return 0.0
    largest = max(rows, key=lambda r: r[0])
    return rows[-1][2] + n / largest[4]


def measure(n: int, config, skill, seed: int, failures: dict) -> list | None:
    model, rfdm2, rfdm3 = skill
    keys, conditions = trial_inputs(seed, n, config)
    run, compile_s = compile_missions(keys, config, model, rfdm2, rfdm3, conditions)
    start = time.perf_counter()
    out = run()
    seconds = time.perf_counter() - start
    if seconds < 2.0:  # cheap: the best of three calls
        for _ in range(2):
            start = time.perf_counter()
            run()
            seconds = min(seconds, time.perf_counter() - start)
    finite = bool(np.all(np.isfinite(np.asarray(out.time_s))))
    if (np.asarray(out.cause) == 7).any():  # CAUSES[7] = "diverged"
        failures[f"N={n} diverged"] = f"N={n}: {int((np.asarray(out.cause) == 7).sum())} missions diverged."
    return [n, config.horizon_s, compile_s, seconds, n / seconds, 1000 * seconds / n,
            float(np.asarray(out.success).mean()), str(finite)]


def notes(rows, skipped, failures, quick: bool, config) -> str:
    lines = [f"One mission = valves {list(config.valves)}, its whole {config.horizon_s:g} s horizon ({config.num_steps} "
             f"control steps of {config.dt:g} s, {config.substeps} MuJoCo steps each; finished missions are carried "
             "to the horizon by the scan), randomised conditions (vjax.mission.mission.sample_conditions). run s: one "
             "call after an ahead-of-time compile (the best of 3 where a call takes < 2 s); compile s: lower + "
             "compile (JAX's persistent cache may serve it); s per 1000: run s scaled to 1,000 missions; success: "
             "the batch's success rate (layer 3's installed tuned RFDMs)."]
    goal = [r for r in rows if r[0] == GOAL_N]
    if goal:
        r = goal[0]
        seconds = r[3] * GOAL_MISSIONS / r[0]
        verdict = "met" if r[3] < GOAL_S else "MISSED"
        lines.append(f"Goal {GOAL_MISSIONS} complete missions < {GOAL_S:g} s on one H100: N = {r[0]} took {r[3]:.3g} s "
                     f"(about {seconds:.3g} s per 1,000; compile {r[2]:.3g} s beside it): {verdict}{goal_device_note()}"
                     + ("; quick sizes on this device, not the goal run." if quick else "."))
    else:
        lines.append(f"Goal {GOAL_MISSIONS} missions < {GOAL_S:g} s: N = {GOAL_N} not measured in this run.")
    if skipped:
        lines.append("Skipped when the time budget ran out: " + ", ".join(f"N={n}" for n in skipped) + ".")
    lines += list(failures.values())
    return " ".join(lines)


def main(argv=None) -> dict:
    """Measure, print, append the table and write it under --out; returns what was measured."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a CPU smoke run: N = 1, 4)")
    parser.add_argument("--no-report", action="store_true", help="do not append to docs/benchmarks.md")
    parser.add_argument("--sizes", type=int, nargs="+", default=None,
                        help="numbers of parallel missions N (default 1 16 256 1024 4096 16384; --quick: 1 4)")
    parser.add_argument("--horizon-s", type=float, default=None, help="mission horizon (default 90 s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget-s", type=float, default=None,
                        help="skip a size whose predicted compile + run would end past this many seconds (default 90; quick: none)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks_mission"))
    args = parser.parse_args(argv)
    if args.sizes is not None and min(args.sizes) < 1:
        parser.error(f"--sizes: expected positive integers, got {args.sizes}")
    if args.horizon_s is not None and not args.horizon_s > 0:
        parser.error(f"--horizon-s: expected a positive number, got {args.horizon_s}")
    enable_compilation_cache()
    sizes = args.sizes or ([1, 4] if args.quick else [1, 16, 256, 1024, 4096, 16_384])
    budget = args.budget_s if args.budget_s is not None else (float("inf") if args.quick else 90.0)
    config = mission_config((1,), args.horizon_s)
    skill = skill_and_rfdms()
    rows, skipped, failures, start = [], [], {}, time.perf_counter()
    for n in plan(sizes):
        if time.perf_counter() - start + predicted(rows, n) > budget:
            skipped.append(n)
            continue
        print(f"[mission] N={n} ({time.perf_counter() - start:.0f} s)", file=sys.stderr, flush=True)
        try:
            row = measure(n, config, skill, args.seed, failures)
        except Exception as error:  # noqa: BLE001 (one failed size, e.g. out of memory, must not end the run)
            report_failure(failures, f"N={n}", error)
            continue
        add_row(rows, row)
    rows.sort(key=lambda r: r[0])
    text = append_report("mission: complete valve-turning missions per second (vjax.mission)"
                         + (" [quick]" if args.quick else ""), HEADER, rows,
                         notes(rows, skipped, failures, args.quick, config), write=not args.no_report)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mission.md").write_text(text)
    result = {"header": HEADER, "rows": rows, "skipped": skipped, "failures": failures,
              "device": jax.devices()[0].device_kind, "wall_s": time.perf_counter() - start}
    (args.out / "mission.json").write_text(json.dumps(result, indent=1, default=str))
    return result


if __name__ == "__main__":
    main()
