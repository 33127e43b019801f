"""Gradient descent with exact gradients (Ahmadzadeh et al., ICRA 2013, §VI-A, eq. 3-5).

``method="sgd"`` is the paper's plain update theta <- theta - alpha grad J (eq. 3); ``method="adam"``
is Adam (Kingma & Ba 2015) through optax. The gradient is ``jax.grad`` of the objective, i.e. the
chain rule of eq. 5 carried out exactly by automatic differentiation. With ``bounds`` the step is
projected onto the box (projected gradient descent).

Non-finite values. When the value or the gradient at the current point is not finite, or a step would
give a non-finite point, that step is not taken: the iterate goes back to the last point whose value
and gradient were finite and the step from there is halved (and stays halved), so that a step into a
region where the objective fails is retried shorter instead of ending the search. Each such step is
counted in ``result.status.skipped_steps`` and sets ``status.diverged``; a start whose own gradient is
not finite leaves nothing to step from, and every step is then reported as skipped.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from vjax.optim.base import (
    OptimiserHistory,
    all_finite,
    check_choice,
    check_hyperparameter,
    clip_to_bounds,
    count_non_finite,
    full_precision,
    make_result,
    make_status,
    safe_values,
    scan_iterations,
    update_best,
    validate_run_arguments,
)

GD_METHODS = ("sgd", "adam")


@struct.dataclass
class GradientDescent:
    """Gradient descent. ``learning_rate`` (alpha of eq. 3, > 0) is a pytree leaf: vmap over it to sweep."""

    learning_rate: float = 1e-3
    method: str = struct.field(pytree_node=False, default="sgd")
    name: str = struct.field(pytree_node=False, default="GD")

    def __post_init__(self):
        check_choice(self.method, "method", self.name, GD_METHODS)

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.learning_rate, "learning_rate", self.name, low=0.0)

    def transform(self) -> optax.GradientTransformation:
        if self.method == "sgd":
            return optax.sgd(self.learning_rate)
        return optax.adam(self.learning_rate)

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """Run ``num_iterations`` gradient steps from ``x0 (D,)``; one evaluation (value + gradient) a step.

        ``key`` is unused (GD is deterministic) and may be None; it is kept for the shared interface.
        """
        del key
        self.validate()
        x0, bounds = validate_run_arguments(x0, num_iterations, bounds, self.name, objective=objective,
                                            population_sizes=(1,))
        tx = self.transform()
        value_and_grad = jax.value_and_grad(lambda x: objective(x[None])[0])
        zero = jnp.zeros_like(x0)

        def step(carry):
            x, opt_state, good, scale, best_x, best_value, evaluations, non_finite, skipped = carry
            value, grad = value_and_grad(x)
            ok = all_finite(value, grad)
            best_x, best_value = update_best(best_x, best_value, x[None], value[None])
            # step from here if value and gradient are finite, else from the last point where they were
            good_x, good_grad, good_state = good
            base_x = jnp.where(ok, x, good_x)
            base_grad = jnp.where(ok, grad, good_grad)
            base_state = jax.tree.map(lambda a, b: jnp.where(ok, a, b), opt_state, good_state)
            scale = jnp.where(ok, scale, 0.5 * scale)
            updates, new_state = tx.update(base_grad, base_state, base_x)
            new_x = clip_to_bounds(base_x + scale * updates, bounds)
            moved = all_finite(new_x)
            new_x = jnp.where(moved, new_x, base_x)
            scale = jnp.where(moved, scale, 0.5 * scale)
            new_state = jax.tree.map(lambda a, b: jnp.where(moved, a, b), new_state, base_state)
            good = (base_x, base_grad, base_state)
            evaluations = evaluations + 1
            non_finite = non_finite + count_non_finite(value[None])
            skipped = skipped + (~(ok & moved)).astype(jnp.int32)
            carry = (new_x, new_state, good, scale, best_x, best_value, evaluations, non_finite, skipped)
            return carry, OptimiserHistory(best_value, evaluations, best_x)

        x0 = clip_to_bounds(x0, bounds)
        state0 = tx.init(x0)
        int0 = jnp.asarray(0, jnp.int32)
        carry = (x0, state0, (x0, zero, state0), jnp.asarray(1.0, x0.dtype), x0,
                 jnp.asarray(jnp.inf, x0.dtype), int0, int0, int0)
        (x, _, _, _, best_x, best_value, evaluations, non_finite, skipped), history = scan_iterations(
            step, carry, num_iterations)
        # the last step's point has not been evaluated yet
        final_value = objective(x[None])
        non_finite = non_finite + count_non_finite(final_value)
        best_x, best_value = update_best(best_x, best_value, x[None], safe_values(final_value))
        status = make_status(history, num_iterations + 1, non_finite, diverged=skipped > 0, skipped_steps=skipped)
        return make_result(best_x, best_value, evaluations + 1, history, status)
