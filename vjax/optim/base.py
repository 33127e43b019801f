"""The one optimiser interface shared by every optimiser in vjax (see ``docs/architecture.md``).

Every optimiser is a ``flax.struct`` dataclass: numeric hyperparameters are pytree leaves (so a sweep
can ``vmap`` over them), structural ones (population sizes, variants) are static fields. Each has one
pure method::

    result = optimiser.run(key, objective, x0, num_iterations, bounds=None)

* ``objective`` maps a batch of flat parameter vectors ``(P, D)`` to values ``(P,)`` and is minimised;
* ``x0`` ``(D,)`` is the initial guess (the mean of a search distribution, a start point, or the
  centre of the initial population when no box is given);
* ``bounds`` is ``None`` or ``(lower (D,), upper (D,))``;
* the whole run is one ``lax.scan`` of ``num_iterations`` steps, so it can be jitted and vmapped over
  keys, initial guesses and hyperparameters;
* ``result`` is an :class:`OptimiserResult`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

Objective = Callable[[jax.Array], jax.Array]
Bounds = tuple[jax.Array, jax.Array] | None


@struct.dataclass
class OptimiserHistory:
    """Per-iteration record of a run.

    Attributes:
      best_value: ``(I,)`` best objective found up to and including each iteration.
      evaluations: ``(I,)`` objective evaluations used so far (a gradient counts as one evaluation).
      best_x: ``(I, D)`` the best point after each iteration (the parameter-convergence figures).
    """

    best_value: jax.Array
    evaluations: jax.Array
    best_x: jax.Array


@struct.dataclass
class OptimiserResult:
    """Outcome of one run: ``best_x (D,)``, ``best_value ()``, ``evaluations ()`` and the history."""

    best_x: jax.Array
    best_value: jax.Array
    evaluations: jax.Array
    history: OptimiserHistory


def make_result(best_x, best_value, evaluations, history: OptimiserHistory) -> OptimiserResult:
    return OptimiserResult(best_x=best_x, best_value=best_value, evaluations=evaluations, history=history)


def clip_to_bounds(x: jax.Array, bounds: Bounds) -> jax.Array:
    """Project onto the box (identity when ``bounds`` is None)."""
    if bounds is None:
        return x
    return jnp.clip(x, bounds[0], bounds[1])


def safe_values(values: jax.Array) -> jax.Array:
    """Replace NaN objective values with +inf so a failed evaluation never becomes the best."""
    return jnp.where(jnp.isnan(values), jnp.inf, values)


def update_best(best_x, best_value, candidates, values):
    """Keep the best of the incumbent and a batch ``candidates (P, D)``, ``values (P,)``."""
    values = safe_values(values)
    i = jnp.argmin(values)
    better = values[i] < best_value
    return jnp.where(better, candidates[i], best_x), jnp.where(better, values[i], best_value)


def validate_run_arguments(x0, num_iterations, bounds=None, name: str = "optimiser") -> None:
    """Plain-Python checks for the public ``run`` arguments (skipped silently for traced values)."""
    if not isinstance(num_iterations, (int, np.integer)) or num_iterations < 1:
        raise ValueError(f"{name}: num_iterations (the budget) must be an integer >= 1, got {num_iterations!r}")
    if isinstance(x0, jax.core.Tracer):
        return
    x = np.asarray(x0)
    if x.ndim != 1 or x.size < 1:
        raise ValueError(f"{name}: x0 must be a flat vector (D,) with D >= 1, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: x0 contains NaN or inf: {x}")
    if bounds is not None:
        if len(bounds) != 2:
            raise ValueError(f"{name}: bounds must be a pair (lower (D,), upper (D,)), got {len(bounds)} items")
        if any(isinstance(b, jax.core.Tracer) for b in bounds):
            return
        lower, upper = (np.broadcast_to(np.asarray(b, dtype=float), x.shape) for b in bounds)
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise ValueError(f"{name}: bounds must be finite")
        if np.any(lower >= upper):
            raise ValueError(f"{name}: every lower bound must be < its upper bound, got {lower} and {upper}")


def as_bounds(bounds, like: jax.Array) -> Bounds:
    """Broadcast ``bounds`` to the shape and dtype of ``like`` (or return None)."""
    if bounds is None:
        return None
    lower, upper = bounds
    return (
        jnp.broadcast_to(jnp.asarray(lower, like.dtype), like.shape),
        jnp.broadcast_to(jnp.asarray(upper, like.dtype), like.shape),
    )


def scan_iterations(step, carry, num_iterations: int):
    """``lax.scan`` a step ``carry -> (carry, history_row)`` for ``num_iterations`` steps."""
    return jax.lax.scan(lambda c, _: step(c), carry, None, length=num_iterations)
