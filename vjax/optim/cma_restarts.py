"""CMA-ES with restarts, IPOP and BIPOP, in pure JAX: one fixed-shape ``lax.scan``, vmappable.

* CMA-ES updates and default strategy parameters: N. Hansen (2016), "The CMA Evolution Strategy: A
  Tutorial", arXiv:1604.00772, eq. (38)-(47) with positive recombination weights (eq. 49 without the
  negative ones) and Table 1's defaults: ``mu = lambda // 2``, ``w_i ~ ln((lambda + 1) / 2) - ln i``,
  ``c_sigma = (mu_eff + 2) / (n + mu_eff + 5)``, ``d_sigma = 1 + 2 max(0, sqrt((mu_eff - 1) / (n + 1)) - 1)
  + c_sigma``, ``c_c = (4 + mu_eff / n) / (n + 4 + 2 mu_eff / n)``, ``c_1 = 2 / ((n + 1.3)^2 + mu_eff)``,
  ``c_mu = min(1 - c_1, 2 (mu_eff - 2 + 1 / mu_eff) / ((n + 2)^2 + mu_eff))``.
* IPOP: A. Auger & N. Hansen (2005), "A Restart CMA Evolution Strategy With Increasing Population
  Size", IEEE CEC 2005: when a run meets a termination criterion, restart with the population doubled.
* BIPOP: N. Hansen (2009), "Benchmarking a BI-Population CMA-ES on the BBOB-2009 Function Testbed",
  GECCO 2009 workshops: two interlaced regimes, the IPOP one (``lambda_l = 2^k lambda_0``, ``sigma_0``)
  and a small-population one (``lambda_s = floor(lambda_0 (lambda_l / lambda_0)^(U^2))``,
  ``sigma_s = sigma_0 10^(-2U)``, ``U ~ U(0, 1)``, ``lambda_l`` the latest large population), whose runs
  may use at most half the evaluations of the latest large run. After the first run, each restart
  goes to the regime that has spent fewer evaluations so far (the first run counts for neither).

Termination criteria that trigger a restart (checked after every generation; the first eight as in
Hansen's tutorial / Auger & Hansen 2005, tolerances as static settings of :class:`vjax.optim.CMAES`):
MaxIter (``100 + 50 (n + 3)^2 / sqrt(lambda)`` generations; small regime: half the latest large run's
evaluations), TolHistFun (range of the best values of the last ``10 + ceil(30 n / lambda)`` generations
``< tol_fun``), EqualFunVals (in more than a third of the last ``n`` generations the best and the
``ceil(0.1 + lambda / 4)``-th best values are equal), TolX (``sigma |p_c|`` and ``sigma sqrt(C_ii)`` all
``< tol_x sigma_0``), TolUpSigma (``sigma / sigma_0 > 1e20 sqrt(max eig C)``), ConditionCov
(``cond(C) > 1e14``, 1e7 in float32), NoEffectAxis, NoEffectCoord; and a simplified Stagnation: the
run's best value has not improved for ``120 + 30 n / lambda + 0.2 g`` generations (Hansen's version
compares medians of recent best and median values). A non-finite mean, step size or covariance also
restarts.

How a changing population runs in one fixed-shape scan (the design choice). Each scan step evaluates
one *micro-batch* of ``lambda_0`` candidates (the base population): a generation of population
``lambda = m lambda_0`` takes ``m`` steps, its candidates collected in a buffer of the largest
population ``lambda_max = 2^max_restarts lambda_0`` (members beyond ``lambda`` are masked: ranked last,
never evaluated for the count, never the best); after its last micro-batch the distribution is updated
and the termination criteria are checked. A BIPOP population that is not a multiple of ``lambda_0``
masks the tail of its last micro-batch. So every step costs ``lambda_0`` evaluations whatever the
population, nothing of the budget is wasted on masked work except those tails, the run is one
``lax.scan`` of ``num_iterations`` steps (the same evaluation budget as plain CMA-ES with
``num_iterations`` generations of ``lambda_0``), and it vmaps over keys, starts and ``initial_std``.
The price is that the update (sorting and the rank-mu sum over ``lambda_max`` rows, an ``n x n``
eigendecomposition) is computed at every step under ``vmap`` (where ``lax.cond`` becomes a select), so
``max_restarts`` should stay small (default 5: populations up to ``32 lambda_0``); once the largest
population is reached, further restarts keep it.

The restart mean is drawn uniformly in the box (``restart_from="uniform"``, as in Auger & Hansen's
experiments), or is ``x0`` again (``"x0"``, the only choice without bounds). Box handling as for plain
CMA-ES: candidates are evaluated at their projection onto the box and ranked by that value plus
``boundary_penalty`` times the squared distance projected away.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from flax import struct

from vjax.numerics import einsum, matmul
from vjax.optim.base import (
    OptimiserHistory,
    all_finite,
    clip_to_bounds,
    count_non_finite,
    make_result,
    make_status,
    safe_values,
    scan_iterations,
    update_best,
)

RESTART_STRATEGIES = ("none", "ipop", "bipop")
RESTART_MEANS = ("uniform", "x0")


@struct.dataclass
class _Run:
    """The state of one CMA-ES run inside the restart loop (all arrays)."""

    mean: jax.Array  # (n,)
    sigma: jax.Array  # ()
    cov: jax.Array  # (n, n)
    basis: jax.Array  # (n, n) eigenvectors of cov (columns)
    scales: jax.Array  # (n,) square roots of the eigenvalues
    p_sigma: jax.Array  # (n,)
    p_c: jax.Array  # (n,)
    sigma0: jax.Array  # () this run's initial step size
    lam: jax.Array  # int32 () this run's population
    slot: jax.Array  # int32 () next micro-batch within the generation
    steps: jax.Array  # (L, n) the generation's steps y = (x - mean) / sigma
    fitness: jax.Array  # (L,) their penalised values (inf where not filled)
    generation: jax.Array  # int32 () generations of this run
    best_history: jax.Array  # (H,) ring buffer of the best value of each generation
    equal_history: jax.Array  # (n,) ring buffer: best == k-th best
    run_best: jax.Array  # ()
    run_best_generation: jax.Array  # int32 ()
    run_evaluations: jax.Array  # int32 ()


@struct.dataclass
class _Restarts:
    """Bookkeeping across runs (int32 unless noted)."""

    restarts: jax.Array
    large_runs: jax.Array  # large-regime runs started, the first included
    regime: jax.Array  # 0 large, 1 small
    large_lam: jax.Array  # the latest large population
    large_budget: jax.Array  # evaluations of the large regime (the first run excluded)
    small_budget: jax.Array
    last_large_evaluations: jax.Array


def strategy_parameters(lam, num_dims: int, size: int, dtype):
    """Recombination weights ``(size,)`` (zero beyond ``mu = lam // 2``) and the learning rates for a
    traced population ``lam`` (Hansen 2016, Table 1, positive weights)."""
    n = float(num_dims)
    lam_f = lam.astype(dtype)
    mu = lam // 2
    index = jnp.arange(size)
    raw = jnp.where(index < mu, jnp.log((lam_f + 1) / 2) - jnp.log(index.astype(dtype) + 1), 0.0)
    weights = raw / jnp.sum(raw)
    mu_eff = 1.0 / jnp.sum(jnp.square(weights))
    c_sigma = (mu_eff + 2) / (n + mu_eff + 5)
    d_sigma = 1 + 2 * jnp.maximum(0.0, jnp.sqrt((mu_eff - 1) / (n + 1)) - 1) + c_sigma
    c_c = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)
    c_1 = 2 / ((n + 1.3) ** 2 + mu_eff)
    c_mu = jnp.minimum(1 - c_1, 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + mu_eff))
    return weights, mu_eff, c_sigma, d_sigma, c_c, c_1, c_mu


def expected_norm(num_dims: int) -> float:
    """E||N(0, I)|| ~ sqrt(n) (1 - 1/(4n) + 1/(21 n^2))."""
    n = num_dims
    return math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))


def _eigen(cov, dtype):
    cov = 0.5 * (cov + cov.T)
    values, basis = jnp.linalg.eigh(cov)
    scales = jnp.sqrt(jnp.maximum(values, jnp.finfo(dtype).tiny))
    return cov, basis, scales


def run_restart_cmaes(settings, key, objective, x0, num_iterations: int, bounds):
    """The search of :class:`vjax.optim.CMAES` with ``restarts`` of ``"ipop"`` or ``"bipop"``.

    ``settings`` is the CMAES instance (static: population_size, max_restarts, restarts, restart_from;
    leaves: initial_std, boundary_penalty, tol_fun, tol_x). Returns an OptimiserResult whose
    ``status.restarts`` counts the restarts.
    """
    dtype = x0.dtype
    n = x0.shape[0]
    batch = settings.population_size
    largest = batch * 2 ** settings.max_restarts
    history_size = 10 + math.ceil(30 * n / batch)
    chi_n = expected_norm(n)
    condition_limit = 1e14 if dtype == jnp.float64 else 1e7
    sigma0 = jnp.asarray(settings.initial_std, dtype)
    penalty = jnp.asarray(settings.boundary_penalty, dtype)
    tol_fun = jnp.asarray(settings.tol_fun, dtype)
    tol_x = jnp.asarray(settings.tol_x, dtype)
    bipop = settings.restarts == "bipop"
    from_box = settings.restart_from == "uniform" and bounds is not None

    def fresh_run(mean, sigma, lam) -> _Run:
        return _Run(
            mean=mean, sigma=sigma, cov=jnp.eye(n, dtype=dtype), basis=jnp.eye(n, dtype=dtype),
            scales=jnp.ones(n, dtype), p_sigma=jnp.zeros(n, dtype), p_c=jnp.zeros(n, dtype), sigma0=sigma,
            lam=jnp.asarray(lam, jnp.int32), slot=jnp.asarray(0, jnp.int32), steps=jnp.zeros((largest, n), dtype),
            fitness=jnp.full(largest, jnp.inf, dtype), generation=jnp.asarray(0, jnp.int32),
            best_history=jnp.full(history_size, jnp.inf, dtype), equal_history=jnp.zeros(n, bool),
            run_best=jnp.asarray(jnp.inf, dtype), run_best_generation=jnp.asarray(0, jnp.int32),
            run_evaluations=jnp.asarray(0, jnp.int32))

    def update(run: _Run, book: _Restarts) -> tuple[_Run, jax.Array]:
        """End of a generation: the CMA-ES update, then the termination criteria."""
        order = jnp.argsort(run.fitness)
        steps, values = run.steps[order], run.fitness[order]
        weights, mu_eff, c_sigma, d_sigma, c_c, c_1, c_mu = strategy_parameters(run.lam, n, largest, dtype)
        y_w = matmul(weights, steps)
        mean = run.mean + run.sigma * y_w
        whitened = matmul(run.basis, matmul(run.basis.T, y_w) / run.scales)
        p_sigma = (1 - c_sigma) * run.p_sigma + jnp.sqrt(c_sigma * (2 - c_sigma) * mu_eff) * whitened
        norm = jnp.linalg.norm(p_sigma)
        generation = run.generation + 1
        h_sigma = (norm / jnp.sqrt(1 - (1 - c_sigma) ** (2 * generation.astype(dtype)))
                   < (1.4 + 2 / (n + 1)) * chi_n).astype(dtype)
        p_c = (1 - c_c) * run.p_c + h_sigma * jnp.sqrt(c_c * (2 - c_c) * mu_eff) * y_w
        rank_mu = einsum("i,ij,ik->jk", weights, steps, steps)
        cov = ((1 + c_1 * (1 - h_sigma) * c_c * (2 - c_c) - c_1 - c_mu) * run.cov
               + c_1 * jnp.outer(p_c, p_c) + c_mu * rank_mu)
        sigma = run.sigma * jnp.exp((c_sigma / d_sigma) * (norm / chi_n - 1))
        cov, basis, scales = _eigen(cov, dtype)

        lam_f = run.lam.astype(dtype)
        best = values[0]
        best_history = run.best_history.at[run.generation % history_size].set(best)
        k = jnp.ceil(0.1 + lam_f / 4).astype(jnp.int32)
        equal_history = run.equal_history.at[run.generation % n].set(values[0] == values[k - 1])
        improved = best < run.run_best
        run_best = jnp.where(improved, best, run.run_best)
        run_best_generation = jnp.where(improved, generation, run.run_best_generation)

        window = 10 + jnp.ceil(30 * n / lam_f).astype(jnp.int32)
        position = jnp.arange(history_size)
        stored = run.generation - jnp.mod(run.generation - position, history_size)
        in_window = (stored >= 0) & (run.generation - stored < window)
        recent = jnp.where(in_window, best_history, jnp.nan)
        g = generation.astype(dtype)
        diag = jnp.sqrt(jnp.diagonal(cov))
        axis = run.generation % n
        criteria = jnp.stack([
            jnp.where(book.regime == 1, run.run_evaluations >= book.last_large_evaluations // 2,
                      g >= 100 + 50 * (n + 3) ** 2 / jnp.sqrt(lam_f)),  # MaxIter
            (generation >= window) & (jnp.nanmax(recent) - jnp.nanmin(recent) < tol_fun),  # TolHistFun
            (generation > n) & (jnp.mean(equal_history.astype(dtype)) > 1 / 3),  # EqualFunVals
            jnp.all(sigma * jnp.abs(p_c) < tol_x * run.sigma0) & jnp.all(sigma * diag < tol_x * run.sigma0),  # TolX
            sigma / run.sigma0 > 1e20 * jnp.max(scales),  # TolUpSigma
            jnp.square(jnp.max(scales) / jnp.min(scales)) > condition_limit,  # ConditionCov
            jnp.all(mean == mean + 0.1 * sigma * scales[axis] * basis[:, axis]),  # NoEffectAxis
            jnp.any(mean == mean + 0.2 * sigma * diag),  # NoEffectCoord
            g - run_best_generation.astype(dtype) > 120 + 30 * n / lam_f + 0.2 * g,  # Stagnation (simplified)
            ~all_finite(mean, sigma, cov),
        ])
        run = run.replace(mean=mean, sigma=sigma, cov=cov, basis=basis, scales=scales, p_sigma=p_sigma, p_c=p_c,
                          slot=jnp.asarray(0, jnp.int32), fitness=jnp.full(largest, jnp.inf, dtype),
                          generation=generation, best_history=best_history, equal_history=equal_history,
                          run_best=run_best, run_best_generation=run_best_generation)
        return run, jnp.any(criteria)

    def restart(key, run: _Run, book: _Restarts) -> tuple[_Run, _Restarts]:
        """Start the next run: IPOP doubles the population; BIPOP picks the regime with less spent."""
        mean_key, u_key = jax.random.split(key)
        if from_box:
            mean = bounds[0] + (bounds[1] - bounds[0]) * jax.random.uniform(mean_key, (n,), dtype)
        else:
            mean = x0
        first = book.restarts == 0
        ended_large = book.regime == 0
        spent = run.run_evaluations
        large_budget = book.large_budget + jnp.where(ended_large & ~first, spent, 0)
        small_budget = book.small_budget + jnp.where(ended_large, 0, spent)
        last_large = jnp.where(ended_large, spent, book.last_large_evaluations)
        small = (small_budget < large_budget) if bipop else jnp.asarray(False)
        next_large = jnp.minimum(book.large_runs, settings.max_restarts)
        lam_large = batch * 2 ** next_large
        u = jax.random.uniform(u_key, (), dtype)
        lam_small = jnp.floor(batch * (book.large_lam.astype(dtype) / batch) ** (u * u)).astype(jnp.int32)
        lam_small = jnp.clip(lam_small, batch, largest)
        lam = jnp.where(small, lam_small, lam_large).astype(jnp.int32)
        sigma = jnp.where(small, sigma0 * 10.0 ** (-2 * u), sigma0)
        new = fresh_run(mean, sigma, lam)
        book = _Restarts(
            restarts=book.restarts + 1,
            large_runs=book.large_runs + jnp.where(small, 0, 1),
            regime=small.astype(jnp.int32),
            large_lam=jnp.where(small, book.large_lam, lam_large).astype(jnp.int32),
            large_budget=large_budget, small_budget=small_budget, last_large_evaluations=last_large)
        return new, book

    def step(carry):
        key, run, book, best_x, best_value, evaluations, non_finite = carry
        key, sample_key, restart_key = jax.random.split(key, 3)
        z = jax.random.normal(sample_key, (batch, n), dtype)
        y = matmul(z * run.scales, run.basis.T)  # y ~ N(0, C)
        candidates = run.mean + run.sigma * y
        valid = run.slot * batch + jnp.arange(batch) < run.lam
        feasible = clip_to_bounds(candidates, bounds)
        raw = objective(feasible)
        values = jnp.where(valid, safe_values(raw), jnp.inf)
        penalised = values + penalty * jnp.sum(jnp.square(candidates - feasible), axis=-1)
        used = jnp.sum(valid).astype(jnp.int32)
        evaluations = evaluations + used
        non_finite = non_finite + count_non_finite(raw, valid)
        best_x, best_value = update_best(best_x, best_value, feasible, values)
        start = run.slot * batch
        run = run.replace(
            steps=jax.lax.dynamic_update_slice(run.steps, y, (start, jnp.zeros_like(start))),
            fitness=jax.lax.dynamic_update_slice(run.fitness, jnp.where(valid, penalised, jnp.inf), (start,)),
            run_evaluations=run.run_evaluations + used,
        )
        complete = (run.slot + 1) * batch >= run.lam

        def end_generation(pair):
            run, book = pair
            updated, terminate = update(run, book)
            restarted, new_book = restart(restart_key, updated, book)
            select = functools.partial(jax.tree.map, lambda a, b: jnp.where(terminate, a, b))
            return select(restarted, updated), select(new_book, book)

        def next_slot(pair):
            run, book = pair
            return run.replace(slot=run.slot + 1), book

        run, book = jax.lax.cond(complete, end_generation, next_slot, (run, book))
        carry = (key, run, book, best_x, best_value, evaluations, non_finite)
        return carry, OptimiserHistory(best_value, evaluations, best_x)

    int0 = jnp.asarray(0, jnp.int32)
    book0 = _Restarts(restarts=int0, large_runs=jnp.asarray(1, jnp.int32), regime=int0,
                      large_lam=jnp.asarray(batch, jnp.int32), large_budget=int0, small_budget=int0,
                      last_large_evaluations=int0)
    carry = (key, fresh_run(x0, sigma0, batch), book0, x0, jnp.asarray(jnp.inf, dtype), int0, int0)
    (_, run, book, best_x, best_value, evaluations, non_finite), history = scan_iterations(
        step, carry, num_iterations)
    status = make_status(history, num_iterations * batch, non_finite, diverged=~all_finite(run.mean, run.sigma),
                         restarts=book.restarts)
    return make_result(best_x, best_value, evaluations, history, status)
