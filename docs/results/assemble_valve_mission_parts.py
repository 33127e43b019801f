"""Summaries of a valve_mission parts folder whose device call was cut before it wrote summary.json (the
twenty-second session's H100 call 2, commit f5f9c10: all 26 conditions stored as parts, the report cut by the
10-minute limit while it wrote trials.csv, whose per-row device indexing has since been fixed).

Uses valve_mission's own functions on the stored per-trial outcomes: ``summarise`` (success rate, Wilson interval,
causes, free valves) and ``paired_time``, plus the discordant pairs of chosen comparisons on the same trials and
their exact two-sided McNemar p. Not a substitute for the experiment's summary.json (no episode section).

    PYTHONPATH=. python3 docs/results/assemble_valve_mission_parts.py PARTS_DIR OUT.json
"""

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from experiments import valve_mission as vm

PAIRS = [("main", "untuned_rfdm"), ("main", "no_rfdm"), ("main", "no_ekf"), ("main", "no_force_control"),
         ("main", "gap_aid_1s"), ("heavy_dropout", "heavy_dropout_gap_aid_1s"), ("heavy_dropout", "heavy_dropout_no_ekf"),
         ("strong_oscillation", "strong_oscillation_no_rfdm"), ("broken_thruster_recovery", "broken_thruster_tip_point"),
         ("main", "no_joint_margin"), ("strong_oscillation", "strong_oscillation_no_joint_margin")]


def mcnemar(a, b) -> dict:
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    n = only_a + only_b
    tail = sum(math.comb(n, k) for k in range(min(only_a, only_b) + 1)) / 2 ** n if n else 1.0
    return {"only_first": only_a, "only_second": only_b, "p_exact": min(1.0, 2 * tail)}


def main(parts_dir, out):
    parts = {p.stem: json.loads(p.read_text()) for p in sorted(Path(parts_dir).glob("*.json"))}
    records = {name: p["result"] for name, p in parts.items() if name in vm.CONDITIONS}
    run = parts["main"]["config"]["run"]  # the experiment's options, as the parts recorded them
    trials, seed, valves = run["trials"], run["seed"], tuple(run["valves"])
    assert len(records["main"]["success"]) == trials
    config = vm.mission_config(valves, run["horizon_s"])
    base = vm.trial_inputs(seed, trials, config)[1]
    paper = vm.trial_inputs(seed, trials, dataclasses.replace(config, **vm.PAPER_OVERRIDES))[1]
    beyond = vm.trial_inputs(seed, trials, dataclasses.replace(
        config, current_max_mps=config.current_max_mps * vm.BEYOND, oscillation_max_m=config.oscillation_max_m * vm.BEYOND))[1]
    heavy = vm.trial_inputs(seed, trials, dataclasses.replace(config, dropout_max=vm.HEAVY_DROPOUT))[1]

    def free(name):  # as valve_mission.main: no mission valve blocked
        c = paper if name.startswith("paper") else beyond if name == "beyond" else heavy if "heavy" in name else base
        return np.asarray(c.locked)[:, list(valves)].sum(axis=1) == 0

    summary = {name: vm.summarise(name, rec, free(name)) for name, rec in records.items()}
    for name in summary:
        summary[name]["time_s_vs_main"] = vm.paired_time(records["main"], records[name])
    pairs = {f"{a} vs {b}": mcnemar(records[a]["success"], records[b]["success"]) for a, b in PAIRS
             if a in records and b in records}
    meta = {name: {"code": p["code"], "device": p["config"]["part"].get("device")} for name, p in parts.items()}
    Path(out).write_text(json.dumps({"trials": trials, "seed": seed, "valves": list(valves), "conditions": summary, "paired": pairs,
                                     "parts": meta, "what": __doc__.strip().splitlines()[0]}, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:3])
