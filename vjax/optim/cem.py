"""The Cross-Entropy Method (Rubinstein & Kroese 2004), as used in Ahmadzadeh et al., ICRA 2013, §VI-B.

Each iteration samples ``num_samples`` points from a diagonal Gaussian, keeps the best
``elite_fraction`` of them (10 % in the paper; initial sample 50-400) and refits the Gaussian's mean
and standard deviation to the elites (maximum likelihood). ``smoothing`` < 1 blends the refit with
the old distribution (1 = the plain method). Written here rather than taken from evosax, whose
SimpleES smooths the spread and measures it around the old mean (docs/reference/evosax_notes.md).
With ``bounds`` samples are clipped to the box before evaluation. Non-finite objective values rank
last (they are counted in ``result.status.non_finite``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from vjax.numerics import matmul
from vjax.optim.base import (
    OptimiserHistory,
    all_finite,
    check_hyperparameter,
    check_static_int,
    clip_to_bounds,
    count_non_finite,
    full_precision,
    is_number,
    make_result,
    make_status,
    safe_values,
    scan_iterations,
    update_best,
    validate_run_arguments,
)


@struct.dataclass
class CrossEntropyMethod:
    """CEM with a diagonal Gaussian. ``initial_std``, ``elite_fraction``, ``smoothing`` are leaves."""

    initial_std: float = 0.2
    elite_fraction: float = 0.1
    smoothing: float = 1.0
    min_std: float = 0.0
    num_samples: int = struct.field(pytree_node=False, default=100)
    name: str = struct.field(pytree_node=False, default="CEM")

    def __post_init__(self):
        check_static_int(self.num_samples, "num_samples", self.name, 2)

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.initial_std, "initial_std", self.name, low=0.0)
        check_hyperparameter(self.elite_fraction, "elite_fraction", self.name, low=0.0, high=1.0)
        check_hyperparameter(self.smoothing, "smoothing", self.name, low=0.0, high=1.0)
        check_hyperparameter(self.min_std, "min_std", self.name, low=0.0, low_open=False)
        if is_number(self.elite_fraction) and round(float(self.elite_fraction) * self.num_samples) < 1:
            raise ValueError(f"{self.name}.elite_fraction: expected elite_fraction * num_samples to round to at "
                             f"least 1 elite, got {float(self.elite_fraction)} * {self.num_samples}, which rounds "
                             "to 0 elites")

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """Sample, select the elites, refit; ``num_samples`` evaluations an iteration."""
        self.validate()
        x0, bounds = validate_run_arguments(x0, num_iterations, bounds, self.name, key=key, needs_key=True,
                                            objective=objective, population_sizes=(self.num_samples,))
        num_elites = jnp.clip(jnp.round(self.elite_fraction * self.num_samples), 1, self.num_samples)

        def step(carry):
            key, mean, std, best_x, best_value, evaluations, non_finite = carry
            key, sample_key = jax.random.split(key)
            noise = jax.random.normal(sample_key, (self.num_samples, x0.shape[0]), x0.dtype)
            samples = clip_to_bounds(mean + std * noise, bounds)
            raw = objective(samples)
            values = safe_values(raw)
            ranks = jnp.argsort(jnp.argsort(values))
            weights = (ranks < num_elites).astype(x0.dtype) / num_elites
            elite_mean = matmul(weights, samples)
            elite_std = jnp.sqrt(matmul(weights, jnp.square(samples - elite_mean)))
            mean = self.smoothing * elite_mean + (1 - self.smoothing) * mean
            std = jnp.maximum(self.smoothing * elite_std + (1 - self.smoothing) * std, self.min_std)
            best_x, best_value = update_best(best_x, best_value, samples, values)
            evaluations = evaluations + self.num_samples
            non_finite = non_finite + count_non_finite(raw)
            carry = (key, mean, std, best_x, best_value, evaluations, non_finite)
            return carry, OptimiserHistory(best_value, evaluations, best_x)

        std0 = jnp.broadcast_to(jnp.asarray(self.initial_std, x0.dtype), x0.shape)
        int0 = jnp.asarray(0, jnp.int32)
        carry = (key, x0, std0, x0, jnp.asarray(jnp.inf, x0.dtype), int0, int0)
        (_, mean, std, best_x, best_value, evaluations, non_finite), history = scan_iterations(
            step, carry, num_iterations)
        status = make_status(history, num_iterations * self.num_samples, non_finite,
                             diverged=~all_finite(mean, std))
        return make_result(best_x, best_value, evaluations, history, status)
