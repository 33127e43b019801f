"""Run every experiment (quick or full mode), printing each one's table as it finishes.

    python -m experiments.reproduce --quick            # a quick reproduction of the papers' results
    python -m experiments.reproduce --out results      # the full budgets (hours on a CPU; GPU recommended)

Each experiment writes under ``OUT/<experiment>/``; a failing experiment is reported and the others
still run; the exit status is non-zero if any failed (130 after Ctrl-C). Quick mode takes about 4 to
5 minutes on 2 CPU cores from a fresh clone, most of it compiling; compiled programs are kept in JAX's
persistent compilation cache (``~/.cache/vjax/jax``), so a second run compiles little. The resumable
experiments (sweep_fuzzy, price_variants, fault_recovery, dmp_lasa) keep their finished parts under
``OUT/<experiment>/parts/``: rerunning the same command resumes an interrupted run, ``--fresh``
recomputes everything.
"""

from __future__ import annotations

import sys
import time
import traceback

from experiments import (
    dmp_lasa,
    dmp_reaching,
    failure_atlas,
    fault_recovery,
    fuzzy_tuning,
    price_variants,
    sweep_fuzzy,
)
from experiments.common import base_parser, cli, format_table, parse_args

EXPERIMENTS = {
    "dmp_reaching": (dmp_reaching.main, []),
    "dmp_lasa": (dmp_lasa.main, []),
    "fuzzy_tuning": (fuzzy_tuning.main, ["--tutor", "tsk"]),
    "fuzzy_tuning_human": (fuzzy_tuning.main, ["--tutor", "human", "--rfdm", "2"]),
    "sweep_fuzzy": (sweep_fuzzy.main, []),
    "price_variants": (price_variants.main, []),
    "fault_recovery": (fault_recovery.main, []),
    "failure_atlas": (failure_atlas.main, []),
}
RESUMABLE = ("dmp_lasa", "sweep_fuzzy", "price_variants", "fault_recovery")


def main(argv=None) -> int:
    parser = base_parser(__doc__, "results", quick="about 4 to 5 minutes on 2 CPU cores from a fresh clone",
                         resumable=True, parts="OUT/<experiment>/parts/")
    parser.add_argument("--only", nargs="*", choices=sorted(EXPERIMENTS), help="run only these experiments")
    args = parse_args(parser, argv)
    failures, times = [], []
    names = [n for n in EXPERIMENTS if not args.only or n in args.only]
    start_all = time.perf_counter()
    for i, name in enumerate(names):
        run, extra = EXPERIMENTS[name]
        argv_ = [*extra, "--seed", str(args.seed), "--out", str(args.out / name)]
        argv_ += ["--quick"] if args.quick else []
        argv_ += ["--fresh"] if args.fresh and name in RESUMABLE else []
        start = time.perf_counter()
        print(f"=== {i + 1}/{len(names)} {name} ({'quick' if args.quick else 'full'}) ===", file=sys.stderr, flush=True)
        print(f"=== {name} ===", flush=True)
        try:
            run(argv_)
            status = "ok"
        except SystemExit as error:  # an experiment's argument error
            failures.append(name)
            status = f"exit {error.code}"
        except Exception:  # report and continue with the other experiments
            failures.append(name)
            traceback.print_exc()
            status = "FAILED"
        seconds = time.perf_counter() - start
        times.append([name, f"{seconds:.1f}", status])
        print(f"=== {name}: {seconds:.1f} s, {status} ===\n", flush=True)
    times.append(["total", f"{time.perf_counter() - start_all:.1f}", "FAILED" if failures else "ok"])
    print(format_table(["experiment", "seconds", "status"], times), flush=True)
    if failures:
        print(f"FAILED: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(cli(main))
