"""The Cross-Entropy Method (Rubinstein & Kroese 2004), as used in Ahmadzadeh et al., ICRA 2013, §VI-B.

Each iteration samples ``num_samples`` points from a diagonal Gaussian, keeps the best
``elite_fraction`` of them (10 % in the paper; initial sample 50-400) and refits the Gaussian's mean
and standard deviation to the elites (maximum likelihood). ``smoothing`` < 1 blends the refit with
the old distribution (1 = the plain method). Written here rather than taken from evosax, whose
SimpleES smooths the spread and measures it around the old mean (../shared/reference/evosax_notes.md).
With ``bounds`` samples are clipped to the box before evaluation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from vjax.numerics import matmul
from vjax.optim.base import (
    OptimiserHistory,
    as_bounds,
    clip_to_bounds,
    make_result,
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

    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """Sample, select the elites, refit; ``num_samples`` evaluations an iteration."""
        if self.num_samples < 2:
            raise ValueError(f"CEM needs num_samples >= 2, got {self.num_samples}")
        validate_run_arguments(x0, num_iterations, bounds, self.name)
        x0 = jnp.asarray(x0)
        bounds = as_bounds(bounds, x0)
        num_elites = jnp.clip(jnp.round(self.elite_fraction * self.num_samples), 1, self.num_samples)

        def step(carry):
            key, mean, std, best_x, best_value, evaluations = carry
            key, sample_key = jax.random.split(key)
            noise = jax.random.normal(sample_key, (self.num_samples, x0.shape[0]), x0.dtype)
            samples = clip_to_bounds(mean + std * noise, bounds)
            values = safe_values(objective(samples))
            ranks = jnp.argsort(jnp.argsort(values))
            weights = (ranks < num_elites).astype(x0.dtype) / num_elites
            elite_mean = matmul(weights, samples)
            elite_std = jnp.sqrt(matmul(weights, jnp.square(samples - elite_mean)))
            mean = self.smoothing * elite_mean + (1 - self.smoothing) * mean
            std = jnp.maximum(self.smoothing * elite_std + (1 - self.smoothing) * std, self.min_std)
            best_x, best_value = update_best(best_x, best_value, samples, values)
            evaluations = evaluations + self.num_samples
            return (key, mean, std, best_x, best_value, evaluations), OptimiserHistory(best_value, evaluations, best_x)

        std0 = jnp.broadcast_to(jnp.asarray(self.initial_std, x0.dtype), x0.shape)
        carry = (key, x0, std0, x0, jnp.asarray(jnp.inf, x0.dtype), jnp.asarray(0, jnp.int32))
        (_, _, _, best_x, best_value, evaluations), history = scan_iterations(step, carry, num_iterations)
        return make_result(best_x, best_value, evaluations, history)
