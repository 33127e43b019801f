"""Modified Price's algorithm: controlled random search with weighted centroid and weighted reflection.

As Ahmadzadeh et al. (ICRA 2013, §VI-D) use it: Brachetti, De Felice Ciccoli, Di Pillo & Lucidi (1997),
"A new version of the Price's algorithm for global optimization", J. Global Optim. 10:165-184 (weighted
centroid, weighted reflection), with the later modification (J. Global Optim., 2006) of a
number-theoretic initial population and a simplified quadratic step through the three best points
instead of the separable quadratic model over 2n+1 points. No public implementation of the 2006 variant
is known; this one is written from those descriptions (what is known of them and where they disagree:
docs/reference/modified_price.md), and the steps where they leave room are static options (below),
measured against each other in ``experiments/price_variants.py``.

One trial point per iteration (plus, after a new best, one quadratic point):

0. ``m`` points in the box ``D``: a Halton set (number-theoretic, first ``n`` primes) with a random
   Cranley-Patterson shift from the key, or uniform random points. ``x0`` replaces the first point.
   ``Delta0 = f_max - f_min`` of that set.
1. Stop (the state freezes; the scan runs on) once ``f_max - f_min <= tolerance``.
2. Draw ``n + 1`` distinct members [option ``selection``: ``"uniform"``, or ``"biased"`` with
   probabilities proportional to ``1 / rank``] (Gumbel top-k). ``phi = omega (f_max - f_min)^2 / Delta0``;
   weights ``w_j = 1 / (f_j - f_min + phi)``; weighted centroid ``c_w`` and ``f_w`` [option ``centroid``:
   over the ``n`` points other than the reflected one (``"others"``), or over all ``n + 1`` (``"all"``)].
3. Weighted reflection of ``x_r`` [option ``reflected``: the first drawn point (``"random"``) or the worst
   of the drawn (``"worst"``)] with ``a = 1 - |f(x_r) - f_w| / (f_max - f_min + phi)``: if ``f_w <= f(x_r)``,
   ``x~ = c_w - a (x_r - c_w)``, else ``x~ = x_r - a (c_w - x_r)``. Outside ``D`` [option ``outside``]:
   ``"redraw"`` discards the trial unevaluated (the next iteration draws again), ``"project"`` clips it.
4. If ``f(x~) < f_max``, ``x~`` replaces the worst point.
5. If ``x~`` is a new best [option ``quadratic_step``]: coordinate-wise quadratic through the three best
   points a, b, c, ``x^_i = 1/2 [(b_i^2 - c_i^2) f_a + (c_i^2 - a_i^2) f_b + (a_i^2 - b_i^2) f_c] /
   [(b_i - c_i) f_a + (c_i - a_i) f_b + (a_i - b_i) f_c]`` (``a_i`` where the denominator vanishes);
   if inside ``D`` and better than the worst, it replaces the worst.

Defaults (``selection="biased"``, ``outside="project"``) were chosen by measurement
(``experiments/price_variants.py``, ``docs/benchmarks.md``): on the test functions uniform selection
with redraw fails Shekel-5 and 5-D Rosenbrock within 3000 trials where biased selection solves most
seeds, and on the 15-parameter RFDM-2 tuning box redraw discards most reflections (they leave the box),
so the population never beats the untuned start in 6000 trials, while projection reaches a surface
RMSE of about 3e-3.

Evaluations are counted as the sequential algorithm would spend them: a discarded trial or a
quadratic step that is not taken costs nothing, although in the vectorised scan the objective is
evaluated at a masked point anyway.

Non-finite values (an objective that fails on part of the box) count as the worst: such members are
replaced first, and ``f_min``, ``f_max``, ``Delta0``, ``phi`` and the weights are computed over the
finite members only, so one failed evaluation no longer makes the spread infinite and ends the search
(before, with NaN on 1 % of a box, a run spent 40 evaluations of its budget and stopped). The stopping
rule needs every member finite. Non-finite evaluations are counted in ``result.status.non_finite``.

The same module holds the controlled random search of Kaelo & Ali (2006), CRS2 with local mutation
(:class:`ControlledRandomSearch`), the member of the family that NLopt implements as ``GN_CRS2_LM``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.numerics import matmul
from vjax.optim.base import (
    OptimiserHistory,
    check_choice,
    check_hyperparameter,
    check_static_int,
    count_non_finite,
    full_precision,
    make_result,
    make_status,
    safe_values,
    scan_iterations,
    validate_run_arguments,
)
from vjax.validation import check_instance

PRICE_OPTIONS = {
    "selection": ("uniform", "biased"),
    "centroid": ("others", "all"),
    "reflected": ("random", "worst"),
    "outside": ("redraw", "project"),
    "initial_population": ("halton", "uniform"),
}


def _first_primes(count: int) -> list[int]:
    primes, candidate = [], 2
    while len(primes) < count:
        if all(candidate % p for p in primes if p * p <= candidate):
            primes.append(candidate)
        candidate += 1
    return primes


def halton_points(num_points: int, num_dims: int) -> np.ndarray:
    """The first ``num_points`` Halton points in ``[0, 1)^num_dims`` (index 0, the origin, skipped)."""
    points = np.zeros((num_points, num_dims))
    for d, base in enumerate(_first_primes(num_dims)):
        for i in range(num_points):
            k, f, r = i + 1, 1.0, 0.0
            while k > 0:
                f /= base
                r += f * (k % base)
                k //= base
            points[i, d] = r
    return points


def quadratic_point(three_x: jax.Array, three_f: jax.Array) -> jax.Array:
    """Coordinate-wise vertex of the parabola through three points ``(3, D)`` with values ``(3,)``."""
    a, b, c = three_x
    fa, fb, fc = three_f
    numerator = (b**2 - c**2) * fa + (c**2 - a**2) * fb + (a**2 - b**2) * fc
    denominator = (b - c) * fa + (c - a) * fb + (a - b) * fc
    ok = jnp.abs(denominator) > 1e-300 if a.dtype == jnp.float64 else jnp.abs(denominator) > 1e-30
    return jnp.where(ok, 0.5 * numerator / jnp.where(ok, denominator, 1.0), a)


def finite_spread(values: jax.Array):
    """``(f_min, f_max, all_finite, working values)`` over the finite entries of ``values (m,)``.

    The working values replace every non-finite entry with the worst finite one (0 everywhere when none
    is finite), so that weights and reflection coefficients stay finite; ranking and the choice of the
    worst point use the raw values (+inf last).
    """
    finite = jnp.isfinite(values)
    any_finite = jnp.any(finite)
    f_min = jnp.where(any_finite, jnp.min(jnp.where(finite, values, jnp.inf)), 0.0)
    f_max = jnp.where(any_finite, jnp.max(jnp.where(finite, values, -jnp.inf)), 0.0)
    return f_min, f_max, jnp.all(finite), jnp.where(finite, values, f_max)


def _price_check_run_arguments(optimiser, key, objective, x0, num_iterations, bounds, trial_sizes):
    if bounds is None:
        raise ValueError(f"bounds ({optimiser.name}.run): expected a box (lower (D,), upper (D,)), which "
                         f"{optimiser.name} searches, got None")
    optimiser.validate()
    x0, bounds = validate_run_arguments(x0, num_iterations, bounds, optimiser.name, key=key, needs_key=True)
    size = optimiser.population(x0.shape[0])
    if size < x0.shape[0] + 2:
        raise ValueError(
            f"{optimiser.name}.population_size: expected an integer >= D + 2 = {x0.shape[0] + 2} (n + 1 distinct "
            f"members to reflect and a worst point to replace), got {size}")
    validate_run_arguments(x0, num_iterations, bounds, optimiser.name, objective=objective,
                           population_sizes=(size, *trial_sizes))
    return x0, bounds, size


def _initial_set(kind: str, key, size: int, num_dims: int, bounds, dtype) -> jax.Array:
    lower, upper = bounds
    if kind == "halton":
        unit = jnp.asarray(halton_points(size, num_dims), dtype)
        unit = jnp.mod(unit + jax.random.uniform(key, (num_dims,), dtype), 1.0)
    else:
        unit = jax.random.uniform(key, (size, num_dims), dtype)
    return lower + (upper - lower) * unit


@struct.dataclass
class ModifiedPrice:
    """Modified Price's algorithm; population 300 as in the paper. Disputed steps are static options.

    ``omega`` (> 0) scales phi; ``tolerance`` (>= 0) is the stopping rule on ``f_max - f_min``.
    """

    omega: float = 1000.0
    tolerance: float = 0.0
    population_size: int = struct.field(pytree_node=False, default=300)
    selection: str = struct.field(pytree_node=False, default="biased")
    centroid: str = struct.field(pytree_node=False, default="others")
    reflected: str = struct.field(pytree_node=False, default="random")
    outside: str = struct.field(pytree_node=False, default="project")
    initial_population: str = struct.field(pytree_node=False, default="halton")
    quadratic_step: bool = struct.field(pytree_node=False, default=True)
    name: str = struct.field(pytree_node=False, default="Price")

    def __post_init__(self):
        for option, allowed in PRICE_OPTIONS.items():
            check_choice(getattr(self, option), option, self.name, allowed)
        check_static_int(self.population_size, "population_size", self.name, 3)
        check_instance(f"{self.name}.quadratic_step", self.quadratic_step, (bool, np.bool_))

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.omega, "omega", self.name, low=0.0)
        check_hyperparameter(self.tolerance, "tolerance", self.name, low=0.0, low_open=False)

    def population(self, num_dims: int) -> int:
        del num_dims
        return self.population_size

    def initial_set(self, key, num_dims: int, bounds, dtype) -> jax.Array:
        """The initial population ``(m, D)`` in the box."""
        return _initial_set(self.initial_population, key, self.population_size, num_dims, bounds, dtype)

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """Run ``num_iterations`` trials inside ``bounds`` (required: the algorithm searches a box)."""
        x0, bounds, m = _price_check_run_arguments(self, key, objective, x0, num_iterations, bounds, (1,))
        num_dims = x0.shape[0]
        lower, upper = bounds
        init_key, key = jax.random.split(key)
        population = self.initial_set(init_key, num_dims, bounds, x0.dtype)
        population = population.at[0].set(jnp.clip(x0, lower, upper))
        raw = objective(population)
        values = safe_values(raw)
        f_min0, f_max0, _, _ = finite_spread(values)
        delta0 = jnp.maximum(f_max0 - f_min0, jnp.finfo(x0.dtype).tiny)

        def inside(x):
            return jnp.all((x >= lower) & (x <= upper))

        def step(carry):
            key, population, values, evaluations, non_finite, done = carry
            key, select_key = jax.random.split(key)
            f_min, f_max, _, working = finite_spread(values)
            spread = f_max - f_min
            scores = jax.random.gumbel(select_key, (m,), x0.dtype)
            if self.selection == "biased":
                ranks = jnp.argsort(jnp.argsort(values))
                scores = scores - jnp.log1p(ranks.astype(x0.dtype))
            _, chosen = jax.lax.top_k(scores, num_dims + 1)
            points, point_values = population[chosen], working[chosen]
            r = jnp.argmax(point_values) if self.reflected == "worst" else 0
            x_r, f_r = points[r], point_values[r]
            phi = self.omega * spread**2 / delta0
            weights = 1.0 / (point_values - f_min + phi)
            uniform = jnp.ones_like(weights)
            if self.centroid == "others":
                weights = weights.at[r].set(0.0)
                uniform = uniform.at[r].set(0.0)
            eta = weights / weights.sum()
            # all members equal (phi = 0 and a weight 1/0): fall back to the plain centroid
            eta = jnp.where(jnp.all(jnp.isfinite(eta)), eta, uniform / uniform.sum())
            centroid, f_centroid = matmul(eta, points), matmul(eta, point_values)
            a = 1.0 - jnp.abs(f_r - f_centroid) / (spread + phi)
            a = jnp.where(jnp.isfinite(a), a, 1.0)
            trial = jnp.where(f_centroid <= f_r, centroid - a * (x_r - centroid), x_r - a * (centroid - x_r))
            if self.outside == "project":
                trial = jnp.clip(trial, lower, upper)
            trial_ok = inside(trial) & ~done
            raw_trial = objective(trial[None])
            f_trial = jnp.where(trial_ok, safe_values(raw_trial)[0], jnp.inf)
            non_finite = non_finite + count_non_finite(raw_trial, trial_ok)
            worst = jnp.argmax(values)
            accept = f_trial < values[worst]
            new_population = population.at[worst].set(jnp.where(accept, trial, population[worst]))
            new_values = values.at[worst].set(jnp.where(accept, f_trial, values[worst]))
            used = trial_ok.astype(jnp.int32)
            if self.quadratic_step:
                _, best3 = jax.lax.top_k(-new_values, 3)
                quad = quadratic_point(new_population[best3], new_values[best3])
                quad_ok = (f_trial < f_min) & inside(quad) & ~done
                raw_quad = objective(quad[None])
                f_quad = jnp.where(quad_ok, safe_values(raw_quad)[0], jnp.inf)
                non_finite = non_finite + count_non_finite(raw_quad, quad_ok)
                worst = jnp.argmax(new_values)
                accept = f_quad < new_values[worst]
                new_population = new_population.at[worst].set(jnp.where(accept, quad, new_population[worst]))
                new_values = new_values.at[worst].set(jnp.where(accept, f_quad, new_values[worst]))
                used = used + quad_ok.astype(jnp.int32)
            evaluations = evaluations + used
            new_min, new_max, new_finite, _ = finite_spread(new_values)
            done = done | (new_finite & (new_max - new_min <= self.tolerance))
            best = jnp.argmin(new_values)
            record = OptimiserHistory(new_values[best], evaluations, new_population[best])
            return (key, new_population, new_values, evaluations, non_finite, done), record

        carry = (key, population, values, jnp.asarray(m, jnp.int32), count_non_finite(raw), jnp.asarray(False))
        (_, population, values, evaluations, non_finite, done), history = scan_iterations(step, carry, num_iterations)
        best = jnp.argmin(values)
        budget = m + num_iterations * (2 if self.quadratic_step else 1)
        status = make_status(history, budget, non_finite, stopped=done)
        return make_result(population[best], values[best], evaluations, history, status)


@struct.dataclass
class ControlledRandomSearch:
    """CRS2 with local mutation: P. Kaelo & M. M. Ali (2006), "Some variants of the controlled random
    search algorithm for global optimization", J. Optim. Theory Appl. 130(2):253-264; CRS2 itself is
    W. L. Price (1978), "A controlled random search procedure for global optimization", in Towards
    Global Optimisation 2 (Dixon & Szegoe, eds.), pp. 71-84.

    One evaluation per iteration, as the sequential algorithm spends them:

    0. ``N`` points uniformly in the box (``initial_population="uniform"``; ``"halton"`` for a shifted
       Halton set), ``x0`` replacing the first; default ``N = 10 (n + 1)`` (Kaelo & Ali).
    1. Reflection trial: the best point ``x_L`` and ``n`` other distinct members drawn uniformly
       ``x_1 .. x_n``; ``G`` the centroid of ``x_L, x_1 .. x_{n-1}``; ``x~ = 2 G - x_n``, projected onto the box.
    2. If ``f(x~)`` is below the worst value, ``x~`` replaces the worst point; next iteration: step 1.
    3. Otherwise (``local_mutation=True``) the next iteration tries the local mutation of that trial
       around the best point, coordinate-wise ``x^_i = (1 + w_i) x_L,i - w_i x~_i`` with ``w_i ~ U(0, 1)``
       (projected), which replaces the worst point if better; after it, step 1 again.
    4. The search stops (the state freezes) once ``f_max - f_min <= tolerance`` (0: never, in practice).

    Non-finite values count as the worst, as in :class:`ModifiedPrice`.
    """

    tolerance: float = 0.0
    population_size: int | None = struct.field(pytree_node=False, default=None)
    initial_population: str = struct.field(pytree_node=False, default="uniform")
    local_mutation: bool = struct.field(pytree_node=False, default=True)
    name: str = struct.field(pytree_node=False, default="CRS2-LM")

    def __post_init__(self):
        if self.population_size is not None:
            check_static_int(self.population_size, "population_size", self.name, 3)
        check_choice(self.initial_population, "initial_population", self.name, ("uniform", "halton"))
        check_instance(f"{self.name}.local_mutation", self.local_mutation, (bool, np.bool_))

    def validate(self) -> None:
        check_hyperparameter(self.tolerance, "tolerance", self.name, low=0.0, low_open=False)

    def population(self, num_dims: int) -> int:
        """``N``: ``population_size``, or ``10 (n + 1)`` by default."""
        return 10 * (num_dims + 1) if self.population_size is None else self.population_size

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """``N`` evaluations for the initial set, then one trial (reflection or mutation) per iteration."""
        x0, bounds, size = _price_check_run_arguments(self, key, objective, x0, num_iterations, bounds, (1,))
        num_dims = x0.shape[0]
        lower, upper = bounds
        init_key, key = jax.random.split(key)
        population = _initial_set(self.initial_population, init_key, size, num_dims, bounds, x0.dtype)
        population = population.at[0].set(jnp.clip(x0, lower, upper))
        raw = objective(population)
        values = safe_values(raw)

        def step(carry):
            key, population, values, pending, mutate, evaluations, non_finite, done = carry
            key, select_key, weight_key = jax.random.split(key, 3)
            best, worst = jnp.argmin(values), jnp.argmax(values)
            x_best = population[best]
            scores = jax.random.gumbel(select_key, (size,), x0.dtype).at[best].set(-jnp.inf)
            _, chosen = jax.lax.top_k(scores, num_dims)
            others = population[chosen]
            centroid = (x_best + jnp.sum(others[:-1], axis=0)) / num_dims
            reflection = 2.0 * centroid - others[-1]
            w = jax.random.uniform(weight_key, (num_dims,), x0.dtype)
            mutation = (1.0 + w) * x_best - w * pending
            trial = jnp.clip(jnp.where(mutate, mutation, reflection), lower, upper)
            raw_trial = objective(trial[None])
            f_trial = jnp.where(done, jnp.inf, safe_values(raw_trial)[0])
            non_finite = non_finite + count_non_finite(raw_trial, ~done)
            accept = f_trial < values[worst]
            population = population.at[worst].set(jnp.where(accept, trial, population[worst]))
            values = values.at[worst].set(jnp.where(accept, f_trial, values[worst]))
            pending = jnp.where(mutate, pending, trial)
            mutate = (~accept & ~mutate) if self.local_mutation else jnp.asarray(False)
            evaluations = evaluations + (~done).astype(jnp.int32)
            f_min, f_max, every_finite, _ = finite_spread(values)
            done = done | (every_finite & (f_max - f_min <= self.tolerance))
            best = jnp.argmin(values)
            record = OptimiserHistory(values[best], evaluations, population[best])
            return (key, population, values, pending, mutate, evaluations, non_finite, done), record

        carry = (key, population, values, x0, jnp.asarray(False), jnp.asarray(size, jnp.int32),
                 count_non_finite(raw), jnp.asarray(False))
        (_, population, values, _, _, evaluations, non_finite, done), history = scan_iterations(
            step, carry, num_iterations)
        best = jnp.argmin(values)
        status = make_status(history, size + num_iterations, non_finite, stopped=done)
        return make_result(population[best], values[best], evaluations, history, status)
