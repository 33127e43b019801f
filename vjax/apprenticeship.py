"""Layer 3, apprenticeship: the tuning objective of the RFDM and how tuned systems are compared.

Ahmadzadeh, Kormushev & Caldwell (ICRA 2013) §VI: the 15 parameters of RFDM-2 (6 centres, 6 widths,
3 output constants) are tuned so that the fuzzy system reproduces the tutor's recorded commands,

    J(theta) = 1/2 sum_i (f_RFDM(theta; u_i) - y_i)^2        (eq. 4, with the square the text drops),

and tuned systems are compared by the RMSE between their output surfaces (Table II). ``theta`` is the
flat vector of :func:`vjax.fuzzy.tsk.to_vector` (log-widths, so widths stay positive).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vjax.fuzzy.tsk import RuleBase, TSKParams, from_vector, input_grid, to_vector, tsk_output, validate_inputs


def tuning_objective(rules: RuleBase, inputs, targets):
    """The objective of eq. 4 over a batch of parameter vectors.

    Args:
      rules: the static rule base.
      inputs: ``(N, n)`` recorded RFDM inputs.
      targets: ``(N,)`` the tutor's commands.
    Returns:
      ``objective(theta (P, D)) -> (P,)``, J for each parameter vector.
    """
    x = validate_inputs(inputs, rules.num_inputs, "tuning inputs")
    y = np.asarray(targets)
    if y.shape != (x.shape[0],):
        raise ValueError(f"targets must have shape ({x.shape[0]},) to match the inputs, got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("targets (the tutor's commands) contain NaN or inf")
    x, y = jnp.asarray(x), jnp.asarray(y)

    def single(theta):
        residual = tsk_output(from_vector(theta, rules), rules, x.astype(theta.dtype)) - y.astype(theta.dtype)
        return 0.5 * jnp.sum(jnp.square(residual))

    def objective(thetas):
        return jax.vmap(single)(thetas)

    return objective


def surface_rmse(params_a: TSKParams, params_b: TSKParams, rules: RuleBase, grid) -> jax.Array:
    """RMSE between two systems' output surfaces on a grid ``(G, n)`` (Table II)."""
    return jnp.sqrt(jnp.mean(jnp.square(tsk_output(params_a, rules, grid) - tsk_output(params_b, rules, grid))))


def data_rmse(params: TSKParams, rules: RuleBase, inputs, targets) -> jax.Array:
    """RMSE between a system's output on recorded inputs and the recorded commands (Ref = tutor data)."""
    return jnp.sqrt(jnp.mean(jnp.square(tsk_output(params, rules, inputs) - targets)))


def comparison_grid(rules: RuleBase, points_per_axis: int | None = None) -> jax.Array:
    """The fixed grid over [0, 1]^n on which surfaces are compared (41^2 for 2 inputs, 13^3 for 3)."""
    if points_per_axis is None:
        points_per_axis = 41 if rules.num_inputs == 2 else 13
    return input_grid(rules.num_inputs, points_per_axis)


def parameter_bounds(rules: RuleBase, dtype=jnp.float32):
    """A search box for ``theta``: centres in [-0.5, 1.5], widths in [0.02, 2], outputs in [-1.5, 1.5]."""
    n_sets = sum(rules.num_sets)
    lower = np.concatenate([np.full(n_sets, -0.5), np.full(n_sets, np.log(0.02)), np.full(rules.num_outputs, -1.5)])
    upper = np.concatenate([np.full(n_sets, 1.5), np.full(n_sets, np.log(2.0)), np.full(rules.num_outputs, 1.5)])
    return jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)


def random_initial_guesses(key, base: TSKParams, num: int, centre_std: float = 0.15,
                           log_width_std: float = 0.4, output_std: float = 0.3) -> jax.Array:
    """``num`` random initial guesses ``(num, D)`` around ``base``: Gaussian perturbations of the centres,
    log-widths and outputs with the given standard deviations."""
    theta = to_vector(base)
    n_sets = sum(int(c.shape[0]) for c in base.centres)
    scale = jnp.concatenate([
        jnp.full(n_sets, centre_std), jnp.full(n_sets, log_width_std), jnp.full(base.outputs.shape[0], output_std)
    ]).astype(theta.dtype)
    return theta + scale * jax.random.normal(key, (num, theta.shape[0]), theta.dtype)
