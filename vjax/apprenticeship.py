"""Layer 3, apprenticeship: the tuning objective of the RFDM and how tuned systems are compared.

Ahmadzadeh, Kormushev & Caldwell (ICRA 2013) §VI: the 15 parameters of RFDM-2 (6 centres, 6 widths,
3 output constants) are tuned so that the fuzzy system reproduces the tutor's recorded commands,

    J(theta) = 1/2 sum_i (f_RFDM(theta; u_i) - y_i)^2        (eq. 4, with the square the text drops),

and tuned systems are compared by the RMSE between their output surfaces (Table II). ``theta`` is the
flat vector of :func:`vjax.fuzzy.tsk.to_vector` (log-widths, so widths stay positive).

The layers: the recorded data come from :mod:`vjax.tutor` (layer 3, apprenticeship sessions: the closed
loop of :mod:`vjax.closed_loop` with a tutor's slider as the decision); this module turns them into the
objective that :mod:`vjax.optim` minimises; the tuned RFDM (layer 2, :mod:`vjax.fuzzy`) then runs on the
robot's perception (:mod:`vjax.perception`) in the same closed loop.

A human tutor reacts after a delay, so the command recorded at period k answers the inputs of period
k - L. :func:`estimate_reaction_shift` finds L from the data (the shift that best correlates the
commands with the untuned RFDM, i.e. with the rule base alone) and :func:`align_for_reaction` pairs each
command with the inputs the tutor reacted to. :func:`tutor_floors` measures what no static map of the
inputs can reproduce: the tutor's motor noise and the part of its delayed, smoothed slider that is not
a function of the current inputs.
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


def align_for_reaction(inputs, commands, shift: int):
    """Pair each command with the inputs ``shift`` periods earlier: ``(inputs[:T - shift], commands[shift:])``."""
    inputs, commands = jnp.asarray(inputs), jnp.asarray(commands)
    shift = int(shift)
    if not 0 <= shift < commands.shape[0]:
        raise ValueError(f"shift must be in [0, {commands.shape[0]}) periods, got {shift}")
    if inputs.shape[0] != commands.shape[0]:
        raise ValueError(f"inputs ({inputs.shape[0]} rows) and commands ({commands.shape[0]}) must have the same length")
    return inputs[: inputs.shape[0] - shift], commands[shift:]


def estimate_reaction_shift(inputs, commands, rules: RuleBase, prior: TSKParams, max_shift: int) -> int:
    """The tutor's reaction delay in periods, from the data: the shift L in [0, ``max_shift``] that
    maximises the correlation between ``commands[L:]`` and the ``prior`` system (e.g. the untuned RFDM,
    which encodes only the rule base) on ``inputs[:T - L]``. 0 for a tutor without delay."""
    x = validate_inputs(inputs, rules.num_inputs, "inputs")
    y = np.asarray(commands, dtype=float)
    if y.shape != (x.shape[0],):
        raise ValueError(f"commands must have shape ({x.shape[0]},) to match the inputs, got {y.shape}")
    if not 0 <= int(max_shift) < x.shape[0] // 2:
        raise ValueError(f"max_shift must be in [0, {x.shape[0] // 2}), got {max_shift}")
    f = np.asarray(tsk_output(prior, rules, jnp.asarray(x)), dtype=float)
    scores = []
    for shift in range(int(max_shift) + 1):
        a, b = y[shift:], f[: f.shape[0] - shift]
        scores.append(np.corrcoef(a, b)[0, 1] if np.std(a) > 0 and np.std(b) > 0 else -np.inf)
    return int(np.argmax(scores))


def _rmse(a, b) -> float:
    return float(np.sqrt(np.mean(np.square(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)))))


def tutor_floors(command, command_noise_free, intent, shift: int, mask=None) -> dict:
    """What a tutor's commands ``(T,)`` contain beyond a static function of the current inputs.

    Args:
      command: the recorded slider; command_noise_free: the same without motor noise; intent: the tutor's
        policy on the current inputs (before delay and smoothing); shift: the alignment of
        :func:`align_for_reaction`; mask: optional ``(T,)`` bool, the commands to count (all when None).
    Returns:
      ``motor_noise``: RMSE(command, noise-free command); ``dynamics``: RMSE between the noise-free
      command and the intent of the inputs it is paired with (delay and smoothing); ``total``: RMSE between
      the commands and that intent, the error of an RFDM that reproduced the tutor's policy exactly (not a
      strict lower bound: a fitted map may trade some of the lag error); ``total_unaligned``: the same
      without the alignment; ``shift_periods``.
    """
    command, noise_free, intent = (np.asarray(a, dtype=float) for a in (command, command_noise_free, intent))
    t, shift = command.shape[0], int(shift)
    if noise_free.shape != (t,) or intent.shape != (t,):
        raise ValueError(f"command, command_noise_free and intent must all have shape ({t},), got "
                         f"{noise_free.shape} and {intent.shape}")
    if not 0 <= shift < t:
        raise ValueError(f"shift must be in [0, {t}) periods, got {shift}")
    keep = np.ones(t, bool) if mask is None else np.asarray(mask, bool)
    if keep.shape != (t,) or not keep[shift:].any():
        raise ValueError(f"mask must be a (T,) = ({t},) bool array selecting some commands after the shift")
    later = keep[shift:]  # commands k >= shift, paired with the inputs of k - shift
    return {
        "motor_noise": _rmse(command[keep], noise_free[keep]),
        "dynamics": _rmse(noise_free[shift:][later], intent[: t - shift][later]),
        "total": _rmse(command[shift:][later], intent[: t - shift][later]),
        "total_unaligned": _rmse(command[keep], intent[keep]),
        "shift_periods": shift,
    }
