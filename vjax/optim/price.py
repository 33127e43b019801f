"""Modified Price's algorithm: controlled random search with weighted centroid and weighted reflection.

As Ahmadzadeh et al. (ICRA 2013, §VI-D) use it: Brachetti, De Felice Ciccoli, Di Pillo & Lucidi (1997),
"A new version of the Price's algorithm for global optimization", J. Global Optim. 10:165-184 (weighted
centroid, weighted reflection), with the later modification (J. Global Optim., 2006) of a
number-theoretic initial population and a simplified quadratic step through the three best points
instead of the separable quadratic model over 2n+1 points. What is known of it and where sources
disagree: ../shared/reference/modified_price.md. No public implementation of the 2006 variant is known;
this one is written from those descriptions.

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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.numerics import matmul
from vjax.optim.base import (
    OptimiserHistory,
    as_bounds,
    make_result,
    safe_values,
    scan_iterations,
    validate_run_arguments,
)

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


@struct.dataclass
class ModifiedPrice:
    """Modified Price's algorithm; population 300 as in the paper. Disputed steps are static options."""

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

    def _check(self, num_dims: int):
        for option, allowed in PRICE_OPTIONS.items():
            if getattr(self, option) not in allowed:
                raise ValueError(f"ModifiedPrice.{option} = {getattr(self, option)!r}; expected one of {allowed}")
        if self.population_size < num_dims + 2:
            raise ValueError(
                f"ModifiedPrice needs population_size >= D + 2 = {num_dims + 2} (n + 1 distinct members to "
                f"reflect and a worst point to replace), got {self.population_size}"
            )

    def initial_set(self, key, num_dims: int, bounds, dtype) -> jax.Array:
        """The initial population ``(m, D)`` in the box."""
        lower, upper = bounds
        if self.initial_population == "halton":
            unit = jnp.asarray(halton_points(self.population_size, num_dims), dtype)
            unit = jnp.mod(unit + jax.random.uniform(key, (num_dims,), dtype), 1.0)
        else:
            unit = jax.random.uniform(key, (self.population_size, num_dims), dtype)
        return lower + (upper - lower) * unit

    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """Run ``num_iterations`` trials inside ``bounds`` (required: the algorithm searches a box)."""
        if bounds is None:
            raise ValueError("ModifiedPrice searches a box: pass bounds=(lower (D,), upper (D,))")
        validate_run_arguments(x0, num_iterations, bounds, self.name)
        x0 = jnp.asarray(x0)
        num_dims = x0.shape[0]
        self._check(num_dims)
        lower, upper = bounds = as_bounds(bounds, x0)
        m = self.population_size
        init_key, key = jax.random.split(key)
        population = self.initial_set(init_key, num_dims, bounds, x0.dtype)
        population = population.at[0].set(jnp.clip(x0, lower, upper))
        values = safe_values(objective(population))
        delta0 = jnp.maximum(values.max() - values.min(), jnp.finfo(x0.dtype).tiny)

        def inside(x):
            return jnp.all((x >= lower) & (x <= upper))

        def step(carry):
            key, population, values, evaluations, done = carry
            key, select_key = jax.random.split(key)
            f_min, f_max = values.min(), values.max()
            spread = f_max - f_min
            scores = jax.random.gumbel(select_key, (m,), x0.dtype)
            if self.selection == "biased":
                ranks = jnp.argsort(jnp.argsort(values))
                scores = scores - jnp.log1p(ranks.astype(x0.dtype))
            _, chosen = jax.lax.top_k(scores, num_dims + 1)
            points, point_values = population[chosen], values[chosen]
            r = jnp.argmax(point_values) if self.reflected == "worst" else 0
            x_r, f_r = points[r], point_values[r]
            phi = self.omega * spread**2 / delta0
            weights = 1.0 / (point_values - f_min + phi)
            if self.centroid == "others":
                weights = weights.at[r].set(0.0)
            eta = weights / weights.sum()
            centroid, f_centroid = matmul(eta, points), matmul(eta, point_values)
            a = 1.0 - jnp.abs(f_r - f_centroid) / (spread + phi)
            trial = jnp.where(f_centroid <= f_r, centroid - a * (x_r - centroid), x_r - a * (centroid - x_r))
            if self.outside == "project":
                trial = jnp.clip(trial, lower, upper)
            trial_ok = inside(trial) & ~done
            f_trial = jnp.where(trial_ok, safe_values(objective(trial[None]))[0], jnp.inf)
            worst = jnp.argmax(values)
            accept = f_trial < f_max
            new_population = population.at[worst].set(jnp.where(accept, trial, population[worst]))
            new_values = values.at[worst].set(jnp.where(accept, f_trial, values[worst]))
            used = trial_ok.astype(jnp.int32)
            if self.quadratic_step:
                _, best3 = jax.lax.top_k(-new_values, 3)
                quad = quadratic_point(new_population[best3], new_values[best3])
                quad_ok = (f_trial < f_min) & inside(quad) & ~done
                f_quad = jnp.where(quad_ok, safe_values(objective(quad[None]))[0], jnp.inf)
                worst = jnp.argmax(new_values)
                accept = f_quad < new_values[worst]
                new_population = new_population.at[worst].set(jnp.where(accept, quad, new_population[worst]))
                new_values = new_values.at[worst].set(jnp.where(accept, f_quad, new_values[worst]))
                used = used + quad_ok.astype(jnp.int32)
            evaluations = evaluations + used
            done = done | (new_values.max() - new_values.min() <= self.tolerance)
            best = jnp.argmin(new_values)
            record = OptimiserHistory(new_values[best], evaluations, new_population[best])
            return (key, new_population, new_values, evaluations, done), record

        carry = (key, population, values, jnp.asarray(m, jnp.int32), jnp.asarray(False))
        (_, population, values, evaluations, _), history = scan_iterations(step, carry, num_iterations)
        best = jnp.argmin(values)
        return make_result(population[best], values[best], evaluations, history)
