"""Issue 16: is the GPU's worse CMA-ES the TF32 products inside evosax? CMA-ES from 8 random starts on the
RFDM-2 tuning (hidden-TSK tutor, 240 s session, 10,000 generations of 8, the full budget and seeds of
``python -m experiments.fuzzy_tuning --tutor tsk --rfdm 2 --restarts 8``), traced at full matmul
precision (vjax's ``run``) and, on a GPU, also at JAX's default precision (``CMAES.run.__wrapped__``:
the run as it was before, TF32 in evosax's sampling and covariance update) and with IPOP restarts.
Prints the surface RMSE to the hidden reference of each start and their median.

    python -m benchmarks.cma_precision                       # on the GPU
    JAX_PLATFORMS=cpu python -m benchmarks.cma_precision     # the CPU baseline
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from vjax import apprenticeship, tutor
from vjax.fuzzy import RFDM2_RULES, from_vector, rfdm2_hidden_reference, rfdm2_untuned
from vjax.optim import CMAES


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generations", type=int, default=10_000)
    args = parser.parse_args(argv)
    k_session, k_guess, k_opt = jax.random.split(jax.random.key(0), 3)
    session = tutor.simulate_session(k_session, tutor.SessionConfig(duration_s=240.0), "tsk", num_inputs=2)
    objective = apprenticeship.tuning_objective(RFDM2_RULES, session.inputs, session.command)
    bounds = apprenticeship.parameter_bounds(RFDM2_RULES)
    starts = apprenticeship.random_initial_guesses(k_guess, rfdm2_untuned(), 8)
    keys = jax.random.split(k_opt, 8)
    grid, reference = apprenticeship.comparison_grid(RFDM2_RULES), rfdm2_hidden_reference()
    plain = CMAES(initial_std=0.1, population_size=8)
    runs = {"full precision": plain.run}
    if jax.default_backend() != "cpu":
        runs["default precision (as before)"] = lambda *a: CMAES.run.__wrapped__(plain, *a)
        runs["IPOP, full precision"] = CMAES(initial_std=0.1, population_size=8, restarts="ipop").run
    rows = {}
    for name, run in runs.items():
        start = time.perf_counter()
        result = jax.block_until_ready(jax.jit(jax.vmap(
            lambda k, x0: run(k, objective, x0, args.generations, bounds)))(keys, starts))
        rmse = np.array([float(apprenticeship.surface_rmse(from_vector(result.best_x[i], RFDM2_RULES), reference,
                                                           RFDM2_RULES, grid)) for i in range(8)])
        rows[name] = rmse
        print(f"{jax.default_backend()} {name}: median RMSE {np.median(rmse):.3g}, all "
              f"{np.array2string(rmse, precision=3)}, J median {np.median(np.asarray(result.best_value)):.3g}, "
              f"restarts {np.asarray(result.status.restarts)}, {time.perf_counter() - start:.1f} s", flush=True)
    return rows


if __name__ == "__main__":
    main()
