"""Run every experiment (quick or full mode) and print their tables.

    python -m experiments.reproduce --quick            # a quick reproduction of the papers' results
    python -m experiments.reproduce --out results      # the full budgets (minutes; GPU recommended)

Each experiment writes under ``OUT/<experiment>/``; a failing experiment is reported and the others
still run; the exit status is non-zero if any failed.
"""

from __future__ import annotations

import contextlib
import io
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
from experiments.common import base_parser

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


def main(argv=None) -> int:
    parser = base_parser(__doc__.splitlines()[0], "results")
    parser.add_argument("--only", nargs="*", choices=sorted(EXPERIMENTS), help="run only these experiments")
    args = parser.parse_args(argv)
    failures, tables = [], []
    for name, (run, extra) in EXPERIMENTS.items():
        if args.only and name not in args.only:
            continue
        argv_ = [*extra, "--seed", str(args.seed), "--out", str(args.out / name)] + (["--quick"] if args.quick else [])
        start = time.perf_counter()
        print(f"=== {name} ({'quick' if args.quick else 'full'}) ===", file=sys.stderr, flush=True)
        buffer = io.StringIO()
        try:
            with contextlib.redirect_stdout(buffer):
                run(argv_)
        except Exception:  # report and continue with the other experiments
            failures.append(name)
            traceback.print_exc()
        tables.append(f"=== {name}: {time.perf_counter() - start:.1f} s ===\n{buffer.getvalue()}")
    print("\n".join(tables))
    if failures:
        print(f"FAILED: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
