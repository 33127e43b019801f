"""Benchmark of the RFDM tuning hot path (Ahmadzadeh et al., ICRA 2013, §VI).

1. Objective evaluations per second (J of eq. 4 over a recorded session) for a batched population of
   1 to 1e6 parameter vectors, jitted JAX vs the plain NumPy implementation of the same objective
   (``benchmarks/numpy_baselines.py``) measured in the same run.
2. CMA-ES generations per second: vjax's evosax-backed CMA-ES (one run, one jitted scan) vs a pycma
   ask/tell loop on the NumPy objective, same population and data.
3. Wall time of 1024 CMA-ES runs of 10,000 generations in one call (goal on a GPU: under 30 s).

    python -m benchmarks.fuzzy_tuning            # full sizes (GPU)
    python -m benchmarks.fuzzy_tuning --quick    # small sizes (CPU smoke run)
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import add_row, append_report, time_call
from benchmarks.numpy_baselines import tuning_objective_numpy
from vjax import apprenticeship, tutor
from vjax.fuzzy import RFDM2_RULES, rfdm2_untuned, to_vector
from vjax.optim import CMAES


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-report", action="store_true", help="do not append to docs/benchmarks.md")
    args = parser.parse_args(argv)
    rules = RFDM2_RULES
    session = tutor.simulate_session(jax.random.key(0), tutor.SessionConfig(duration_s=60.0), "tsk")
    inputs, targets = np.asarray(session.inputs, np.float64), np.asarray(session.command, np.float64)
    num_samples = inputs.shape[0]
    objective = apprenticeship.tuning_objective(rules, session.inputs, session.command)
    x0 = to_vector(rfdm2_untuned())
    batched = jax.jit(objective)
    sizes = [1, 100, 10_000] if args.quick else [1, 100, 10_000, 100_000, 1_000_000]
    numpy_limit = 1_000 if args.quick else 10_000
    rng = np.random.default_rng(0)
    rows = []
    for size in sizes:
        population = np.asarray(x0)[None] + 0.1 * rng.standard_normal((size, x0.shape[0])).astype(np.float32)
        jax_s = time_call(batched, jnp.asarray(population))
        if size <= numpy_limit:
            start = time.perf_counter()
            tuning_objective_numpy(population.astype(np.float64), inputs, targets, rules.num_sets, rules.table)
            numpy_s = time.perf_counter() - start
        else:
            numpy_s = float("nan")
        add_row(rows, [size, num_samples, jax_s, size / jax_s, numpy_s, size / numpy_s if numpy_s == numpy_s else "-",
                     numpy_s / jax_s if numpy_s == numpy_s else "-"])
    text = append_report(
        "fuzzy_tuning: objective evaluations per second (RFDM-2, eq. 4)" + (" [quick]" if args.quick else ""),
        ["population", "samples N", "vjax s", "vjax evals/s", "numpy s", "numpy evals/s", "speed-up"], rows,
        "NumPy: a loop over the population, each member vectorised over the N samples; not run above "
        f"{numpy_limit} members (its time grows linearly).",
        write=not args.no_report,
    )
    print(text)

    # CMA-ES: vjax (evosax) vs pycma ask/tell, one run
    import cma

    generations = 200 if args.quick else 2000
    optimiser = CMAES(initial_std=0.1, population_size=8)
    bounds = apprenticeship.parameter_bounds(rules)
    run = jax.jit(lambda k: optimiser.run(k, objective, x0, generations, bounds))
    jax_s = time_call(run, jax.random.key(0), repeats=2)
    pycma_generations = min(generations, 300)
    es = cma.CMAEvolutionStrategy(np.asarray(x0, np.float64), 0.1,
                                  {"popsize": 8, "verbose": -9, "seed": 1, "tolfun": 0, "tolx": 0})
    start = time.perf_counter()
    for _ in range(pycma_generations):
        candidates = es.ask()
        es.tell(candidates, list(tuning_objective_numpy(np.asarray(candidates), inputs, targets, rules.num_sets,
                                                        rules.table)))
    pycma_s = (time.perf_counter() - start) / pycma_generations * generations
    rows = [[generations, 8, jax_s, generations / jax_s, pycma_s, generations / pycma_s, pycma_s / jax_s]]

    # many CMA-ES runs in one call
    runs, long_generations = (64, 500) if args.quick else (1024, 10_000)
    many = jax.jit(jax.vmap(lambda k: optimiser.run(k, objective, x0, long_generations, bounds)))
    keys = jax.random.split(jax.random.key(1), runs)
    start = time.perf_counter()
    compiled = many.lower(keys).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    result = jax.block_until_ready(compiled(keys))
    many_s = time.perf_counter() - start
    solved = float(np.mean(np.asarray(result.best_value) < 1e-3))
    text = append_report(
        "fuzzy_tuning: CMA-ES (population 8, 15 parameters)" + (" [quick]" if args.quick else ""),
        ["generations", "population", "vjax s", "vjax gen/s", "pycma s", "pycma gen/s", "speed-up"], rows,
        f"pycma timed over {pycma_generations} generations and scaled to {generations}.\n\n"
        f"{runs} CMA-ES runs x {long_generations} generations in one vmapped call: {many_s:.2f} s "
        f"(compile {compile_s:.1f} s), {runs * long_generations / many_s:.3g} generations/s; "
        f"{solved:.0%} of runs reached J < 1e-3." + ("" if args.quick else " Goal: under 30 s on one H100."),
        write=not args.no_report,
    )
    print(text)


if __name__ == "__main__":
    main()
