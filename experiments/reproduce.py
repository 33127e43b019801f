"""Run the experiments (quick or full mode), printing each one's table as it finishes; the ones in
:data:`OPTIONAL` (the complete MJX mission, ``valve_mission``) only when ``--only`` names them.

    python -m experiments.reproduce --quick            # a quick reproduction of the papers' results
    python -m experiments.reproduce --out results      # the full budgets (far longer; a GPU helps)

Each experiment writes under ``OUT/<experiment>/``; a failing experiment is reported and the others
still run; the exit status is non-zero if any failed (130 after Ctrl-C). On a CPU the experiments run
in ``--jobs`` processes at once (the compiler uses one core per process, and quick mode is mostly
compiling): from a fresh clone quick mode takes about 4 minutes on an idle 2-core CPU (estimated
from its 382 CPU-seconds; 7.8 minutes measured on 2 cores loaded by other jobs, docs/benchmarks.md).
Compiled programs are kept in JAX's persistent compilation cache (``~/.cache/vjax/jax``), so a
second run compiles little. The resumable experiments (sweep_fuzzy, price_variants, fault_recovery,
dmp_lasa, valve_mission) keep their finished parts under ``OUT/<experiment>/parts/``: rerunning the same command
resumes an interrupted run, ``--fresh`` recomputes everything.
"""

from __future__ import annotations

import importlib.util
import os

if __name__ == "__main__" and not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
    # headless OpenGL for valve_mission's frames, set before MuJoCo's first import (below); the experiments'
    # processes inherit it
    os.environ["MUJOCO_GL"] = "egl"

import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

from experiments import (
    dmp_lasa,
    dmp_reaching,
    failure_atlas,
    fault_recovery,
    fuzzy_tuning,
    price_variants,
    sweep_fuzzy,
    valve_mission,
)
from experiments.common import QUIET_INTERRUPT, base_parser, bounded, cli, format_table, parse_args

EXPERIMENTS = {
    "dmp_reaching": (dmp_reaching.main, []),
    "dmp_lasa": (dmp_lasa.main, []),
    "fuzzy_tuning": (fuzzy_tuning.main, ["--tutor", "tsk"]),
    "fuzzy_tuning_human": (fuzzy_tuning.main, ["--tutor", "human", "--rfdm", "2"]),
    "sweep_fuzzy": (sweep_fuzzy.main, []),
    "price_variants": (price_variants.main, []),
    "fault_recovery": (fault_recovery.main, []),
    "failure_atlas": (failure_atlas.main, []),
    "valve_mission": (valve_mission.main, []),
}
# run only when named by --only: valve_mission's quick mode (about 180 s, most of it compiling the MJX mission) took
# the quick reproduction from 205 s to 375 s on the 2-core CPU (docs/benchmarks.md, fifteenth session), over issue
# 16's 5 minutes; the report's mission rows read its summary when it is there
OPTIONAL = ("valve_mission",)
RESUMABLE = ("dmp_lasa", "sweep_fuzzy", "price_variants", "fault_recovery", "valve_mission")
# Rough quick-mode CPU seconds (2 cores, cold cache): the longest start first, so that the jobs end together.
QUICK_SECONDS = {"valve_mission": 110, "fault_recovery": 90, "fuzzy_tuning": 85, "sweep_fuzzy": 50,
                 "price_variants": 42, "fuzzy_tuning_human": 36, "dmp_reaching": 21, "dmp_lasa": 17, "failure_atlas": 9}


CHILD = ("import sys\nfrom experiments.common import cli\nfrom {module} import {function}\n"
         "sys.exit(cli({function}, sys.argv[1:]))")  # an experiment in a process of its own


def default_jobs() -> int:
    """Processes to run at once: up to 2 on a CPU (each compiles on one core), 1 where a GPU plugin is
    installed (processes would compete for the accelerator's memory)."""
    if any(importlib.util.find_spec(m) for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin")):
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(2, cores))


def experiment_argv(name: str, args) -> list[str]:
    _, extra = EXPERIMENTS[name]
    argv = [*extra, "--seed", str(args.seed), "--out", str(args.out / name)]
    argv += ["--quick"] if args.quick else []
    argv += ["--fresh"] if args.fresh and name in RESUMABLE else []
    return argv


