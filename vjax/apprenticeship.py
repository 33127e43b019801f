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

Reaction-time alignment (learning the tutor's decision, not its reaction). A person at the slider
answers what they saw after a reaction delay of L periods and moves the slider smoothly, so the
recorded command is, up to motor noise,

    c_k = F_a[g(u)]_(k - L),   F_a: s_j = s_(j-1) + a (x_j - s_(j-1)), s_(-1) = 0   (first-order lag),

with ``g`` the tutor's decision on the inputs ``u`` and ``a = 1 - exp(-dt / tau)``. Fitting a static
map to ``(u_k, c_k)`` makes the RFDM inherit the reaction (an RMSE floor of ~0.29 for the simulated
human of :mod:`vjax.tutor`). :func:`estimate_reaction_delay` estimates ``L`` and ``tau`` from the
recording alone (inputs and commands; never from a simulator's settings): for every candidate
``(L, tau)`` it fits, by linear least squares, a nonparametric static map (a piecewise-linear lookup
table on a grid over [0, 1]^n) passed through that response to the commands, and keeps the candidate
with the smallest residual (the Wiener-model output-error criterion of system identification; vmapped
over delays, each fit a closed-form solve). :func:`align_session` then pairs each command with the
inputs ``L`` periods earlier, and the smoothing stays in the model, not in the data: with
``smoothing`` the objective (:func:`tuning_objective`) compares ``F_a[f_RFDM(u)]`` with the aligned
commands, so the tuned RFDM is the tutor's decision ``g`` and the lag lives only in the tutor model
used for fitting. (Inverting the lag on the commands instead, ``(c_k - (1 - a) c_(k-1)) / a``, would
amplify the motor noise ``sigma`` to ``sigma sqrt(1 + (1 - a)^2) / a``, 3 sigma for the simulated
human; :func:`tutor_floors` reports that floor too.) The earlier :func:`estimate_reaction_shift` (the
shift best correlated with a prior RFDM) and :func:`align_for_reaction` (arrays instead of a session)
remain.

:func:`tutor_floors` measures what the tuned RFDM cannot remove: the tutor's own policy used as an
RFDM, against the raw commands, the delay-aligned commands and through the estimated response.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from vjax import numerics
from vjax.fuzzy.tsk import RuleBase, TSKParams, from_vector, input_grid, to_vector, tsk_output, validate_inputs
from vjax.tutor import TutorSession, validate_session
from vjax.validation import check_instance, check_int, check_real, check_real_array


def tuning_objective(rules: RuleBase, inputs, targets, smoothing: float | None = None):
    """The objective of eq. 4 over a batch of parameter vectors.

    Args:
      rules: the static rule base.
      inputs: ``(N, n)`` recorded RFDM inputs, consecutive periods (aligned with :func:`align_session`).
      targets: ``(N,)`` the tutor's commands.
      smoothing: None (eq. 4 as printed) or the tutor's first-order lag factor ``a`` in (0, 1]
        (:class:`ReactionEstimate`): then ``J = 1/2 sum_k (F_a[f_RFDM(theta; u)]_k - y_k)^2``, the RFDM's
        decisions passed through the tutor's slider dynamics (:func:`first_order_lag`) before they are
        compared with the commands (a = 1 is eq. 4).
    Returns:
      ``objective(theta (P, D)) -> (P,)``, J for each parameter vector.
    """
    smoothing = _check_smoothing(smoothing)
    x = validate_inputs(inputs, rules.num_inputs, "tuning inputs")
    y = np.asarray(targets)
    if y.shape != (x.shape[0],):
        raise ValueError(f"targets must have shape ({x.shape[0]},) to match the inputs, got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("targets (the tutor's commands) contain NaN or inf")
    x, y = jnp.asarray(x), jnp.asarray(y)

    def single(theta):
        output = tsk_output(from_vector(theta, rules), rules, x.astype(theta.dtype))
        if smoothing is not None:
            output = first_order_lag(output, smoothing)
        residual = output - y.astype(theta.dtype)
        return 0.5 * jnp.sum(jnp.square(residual))

    def objective(thetas):
        return jax.vmap(single)(thetas)

    return objective


def surface_rmse(params_a: TSKParams, params_b: TSKParams, rules: RuleBase, grid) -> jax.Array:
    """RMSE between two systems' output surfaces on a grid ``(G, n)`` (Table II)."""
    return jnp.sqrt(jnp.mean(jnp.square(tsk_output(params_a, rules, grid) - tsk_output(params_b, rules, grid))))


def data_rmse(params: TSKParams, rules: RuleBase, inputs, targets, smoothing: float | None = None) -> jax.Array:
    """RMSE between a system's output on recorded inputs ``(N, n)`` and the recorded commands ``(N,)``
    (Ref = tutor data); with ``smoothing`` (the lag factor ``a``) the output first goes through
    :func:`first_order_lag`, as in :func:`tuning_objective`."""
    smoothing = _check_smoothing(smoothing)
    output = tsk_output(params, rules, inputs)
    if smoothing is not None:
        output = first_order_lag(output, smoothing)
    return jnp.sqrt(jnp.mean(jnp.square(output - targets)))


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


def smoothing_factor(smoothing_time_s: float, dt_s: float) -> float:
    """The first-order lag factor ``a = 1 - exp(-dt / tau)`` of a smoothing time ``tau`` [s] (1 for tau = 0,
    no smoothing); the same rule as :func:`vjax.tutor.human_tutor`."""
    tau = check_real("smoothing_time_s", smoothing_time_s, 0.0)
    dt = check_real("dt_s", dt_s, 0.0, lo_open=True)
    return 1.0 if tau == 0 else 1.0 - math.exp(-dt / tau)


def _check_smoothing(smoothing):
    if smoothing is None:
        return None
    return check_real("smoothing", smoothing, 0.0, 1.0, lo_open=True, what="the first-order lag factor a")


def first_order_lag(x, smoothing) -> jax.Array:
    """The slider's first-order lag along axis 0: ``s_k = s_(k-1) + a (x_k - s_(k-1))``, ``s_(-1) = 0``.

    Args:
      x: ``(T, ...)`` a signal per period (any trailing shape: one filter per column).
      smoothing: the factor ``a`` in (0, 1] (1: ``s = x``), a Python number or a traced scalar.
    Returns:
      ``(T, ...)``, exact (a parallel ``lax.associative_scan`` of the affine recurrence, O(log T) deep).
    """
    x = jnp.asarray(x)
    return _first_order_lag(x, jnp.asarray(smoothing, x.dtype))


@jax.jit
def _first_order_lag(x, a):
    decay = jnp.broadcast_to(1.0 - a, x.shape[:1] + (1,) * (x.ndim - 1))

    def combine(left, right):
        return left[0] * right[0], right[0] * left[1] + right[1]

    return jax.lax.associative_scan(combine, (decay, a * x))[1]


def hat_basis(inputs, knots_per_input: int) -> jax.Array:
    """Tensor-product piecewise-linear (hat) functions on a regular grid over [0, 1]^n: ``(T, K^n)``.

    Row k holds the multilinear interpolation weights of ``inputs[k]`` (clipped to [0, 1]) on the
    ``K = knots_per_input`` knots per input, so ``basis @ table`` is a lookup table (a static map of the
    inputs) and each row sums to 1."""
    u = jnp.clip(jnp.asarray(inputs), 0.0, 1.0)
    knots = jnp.linspace(0.0, 1.0, knots_per_input, dtype=u.dtype)
    hats = jnp.maximum(0.0, 1.0 - jnp.abs(u[:, :, None] - knots) * (knots_per_input - 1))  # (T, n, K)
    basis = hats[:, 0, :]
    for j in range(1, u.shape[1]):
        basis = (basis[:, :, None] * hats[:, j, None, :]).reshape(u.shape[0], -1)
    return basis


DEFAULT_SMOOTHING_TIMES_S = tuple(round(0.025 * i, 6) for i in range(21))  # 0 to 0.5 s
DEFAULT_KNOTS = {1: 17, 2: 9, 3: 6}


@dataclasses.dataclass(frozen=True)
class ReactionEstimate:
    """The tutor's reaction estimated from a recording (:func:`estimate_reaction_delay`).

    Attributes:
      delay_steps: the reaction delay L [periods]; smoothing_time_s: the slider's time constant tau [s]
        (0: none); dt_s: the period [s].
      criterion: ``(S, L_max + 1)`` residual RMSE of the best static map through each candidate response
        (rows: ``smoothing_times_s``, columns: delays 0..L_max periods).
      smoothing_times_s: the candidate tau values [s].
    """

    delay_steps: int
    smoothing_time_s: float
    dt_s: float
    criterion: np.ndarray
    smoothing_times_s: tuple

    @property
    def delay_s(self) -> float:
        return self.delay_steps * self.dt_s

    @property
    def smoothing(self) -> float | None:
        """The lag factor ``a`` for :func:`tuning_objective` (None without smoothing)."""
        return None if self.smoothing_time_s == 0 else smoothing_factor(self.smoothing_time_s, self.dt_s)

    @property
    def residual_rmse(self) -> float:
        """The criterion at the estimate: what the best lookup table through the response leaves."""
        return float(self.criterion[self.smoothing_times_s.index(self.smoothing_time_s), self.delay_steps])


def session_period(session: TutorSession) -> float:
    """The session's period [s] from ``time_s`` (which must be uniformly spaced)."""
    time = np.asarray(session.time_s, dtype=float)
    if time.shape[0] < 2:
        raise ValueError(f"session.time_s: expected at least 2 periods, got {time.shape[0]}")
    steps = np.diff(time)
    dt = float(np.mean(steps))
    if not (dt > 0 and np.allclose(steps, dt, rtol=1e-3, atol=1e-6)):
        raise ValueError(f"session.time_s: expected uniformly increasing times, got steps from {steps.min()} "
                         f"to {steps.max()} s")
    return dt


def estimate_reaction_delay(session: TutorSession, max_delay_s: float = 1.0,
                            smoothing_times_s=DEFAULT_SMOOTHING_TIMES_S, knots_per_input: int | None = None,
                            delay_steps=None) -> ReactionEstimate:
    """The tutor's reaction delay (and slider smoothing) from the recorded inputs and commands alone.

    For every candidate delay L (0 to ``max_delay_s``, whole periods) and smoothing time tau, the model
    ``c_k = F_a[m(u)]_(k-L)`` (module docstring) is fitted by linear least squares, ``m`` a
    piecewise-linear lookup table (:func:`hat_basis`, ``knots_per_input`` knots per input: 9 for 2
    inputs, 6 for 3) and ``F_a`` the lag of tau (:func:`first_order_lag`, linear, so it is applied to
    the basis); the candidate with the smallest residual RMSE wins (ties: the smaller tau, then the
    smaller L). Every candidate is scored on the same commands ``c[L_max:]``. Nothing is taken from a
    simulator's settings; for a tutor without delay or smoothing the estimate is (0, 0).

    Args:
      session: a recorded :class:`vjax.tutor.TutorSession` (``inputs`` in [0, 1]).
      max_delay_s: the largest delay tried [s] (at most a quarter of the session).
      smoothing_times_s: candidate tau [s] (>= 0; ``(0.0,)``: delay only, a pure shift).
      knots_per_input: the lookup table's resolution (>= 2).
      delay_steps: optional candidate delays [periods] instead of 0..``max_delay_s`` (e.g. one fixed delay).
    Returns:
      a :class:`ReactionEstimate`.
    """
    check_instance("session", session, TutorSession)
    validate_session(session)
    dt = session_period(session)
    x = jnp.asarray(session.inputs)
    y_all = jnp.asarray(session.command, x.dtype)
    t, n = x.shape
    max_delay_s = check_real("max_delay_s", max_delay_s, 0.0)
    max_steps = int(round(max_delay_s / dt))
    if delay_steps is None:
        delays = np.arange(max_steps + 1)
    else:
        delays = np.asarray([check_int("delay_steps", int(d) if isinstance(d, np.integer) else d, 0)
                             for d in np.atleast_1d(delay_steps).tolist()])
        if delays.size == 0:
            raise ValueError("delay_steps: expected at least one candidate delay, got none")
        max_steps = int(delays.max())
    if not max_steps <= t // 4:
        raise ValueError(f"max_delay_s / delay_steps: the largest delay ({max_steps} periods) must be at most a "
                         f"quarter of the session ({t} periods)")
    taus = tuple(float(v) for v in np.atleast_1d(np.asarray(smoothing_times_s, dtype=float)))
    check_real_array("smoothing_times_s", np.asarray(taus), 0.0)
    if len(taus) == 0:
        raise ValueError("smoothing_times_s: expected at least one candidate, got none")
    knots = DEFAULT_KNOTS.get(n, 4) if knots_per_input is None else check_int("knots_per_input", knots_per_input, 2)
    factors = jnp.asarray([smoothing_factor(tau, dt) for tau in taus], x.dtype)
    basis = hat_basis(x, knots)
    criterion = np.asarray(_reaction_criterion(basis, y_all, factors, jnp.asarray(delays), max_steps))
    full = np.full((len(taus), max_steps + 1), np.inf)
    full[:, delays] = criterion
    if not np.isfinite(criterion).all():
        raise ValueError("estimate_reaction_delay: the least-squares criterion is not finite (degenerate inputs?)")
    i, j = np.unravel_index(int(np.argmin(full)), full.shape)  # first minimum: smaller tau, then smaller L
    return ReactionEstimate(delay_steps=int(j), smoothing_time_s=taus[i], dt_s=dt, criterion=full,
                            smoothing_times_s=taus)


@functools.partial(jax.jit, static_argnums=4)
def _reaction_criterion(basis, commands, factors, delays, max_steps: int):
    """``(S, len(delays))`` residual RMSE of the least-squares lookup table through each response."""
    t, b = basis.shape
    rows = t - max_steps
    target = commands[max_steps:]
    eye = jnp.eye(b, dtype=basis.dtype)

    def per_factor(a):
        filtered = first_order_lag(basis, a)  # (T, B)
        gram = numerics.matmul(filtered.T, filtered)
        first, last = filtered[:max_steps], filtered[t - max_steps:][::-1]  # (L_max, B) each
        outer = jnp.einsum("ti,tj->tij", jnp.concatenate([first, last]), jnp.concatenate([first, last]),
                           precision=numerics.HIGHEST)
        zero = jnp.zeros((1, b, b), basis.dtype)
        head = jnp.concatenate([zero, jnp.cumsum(outer[:max_steps], 0)])  # sums of the first m rows
        tail = jnp.concatenate([zero, jnp.cumsum(outer[max_steps:], 0)])  # sums of the last m rows

        def per_delay(d):
            start = max_steps - d  # rows [start, start + rows) pair with commands [max_steps, T)
            design = jax.lax.dynamic_slice_in_dim(filtered, start, rows)
            g = gram - head[start] - tail[d]
            ridge = 1e-4 * jnp.trace(g) / b + 1e-12
            coef = jax.scipy.linalg.solve(g + ridge * eye, numerics.matmul(design.T, target), assume_a="pos")
            residual = numerics.matmul(design, coef) - target
            return jnp.sqrt(jnp.mean(jnp.square(residual)))

        return jax.vmap(per_delay)(delays)

    return jax.lax.map(per_factor, factors)


def align_session(session: TutorSession, delay_steps: int) -> TutorSession:
    """The session with each command paired with the inputs ``delay_steps`` periods earlier.

    Row k of the result holds what was perceived in period k (``time_s``, ``inputs``, ``intent``, the
    world and the decision applied then) and the command recorded in period k + L (``command``,
    ``command_noise_free``): ``T - L`` rows; L = 0 returns the session unchanged.
    """
    check_instance("session", session, TutorSession)
    validate_session(session)
    t = int(np.asarray(session.command).shape[0])
    delay = check_int("delay_steps", int(delay_steps) if isinstance(delay_steps, np.integer) else delay_steps, 0,
                      "the reaction delay in periods")
    if delay >= t:
        raise ValueError(f"delay_steps: expected fewer periods than the session's {t}, got {delay}")
    fields = {f.name: getattr(session, f.name) for f in dataclasses.fields(TutorSession)}
    later = ("command", "command_noise_free")
    for name, value in fields.items():
        if np.shape(value)[:1] != (t,):
            raise ValueError(f"session.{name}: expected {t} periods along axis 0, got shape {np.shape(value)}")
    return TutorSession(**{name: (value[delay:] if name in later else value[: t - delay])
                           for name, value in fields.items()})


def _rmse(a, b) -> float:
    return float(np.sqrt(np.mean(np.square(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)))))


def _lag_np(x: np.ndarray, a: float) -> np.ndarray:
    out, state = np.empty_like(x), 0.0
    for k, value in enumerate(x):
        state = state + a * (value - state)
        out[k] = state
    return out


def tutor_floors(command, command_noise_free, intent, shift: int, mask=None, smoothing: float | None = None) -> dict:
    """What a tutor's commands ``(T,)`` contain beyond a static function of the inputs.

    Args:
      command: the recorded slider; command_noise_free: the same without motor noise; intent: the tutor's
        policy on the current inputs (before delay and smoothing); shift: the reaction delay L [periods]
        (:func:`align_session`); mask: optional ``(T,)`` bool, the commands to count (all when None);
        smoothing: optional lag factor ``a`` of the tutor's slider (:class:`ReactionEstimate`).
    Returns:
      ``motor_noise``: RMSE(command, noise-free command); ``dynamics``: RMSE between the noise-free
      command and the intent of the inputs it is paired with (delay and smoothing); ``total``: RMSE between
      the commands and that intent, the error of an RFDM that reproduced the tutor's policy exactly (not a
      strict lower bound: a fitted map may trade some of the lag error), delay-aligned; ``total_raw`` (=
      ``total_unaligned``): the same without the alignment; ``shift_periods``. With ``smoothing`` also
      ``total_response`` / ``dynamics_response``: the same through the lag, ``F_a[intent]`` against the
      delay-aligned (noise-free) commands, and ``total_inverse``: the intent against the commands with
      the lag inverted, ``(c_k - (1 - a) c_(k-1)) / a`` (what inverting the lag on the data costs).
    """
    command, noise_free, intent = (np.asarray(a, dtype=float) for a in (command, command_noise_free, intent))
    t, shift = command.shape[0], int(shift)
    if noise_free.shape != (t,) or intent.shape != (t,):
        raise ValueError(f"command, command_noise_free and intent must all have shape ({t},), got "
                         f"{noise_free.shape} and {intent.shape}")
    if not 0 <= shift < t:
        raise ValueError(f"shift must be in [0, {t}) periods, got {shift}")
    smoothing = _check_smoothing(smoothing)
    keep = np.ones(t, bool) if mask is None else np.asarray(mask, bool)
    if keep.shape != (t,) or not keep[shift:].any():
        raise ValueError(f"mask must be a (T,) = ({t},) bool array selecting some commands after the shift")
    later = keep[shift:]  # commands k >= shift, paired with the inputs of k - shift
    raw = _rmse(command[keep], intent[keep])
    floors = {
        "motor_noise": _rmse(command[keep], noise_free[keep]),
        "dynamics": _rmse(noise_free[shift:][later], intent[: t - shift][later]),
        "total": _rmse(command[shift:][later], intent[: t - shift][later]),
        "total_raw": raw,
        "total_unaligned": raw,
        "shift_periods": shift,
    }
    if smoothing is not None:
        response = _lag_np(intent[: t - shift], smoothing)
        aligned = command[shift:]
        inverse = (aligned - (1.0 - smoothing) * np.concatenate([[0.0], aligned[:-1]])) / smoothing
        floors.update({
            "dynamics_response": _rmse(noise_free[shift:][later], response[later]),
            "total_response": _rmse(aligned[later], response[later]),
            "total_inverse": _rmse(inverse[later], intent[: t - shift][later]),
            "smoothing": smoothing,
        })
    return floors
