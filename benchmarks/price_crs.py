"""Modified Price and CRS2 with local mutation beside NLopt's GN_CRS2_LM, on the same budget (issue 10).

Three boxes, each with a budget of 20,000 objective evaluations and 20 seeds:

* Rosenbrock in [-5, 5]^5 and [-5, 5]^10 (success: f <= 1e-4; the minimum is 0 at (1, ..., 1));
* the RFDM box: the 15 parameters of the 9-rule RFDM-2 (Ahmadzadeh et al., ICRA 2013, eq. 4) tuned to a
  60 s session of the hidden-TSK tutor (``tutor="tsk"``, noise-free, so the minimum is J = 0 at the
  hidden reference), in :func:`vjax.apprenticeship.parameter_bounds`; success: RMSE to the tutor's
  commands <= 0.0044 (the paper's CMA-ES in Table II), i.e. ``J <= N 0.0044^2 / 2``.

Methods: vjax's Modified Price (the paper's variant, population 25 n), vjax's CRS2-LM
(:class:`vjax.optim.ControlledRandomSearch`, Kaelo & Ali 2006, population 10 (n + 1)) and NLopt's
``GN_CRS2_LM`` (its default population 10 (n + 1)). Every method starts from the same ``x0`` (the box
centre; the untuned RFDM for the RFDM box), evaluates the same float32 objective, and is counted in
evaluations (initial population included). The vjax runs are one vmapped call over the seeds; NLopt
runs seed by seed (``nlopt.srand(seed)``) and stops at the target. Reported: the success rate, the
median evaluations to success over the successful seeds, and the median best value at the budget.

    python -m benchmarks.price_crs            # 20 seeds, 20,000 evaluations (a few minutes on a CPU)
    python -m benchmarks.price_crs --quick    # 3 seeds, 3,000 evaluations (smoke run)
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import add_row, append_report
from vjax import apprenticeship, tutor
from vjax.fuzzy import RFDM2_RULES, rfdm2_untuned, to_vector
from vjax.optim import ControlledRandomSearch, ModifiedPrice, status_summary
from vjax.optim.test_functions import rosenbrock

RFDM_TARGET_RMSE = 0.0044


@dataclasses.dataclass(frozen=True)
class Problem:
    name: str
    objective: Callable  # (P, D) float32 -> (P,)
    lower: np.ndarray
    upper: np.ndarray
    x0: np.ndarray
    target: float  # success: best value <= target

    @property
    def num_dims(self) -> int:
        return self.lower.shape[0]


def problems() -> list[Problem]:
    out = []
    for d in (5, 10):
        out.append(Problem(f"Rosenbrock {d}-D", rosenbrock, np.full(d, -5.0), np.full(d, 5.0), np.zeros(d), 1e-4))
    session = tutor.simulate_session(jax.random.key(0), tutor.SessionConfig(duration_s=60.0), "tsk")
    objective = apprenticeship.tuning_objective(RFDM2_RULES, session.inputs, session.command)
    lower, upper = apprenticeship.parameter_bounds(RFDM2_RULES)
    samples = session.inputs.shape[0]
    out.append(Problem("RFDM-2 box (15-D)", objective, np.asarray(lower, np.float64), np.asarray(upper, np.float64),
                       np.asarray(to_vector(rfdm2_untuned()), np.float64), 0.5 * samples * RFDM_TARGET_RMSE**2))
    return out


def vjax_methods(num_dims: int) -> dict:
    return {
        "vjax Modified Price (m = 25 n)": ModifiedPrice(population_size=25 * num_dims),
        "vjax CRS2-LM (N = 10 (n + 1))": ControlledRandomSearch(),
    }


def run_vjax(optimiser, problem: Problem, seeds: int, budget: int):
    """One vmapped call over the seeds; returns (success (S,), evaluations to success (S,), best (S,), s, note)."""
    x0 = jnp.asarray(problem.x0, jnp.float32)
    bounds = (jnp.asarray(problem.lower, jnp.float32), jnp.asarray(problem.upper, jnp.float32))
    iterations = budget - optimiser.population(problem.num_dims)
    run = jax.jit(jax.vmap(lambda k: optimiser.run(k, problem.objective, x0, iterations, bounds)))
    start = time.perf_counter()
    result = jax.block_until_ready(run(jax.random.split(jax.random.key(0), seeds)))
    seconds = time.perf_counter() - start
    best_path = np.asarray(result.history.best_value, np.float64)
    evaluations = np.asarray(result.history.evaluations)
    reached = (best_path <= problem.target) & (evaluations <= budget)
    success = reached.any(axis=1)
    first = np.argmax(reached, axis=1)
    to_success = np.where(success, evaluations[np.arange(seeds), first], np.nan)
    within = np.where(evaluations <= budget, best_path, np.inf).min(axis=1)
    return success, to_success, within, seconds, status_summary(result, optimiser.name)


def run_nlopt(problem: Problem, seeds: int, budget: int):
    """NLopt's GN_CRS2_LM seed by seed, on the same (jitted, float32) objective."""
    import nlopt

    single = jax.jit(lambda x: problem.objective(x[None])[0])
    success, to_success, best = np.zeros(seeds, bool), np.full(seeds, np.nan), np.full(seeds, np.inf)
    start = time.perf_counter()
    for seed in range(seeds):
        count, first = [0], [None]

        def f(x, grad):
            count[0] += 1
            value = float(single(jnp.asarray(x, jnp.float32)))
            if not np.isfinite(value):
                value = np.inf
            if first[0] is None and value <= problem.target:
                first[0] = count[0]
            return value

        nlopt.srand(seed)
        opt = nlopt.opt(nlopt.GN_CRS2_LM, problem.num_dims)
        opt.set_lower_bounds(problem.lower.tolist())
        opt.set_upper_bounds(problem.upper.tolist())
        opt.set_min_objective(f)
        opt.set_maxeval(budget)
        opt.set_stopval(problem.target)
        try:
            opt.optimize(problem.x0.tolist())
            best[seed] = opt.last_optimum_value()
        except nlopt.RoundoffLimited:
            best[seed] = opt.last_optimum_value()
        success[seed] = first[0] is not None and first[0] <= budget
        to_success[seed] = first[0] if success[seed] else np.nan
    return success, to_success, best, time.perf_counter() - start, None


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 seeds, 3,000 evaluations (smoke run)")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--budget", type=int, default=None, help="evaluations per run")
    parser.add_argument("--no-report", action="store_true", help="do not append to docs/benchmarks.md")
    args = parser.parse_args(argv)
    seeds = args.seeds or (3 if args.quick else 20)
    budget = args.budget or (3000 if args.quick else 20_000)
    if seeds < 1 or budget < 500:
        parser.error(f"--seeds must be >= 1 and --budget >= 500, got {seeds} and {budget}")
    rows, notes = [], []
    for problem in problems():
        outcomes = {name: run_vjax(opt, problem, seeds, budget) for name, opt in vjax_methods(problem.num_dims).items()}
        outcomes["NLopt GN_CRS2_LM (default N)"] = run_nlopt(problem, seeds, budget)
        for name, (success, to_success, best, seconds, note) in outcomes.items():
            median_evals = float(np.nanmedian(to_success)) if success.any() else "-"
            add_row(rows, [problem.name, name, f"{int(success.sum())}/{seeds}", median_evals,
                           float(np.median(best)), f"{seconds:.1f}"])
            if note:
                notes.append(f"{problem.name}, {note}")
    text = append_report(
        f"price_crs: Modified Price and CRS2-LM beside NLopt's GN_CRS2_LM ({budget} evaluations, {seeds} seeds)"
        + (" [quick]" if args.quick else ""),
        ["problem", "method", "success", "median evals to success", "median best at budget", "wall s"], rows,
        f"Success: f <= 1e-4 on Rosenbrock in [-5, 5]^D; on the RFDM-2 box RMSE to the tsk tutor's commands <= "
        f"{RFDM_TARGET_RMSE} (J <= N {RFDM_TARGET_RMSE}^2 / 2). The vjax rows are one vmapped call over the seeds "
        "(wall time includes compilation); NLopt runs seed by seed and stops at the target."
        + ("\n\nStatus of the vjax runs: " + " ".join(notes) if notes else ""),
        write=not args.no_report,
    )
    print(text)
    return rows


if __name__ == "__main__":
    main()
