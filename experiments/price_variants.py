"""Modified Price's algorithm: the disputed design choices measured against each other.

docs/reference/modified_price.md lists the steps where sources disagree (how the n+1 points are
drawn, which point is reflected, whether the centroid includes it, what to do outside the box, the
quadratic step). Starting from vjax's default, each variant changes one choice (the last row is the
family's reference member, CRS2 with local mutation of Kaelo & Ali 2006, population 10 (n + 1));
every variant runs on the standard test functions (Goldstein-Price, Branin, Hartman 3 and 6, Shekel
5/7/10, Rosenbrock 5-D) over many seeds in one vmapped call, and the table reports the success rate (|f - f*| <= 1e-4 +
1e-4 |f*|) and the median evaluations to success. Writes ``price_variants.csv`` and ``summary.json``.

    python -m experiments.price_variants --quick
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from experiments.common import (Parts, Progress, base_parser, cli, compiler_options, format_table, parse_args,
                                positive_int, status_note)
from vjax.io import write_csv, write_json
from vjax.optim import ControlledRandomSearch, ModifiedPrice
from vjax.optim.test_functions import TEST_FUNCTIONS

QUICK_TIME = "about 45 s on 2 CPU cores"

VARIANTS = {
    "default (biased, project)": {},
    "selection=uniform": {"selection": "uniform"},
    "outside=redraw": {"outside": "redraw"},
    "uniform + redraw": {"selection": "uniform", "outside": "redraw"},
    "centroid=all": {"centroid": "all"},
    "reflected=worst": {"reflected": "worst"},
    "reflected=worst, centroid=all": {"reflected": "worst", "centroid": "all"},
    "initial=uniform": {"initial_population": "uniform"},
    "no quadratic step": {"quadratic_step": False},
    "CRS2-LM (Kaelo & Ali)": {"family": "crs2_lm"},
}


def make_variant(settings: dict, num_dims: int):
    """The optimiser of one variant: Modified Price (population 25 n) or, for ``family="crs2_lm"``, CRS2-LM."""
    settings = dict(settings)
    if settings.pop("family", "price") == "crs2_lm":
        return ControlledRandomSearch(**settings)
    return ModifiedPrice(population_size=25 * num_dims, **settings)


def evaluate_variant(settings: dict, function_name: str, seeds: int, iterations: int, seed: int,
                     options: dict | None = None) -> dict:
    problem = TEST_FUNCTIONS[function_name]
    optimiser = make_variant(settings, problem.num_dims)
    bounds = problem.bounds()
    x0 = 0.5 * (bounds[0] + bounds[1])
    run = jax.jit(jax.vmap(lambda k: optimiser.run(k, problem.function, x0, iterations, bounds)),
                  compiler_options=options)
    result = run(jax.random.split(jax.random.key(seed), seeds))
    solved_path = np.asarray(problem.solved(result.history.best_value))
    solved = solved_path[:, -1]
    first = np.argmax(solved_path, axis=1)
    evaluations = np.asarray(result.history.evaluations)[np.arange(seeds), first]
    return {
        "success_rate": float(solved.mean()),
        "median_evaluations_to_success": float(np.median(evaluations[solved])) if solved.any() else None,
        "median_final_gap": float(np.median(np.asarray(result.best_value) - problem.minimum)),
        "evaluations_budget": int(np.max(np.asarray(result.evaluations))),
        "status": status_note(result, f"{function_name}, {settings or 'default'}"),
    }


def main(argv=None):
    parser = base_parser(__doc__, "results/price_variants", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--seeds", type=positive_int, default=None, help="runs per variant and function "
                        "(default 50, quick 6)")
    parser.add_argument("--iterations", type=positive_int, default=None,
                        help="iterations per run (default 20000, quick 2000)")
    args = parse_args(parser, argv)
    progress = Progress("price_variants")
    parts = Parts(args, __file__, progress)
    options = compiler_options(args.quick)
    seeds = args.seeds or (6 if args.quick else 50)
    iterations = args.iterations or (2000 if args.quick else 20000)
    functions = ("hartman3", "shekel5") if args.quick else tuple(TEST_FUNCTIONS)
    rows, summary = [], {}
    progress(f"{len(VARIANTS)} variants x {len(functions)} functions, {seeds} seeds x {iterations} iterations each")
    for variant, settings in VARIANTS.items():
        for name in functions:
            outcome = parts.get(f"{variant}__{name}", lambda: evaluate_variant(settings, name, seeds, iterations, args.seed, options),
                                variant=settings, function=name, seeds=seeds, iterations=iterations, xla=options)
            summary.setdefault(variant, {})[name] = outcome
            rows.append([variant, name, outcome["success_rate"], outcome["median_evaluations_to_success"],
                         outcome["median_final_gap"]])
        progress(f"{variant}: " + ", ".join(f"{n} {summary[variant][n]['success_rate']:.2f}" for n in functions))
    write_csv(args.out / "price_variants.csv",
              ["variant", "function", "success_rate", "median_evaluations_to_success", "median_final_gap"], rows)
    write_json(args.out / "summary.json", {"seeds": seeds, "iterations": iterations, "variants": summary})
    header = ["variant", *functions]
    body = []
    for variant in VARIANTS:
        cells = []
        for n in functions:
            o = summary[variant][n]
            evals = o["median_evaluations_to_success"]
            cells.append(f"{o['success_rate']:.2f} ({'-' if evals is None else int(evals)})")
        body.append([variant, *cells])
    notes = [o["status"] for v in summary.values() for o in v.values() if o.get("status")]
    text = (f"Modified Price variants: success rate (median evaluations to success), {seeds} seeds, "
            f"{iterations} iterations, population 25 n (CRS2-LM: 10 (n + 1))\n" + format_table(header, body)
            + "".join(f"\nnote: {n}" for n in notes))
    print(text, flush=True)
    return summary


if __name__ == "__main__":
    sys.exit(cli(main))
