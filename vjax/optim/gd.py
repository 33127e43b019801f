"""Gradient descent with exact gradients (Ahmadzadeh et al., ICRA 2013, §VI-A, eq. 3-5).

``method="sgd"`` is the paper's plain update theta <- theta - alpha grad J (eq. 3); ``method="adam"``
is Adam (Kingma & Ba 2015) through optax. The gradient is ``jax.grad`` of the objective, i.e. the
chain rule of eq. 5 carried out exactly by automatic differentiation. With ``bounds`` the step is
projected onto the box (projected gradient descent).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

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

GD_METHODS = ("sgd", "adam")


@struct.dataclass
class GradientDescent:
    """Gradient descent. ``learning_rate`` (alpha of eq. 3) is a pytree leaf: vmap over it to sweep."""

    learning_rate: float = 1e-3
    method: str = struct.field(pytree_node=False, default="sgd")
    name: str = struct.field(pytree_node=False, default="GD")

    def transform(self) -> optax.GradientTransformation:
        if self.method == "sgd":
            return optax.sgd(self.learning_rate)
        if self.method == "adam":
            return optax.adam(self.learning_rate)
        raise ValueError(f"unknown gradient-descent method {self.method!r}; expected one of {GD_METHODS}")

    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """Run ``num_iterations`` gradient steps from ``x0 (D,)``; one evaluation (value + gradient) a step.

        ``key`` is unused (GD is deterministic) but kept for the shared interface.
        """
        del key
        validate_run_arguments(x0, num_iterations, bounds, self.name)
        x0 = jnp.asarray(x0)
        bounds = as_bounds(bounds, x0)
        tx = self.transform()
        value_and_grad = jax.value_and_grad(lambda x: objective(x[None])[0])

        def step(carry):
            x, opt_state, best_x, best_value, evaluations = carry
            value, grad = value_and_grad(x)
            best_x, best_value = update_best(best_x, best_value, x[None], value[None])
            updates, opt_state = tx.update(grad, opt_state, x)
            x = clip_to_bounds(optax.apply_updates(x, updates), bounds)
            evaluations = evaluations + 1
            return (x, opt_state, best_x, best_value, evaluations), OptimiserHistory(best_value, evaluations, best_x)

        x0 = clip_to_bounds(x0, bounds)
        carry = (x0, tx.init(x0), x0, jnp.asarray(jnp.inf, x0.dtype), jnp.asarray(0, jnp.int32))
        (x, _, best_x, best_value, evaluations), history = scan_iterations(step, carry, num_iterations)
        # the last step's point has not been evaluated yet
        final_value = safe_values(objective(x[None]))
        best_x, best_value = update_best(best_x, best_value, x[None], final_value)
        return make_result(best_x, best_value, evaluations + 1, history)
