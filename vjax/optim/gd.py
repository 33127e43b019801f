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
not finite leaves nothing to step from, and every step is then reported as skipped. (With the Armijo
rule below, a trial point whose value is not finite is simply rejected by the line search; a step is
skipped, and the next search halved, only when the accepted point's gradient is not finite.)

Step rules (``step_rule``, ``method="sgd"`` only). ``"fixed"`` is eq. 3 with ``alpha = learning_rate`` at
every step. ``"armijo"`` is the same update, theta <- P(theta - alpha_k grad J(theta)) (P the projection
onto ``bounds``, the identity without), with ``alpha_k`` chosen at each step by a backtracking line
search: the first trial is ``min(step_growth * alpha_{k-1}, max_step)`` (``min(learning_rate, max_step)``
at the first step), and the trial is multiplied by ``backtrack_factor`` until the Armijo sufficient-
decrease condition along the projection arc holds::

    J(P(theta - alpha g)) <= J(theta) + sufficient_decrease * g . (P(theta - alpha g) - theta)

(Nocedal & Wright, *Numerical Optimization*, 2nd ed. 2006, eq. 3.4 and Algorithm 3.1; for the box,
Bertsekas, *Nonlinear Programming*, 2nd ed. 1999, §2.3, the Armijo rule along the projection arc). The
direction is always -grad J, so this is still the paper's eq. 3, with its learning rate picked by a
rule instead of by hand; ``max_step = 1`` keeps alpha in the paper's range [0, 1]. Since
``g . (P(theta - alpha g) - theta) <= 0``, every accepted step decreases J: the iterates' values are
monotone. When ``max_backtracks`` trials all fail (at a stationary point, or where float rounding hides
the decrease) the iterate stays and the next search starts from the last (shortest) trial times
``step_growth``. A trial whose value is not finite is an ordinary rejection (counted in
``status.non_finite``, not a skipped step). Cost per step: one value and gradient at the new iterate
plus one value per trial, all counted in ``evaluations``; the budget is ``1 + num_iterations *
(max_backtracks + 2)``. The search is a ``lax.while_loop`` (jit and vmap work; reverse-mode
differentiation through ``run`` does not, unlike the fixed rule's scan).

Why a rule: with J summed over N samples its curvature grows with N and changes along the path, and
a fixed alpha above 2 / L (L the largest Hessian eigenvalue) makes the iterates oscillate in the
steepest direction instead of converging. On the RFDM-2 objective of the simulated human tutor's
session (N = 4800) the hand-set alpha = 1 / N is above 2 / L (0.65 / N to 0.78 / N at its iterates 300 to 15000), while
the Armijo steps follow the curvature (docs/benchmarks.md, issue 16).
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
    check_static_int,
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
STEP_RULES = ("fixed", "armijo")


@struct.dataclass
class GradientDescent:
    """Gradient descent. ``learning_rate`` (alpha of eq. 3, > 0) is a pytree leaf: vmap over it to sweep.

    ``step_rule="fixed"`` (default) takes alpha = ``learning_rate`` at every step; ``"armijo"`` (plain GD,
    ``method="sgd"`` only) picks alpha at each step by the backtracking line search of the module
    docstring, with ``learning_rate`` as the first trial step. The line search's numeric settings are
    leaves too: ``sufficient_decrease`` (c of the Armijo condition, in (0, 1)), ``backtrack_factor``
    (in (0, 1)), ``step_growth`` (>= 1: the next search starts at growth x the last accepted step) and
    ``max_step`` (> 0; 1 is the top of the paper's alpha in [0, 1]); ``max_backtracks`` (static, >= 1)
    bounds the trials of one step.
    """

    learning_rate: float = 1e-3
    method: str = struct.field(pytree_node=False, default="sgd")
    name: str = struct.field(pytree_node=False, default="GD")
    step_rule: str = struct.field(pytree_node=False, default="fixed")
    sufficient_decrease: float = 1e-4
    backtrack_factor: float = 0.5
    step_growth: float = 2.0
    max_step: float = 1.0
    max_backtracks: int = struct.field(pytree_node=False, default=30)

    def __post_init__(self):
        check_choice(self.method, "method", self.name, GD_METHODS)
        check_choice(self.step_rule, "step_rule", self.name, STEP_RULES)
        if self.step_rule == "armijo" and self.method != "sgd":
            raise ValueError(f"{self.name}.step_rule: expected 'fixed' with method={self.method!r} (the Armijo line "
                             "search is along -grad J, eq. 3: method='sgd'), got 'armijo'")
        check_static_int(self.max_backtracks, "max_backtracks", self.name, 1)

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.learning_rate, "learning_rate", self.name, low=0.0)
        if self.step_rule == "armijo":
            check_hyperparameter(self.sufficient_decrease, "sufficient_decrease", self.name, low=0.0, high=1.0,
                                 high_open=True)
            check_hyperparameter(self.backtrack_factor, "backtrack_factor", self.name, low=0.0, high=1.0,
                                 high_open=True)
            check_hyperparameter(self.step_growth, "step_growth", self.name, low=1.0, low_open=False)
            check_hyperparameter(self.max_step, "max_step", self.name, low=0.0)

    def transform(self) -> optax.GradientTransformation:
        if self.method == "sgd":
            return optax.sgd(self.learning_rate)
        return optax.adam(self.learning_rate)

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """Run ``num_iterations`` gradient steps from ``x0 (D,)``; one evaluation (value + gradient) a step
        with the fixed rule, that plus one value per line-search trial with ``step_rule="armijo"``.

        ``key`` is unused (GD is deterministic) and may be None; it is kept for the shared interface.
        """
        del key
        self.validate()
        x0, bounds = validate_run_arguments(x0, num_iterations, bounds, self.name, objective=objective,
                                            population_sizes=(1,))
        if self.step_rule == "armijo":
            return self._run_armijo(objective, x0, num_iterations, bounds)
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

    def _run_armijo(self, objective, x0, num_iterations: int, bounds):
        """Plain GD (eq. 3) with the Armijo backtracking step of the module docstring; ``x0`` validated."""
        value = lambda x: objective(x[None])[0]  # noqa: E731
        value_and_grad = jax.value_and_grad(value)
        dtype = x0.dtype
        c = jnp.asarray(self.sufficient_decrease, dtype)
        shrink = jnp.asarray(self.backtrack_factor, dtype)
        growth = jnp.asarray(self.step_growth, dtype)
        max_step = jnp.asarray(self.max_step, dtype)
        max_trials = self.max_backtracks + 1

        def line_search(x, v, g, first):
            """Trials first, first * shrink, ...: (accepted?, new point, its value, last trial, trials, NaNs)."""

            def trial(alpha):
                x_new = clip_to_bounds(x - alpha * g, bounds)
                v_new = value(x_new)
                ok = all_finite(v_new, x_new) & (v_new <= v + c * jnp.vdot(g, x_new - x))
                return x_new, v_new, ok

            def cond(state):
                _, _, _, ok, n, _ = state
                return ~ok & (n < max_trials)

            def body(state):
                alpha, _, _, _, n, bad = state
                alpha = alpha * shrink
                x_new, v_new, ok = trial(alpha)
                return alpha, x_new, v_new, ok, n + 1, bad + count_non_finite(v_new[None])

            x_new, v_new, ok = trial(first)
            state = (first, x_new, v_new, ok, jnp.asarray(1, jnp.int32), count_non_finite(v_new[None]))
            alpha, x_new, v_new, ok, n, bad = jax.lax.while_loop(cond, body, state)
            return ok, x_new, v_new, alpha, n, bad

        def step(carry):
            x, v, g, ok, alpha, best_x, best_value, evaluations, non_finite, skipped = carry
            # ok is False only when the start's value or gradient is not finite: nothing to step from
            first = jnp.minimum(alpha, max_step)
            accepted, x_try, _, last, trials, bad = line_search(x, v, g, first)
            accepted = accepted & ok
            x_new = jnp.where(accepted, x_try, x)
            v_new, g_new = value_and_grad(x_new)
            good = all_finite(v_new, g_new)
            # a new point whose gradient is not finite: stay, and search shorter from here next time
            keep = accepted & good
            next_alpha = jnp.where(accepted, jnp.where(good, last * growth, 0.5 * last), last * growth)
            x, v, g = (jnp.where(keep, x_new, x), jnp.where(keep, v_new, v), jnp.where(keep, g_new, g))
            best_x, best_value = update_best(best_x, best_value, x_new[None], v_new[None])
            evaluations = evaluations + trials + 1
            non_finite = non_finite + bad + count_non_finite(v_new[None])
            skipped = skipped + (~ok | (accepted & ~good)).astype(jnp.int32)
            carry = (x, v, g, ok, next_alpha, best_x, best_value, evaluations, non_finite, skipped)
            return carry, OptimiserHistory(best_value, evaluations, best_x)

        x0 = clip_to_bounds(x0, bounds)
        v0, g0 = value_and_grad(x0)
        ok0 = all_finite(v0, g0)
        best_x, best_value = update_best(x0, jnp.asarray(jnp.inf, dtype), x0[None], v0[None])
        int0 = jnp.asarray(0, jnp.int32)
        carry = (x0, v0, g0, ok0, jnp.asarray(self.learning_rate, dtype), best_x, best_value,
                 jnp.asarray(1, jnp.int32), count_non_finite(v0[None]), int0)
        carry, history = scan_iterations(step, carry, num_iterations)
        best_x, best_value, evaluations, non_finite, skipped = carry[5:]
        budget = 1 + num_iterations * (self.max_backtracks + 2)
        status = make_status(history, budget, non_finite, diverged=skipped > 0, skipped_steps=skipped)
        return make_result(best_x, best_value, evaluations, history, status)