def run_here(names, args, report) -> None:
    """One experiment after another in this process."""
    for name in names:
        run, _ = EXPERIMENTS[name]
        start = time.perf_counter()
        print(f"=== {name} ===", flush=True)
        try:
            run(experiment_argv(name, args))
            status = "ok"
        except SystemExit as error:  # an experiment's argument error
            status = f"exit {error.code}"
        except Exception:  # report and continue with the other experiments
            traceback.print_exc()
            status = "FAILED"
        report(name, time.perf_counter() - start, status, None)


def run_processes(names, args, jobs: int, report) -> None:
    """Up to ``jobs`` experiments at once, each in its own process (``python -m <its module>``); their
    progress lines go to stderr as they come, each table is printed when its experiment ends. Ctrl-C
    stops them all (each keeps what it finished) and is raised here."""
    queue = sorted(names, key=lambda n: -QUICK_SECONDS.get(n, 0)) if args.quick else list(names)
    root = str(Path(__file__).resolve().parents[1])  # where the experiments package is
    env = dict(os.environ, **{QUIET_INTERRUPT: "1"})
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    running = {}  # name -> (process, stdout file, start)
    try:
        while queue or running:
            while queue and len(running) < jobs:
                name = queue.pop(0)
                run, _ = EXPERIMENTS[name]
                out = tempfile.TemporaryFile(mode="w+")
                command = [sys.executable, "-c", CHILD.format(module=run.__module__, function=run.__name__),
                           *experiment_argv(name, args)]
                # a session of its own: Ctrl-C reaches this process only, which then stops the children
                running[name] = (subprocess.Popen(command, stdout=out, env=env, start_new_session=True), out,
                                 time.perf_counter())
            time.sleep(0.1)
            for name, (process, out, start) in list(running.items()):
                if process.poll() is None:
                    continue
                del running[name]
                out.seek(0)
                text = out.read()
                out.close()
                status = "ok" if process.returncode == 0 else f"FAILED (exit {process.returncode})"
                report(name, time.perf_counter() - start, status, text)
    except KeyboardInterrupt:
        for process, _, _ in running.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)  # the child stops, keeping what it finished
        for process, out, _ in running.values():
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
            out.close()
        raise


def main(argv=None) -> int:
    parser = base_parser(__doc__, "results", quick="about 4 minutes on an idle 2-core CPU from a fresh clone",
                         resumable=True, parts="OUT/<experiment>/parts/")
    parser.add_argument("--only", nargs="*", choices=sorted(EXPERIMENTS),
                        help="run only these experiments (default: all but " + ", ".join(OPTIONAL) + ")")
    parser.add_argument("--jobs", type=bounded(int, 1), default=None,
                        help="experiments run at once, each in its own process; 1 runs them one after another "
                             "in this process (default: 2 on a CPU with 2 or more cores, 1 with a GPU)")
    args = parse_args(parser, argv)
    jobs = args.jobs or default_jobs()
    names = [n for n in EXPERIMENTS if (n in args.only if args.only else n not in OPTIONAL)]
    times, failures = {}, []
    start_all = time.perf_counter()

    def report(name, seconds, status, text):
        if text is not None:
            print(f"=== {name} ===\n{text.rstrip()}", flush=True)
        print(f"=== {name}: {seconds:.1f} s, {status} ===\n", flush=True)
        print(f"[reproduce {time.perf_counter() - start_all:6.1f}s] {name} finished: {status}", file=sys.stderr,
              flush=True)
        times[name] = [name, f"{seconds:.1f}", status]
        if status != "ok":
            failures.append(name)

    print(f"[reproduce   0.0s] {len(names)} experiments ({'quick' if args.quick else 'full'}), "
          f"{jobs} at a time", file=sys.stderr, flush=True)
    if jobs == 1:
        run_here(names, args, report)
    else:
        run_processes(names, args, jobs, report)
    rows = [times[n] for n in names] + [["total (wall)", f"{time.perf_counter() - start_all:.1f}",
                                         "FAILED" if failures else "ok"]]
    print(format_table(["experiment", "seconds", "status"], rows), flush=True)
    from experiments.report import write_report  # the papers' numbers beside the summaries just written

    print(f"report: {write_report(args.out, setting='quick' if args.quick else 'full')}", flush=True)
    if failures:
        print(f"FAILED: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(cli(main))
