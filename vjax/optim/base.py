"""The one optimiser interface shared by every optimiser in vjax (see ``docs/architecture.md``).

Every optimiser is a ``flax.struct`` dataclass: numeric hyperparameters are pytree leaves (so a sweep
can ``vmap`` over them), structural ones (population sizes, variants) are static fields. Each has one
pure method::

    result = optimiser.run(key, objective, x0, num_iterations, bounds=None)

* ``objective`` maps a batch of flat parameter vectors ``(P, D)`` to values ``(P,)`` of the same
  floating dtype as ``x0`` and is minimised;
* ``x0`` ``(D,)`` is the initial guess (the mean of a search distribution, a start point, or the
  centre of the initial population when no box is given);
* ``bounds`` is ``None`` or ``(lower, upper)``, each a scalar or ``(D,)``, with ``lower < upper``;
* ``key`` is a PRNG key (``jax.random.key(seed)`` or a raw ``uint32 (2,)`` key), one per run;
* the whole run is one ``lax.scan`` of ``num_iterations`` steps, so it can be jitted and vmapped over
  keys, initial guesses and hyperparameters;
* ``result`` is an :class:`OptimiserResult` whose ``status`` (:class:`OptimiserStatus`) says whether the
  run is to be trusted; :func:`status_summary` turns it into one line (``None`` when the run is clean).

Validation. Every ``run`` checks its arguments before tracing the search, with the helpers of
:mod:`vjax.validation` and in its one message format (``<argument>: expected ..., got ...``): the key, that ``objective`` returns ``(P,)`` values of ``x0``'s dtype (with
``jax.eval_shape``, before the scan), the shapes and finiteness of ``x0`` and ``bounds``, the budget,
and the optimiser's numeric hyperparameters. Values are checked only where they are concrete: a
hyperparameter, ``x0`` or bound that is traced (vmapped over, or an argument of an enclosing ``jit``)
has its shape and dtype checked but not its value. Static fields (population sizes, variants) are
checked when the optimiser is built. Hyperparameter *values* are deliberately not checked at
construction, because JAX rebuilds these dataclasses from arbitrary leaves (``vmap`` axis
specifications, gradients with respect to hyperparameters, ``tree.map``).

Precision. ``run`` traces the whole search under ``jax.default_matmul_precision("highest")``
(:func:`full_precision`): the strategies inside evosax compute their own matrix products at JAX's
default precision, which on Ampere and newer GPUs is TensorFloat-32 (a 10-bit mantissa), and the
objective is traced inside the same context. ``tests/test_numerics.py`` inspects the jaxprs.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax import validation
from vjax.validation import (check_callable, check_int, check_real_array, check_shape, check_shape_in, is_traced,
                             shape_of)

Objective = Callable[[jax.Array], jax.Array]
Bounds = tuple[jax.Array, jax.Array] | None

#: the last part of a run over which no improvement of the best value counts as "stalled"
STALL_FRACTION = 0.25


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
class OptimiserStatus:
    """What a user should check before trusting a run (all arrays, so a vmapped run has one per run).

    Attributes:
      budget: ``int32 ()`` the most objective evaluations this run could spend; ``result.evaluations``
        is what it spent (less for Modified Price, whose discarded trials cost nothing).
      non_finite: ``int32 ()`` evaluations that returned NaN or inf (treated as the worst value).
      stalled: ``bool ()`` the best value did not improve over the last quarter of the iterations
        (``STALL_FRACTION``), and the optimiser had not stopped by its own rule: the budget may be
        larger than needed, or the search is stuck.
      diverged: ``bool ()`` the search state became non-finite: for gradient descent a non-finite value,
        gradient or iterate (those steps were skipped, see ``skipped_steps``), for the distribution-
        and population-based methods a non-finite mean, spread or population at the end.
      skipped_steps: ``int32 ()`` steps not taken because the value, gradient or new iterate was not
        finite (gradient descent; 0 elsewhere).
      stopped: ``bool ()`` the optimiser's own stopping rule ended the search before the budget
        (Modified Price: ``f_max - f_min <= tolerance``); the remaining iterations did nothing.
      restarts: ``int32 ()`` restarts made (CMA-ES with IPOP / BIPOP; 0 elsewhere).
    """

    budget: jax.Array
    non_finite: jax.Array
    stalled: jax.Array
    diverged: jax.Array
    skipped_steps: jax.Array
    stopped: jax.Array
    restarts: jax.Array


@struct.dataclass
class OptimiserResult:
    """Outcome of one run: ``best_x (D,)``, ``best_value ()``, ``evaluations ()``, the history and the
    :class:`OptimiserStatus`."""

    best_x: jax.Array
    best_value: jax.Array
    evaluations: jax.Array
    history: OptimiserHistory
    status: OptimiserStatus


def stalled_from_history(best_value: jax.Array, fraction: float = STALL_FRACTION) -> jax.Array:
    """``True`` when ``best_value (I,)`` did not decrease over its last ``ceil(fraction I)`` entries.

    A run of fewer than two iterations, or whose window is the whole run, is never called stalled.
    """
    num = best_value.shape[0]
    window = max(1, math.ceil(fraction * num))
    if num <= window:
        return jnp.asarray(False)
    return ~(best_value[-1] < best_value[num - window - 1])


def make_status(history: OptimiserHistory, budget, non_finite, diverged=False, skipped_steps=0, stopped=False,
                restarts=0) -> OptimiserStatus:
    """Assemble the status of a run from its history and counters."""
    stopped = jnp.asarray(stopped)
    return OptimiserStatus(
        budget=jnp.asarray(budget, jnp.int32),
        non_finite=jnp.asarray(non_finite, jnp.int32),
        stalled=stalled_from_history(history.best_value) & ~stopped,
        diverged=jnp.asarray(diverged),
        skipped_steps=jnp.asarray(skipped_steps, jnp.int32),
        stopped=stopped,
        restarts=jnp.asarray(restarts, jnp.int32),
    )


def make_result(best_x, best_value, evaluations, history: OptimiserHistory, status: OptimiserStatus) -> OptimiserResult:
    return OptimiserResult(best_x=best_x, best_value=best_value, evaluations=evaluations, history=history,
                           status=status)


def status_summary(result: OptimiserResult, name: str | None = None) -> str | None:
    """One line saying what is wrong with a run (or a vmapped batch of runs), ``None`` when clean.

    Host-side (reads the arrays); for experiments to print next to their tables. Reported: runs whose
    best value is not finite, runs that met non-finite objective values (and how many), runs that
    diverged or skipped steps, runs that stalled. Early stops by the optimiser's own rule and restarts
    are not problems and are not reported.

    Args:
      result: an :class:`OptimiserResult`, possibly with leading batch dimensions (vmapped runs).
      name: a label for the line (the optimiser's name), or None.
    Returns:
      e.g. ``"CMA-ES: 3 of 8 runs stalled (...)"``, or ``None``.
    """
    if not isinstance(result, OptimiserResult):
        raise TypeError(f"status_summary expects an OptimiserResult, got {type(result).__name__}")
    status = result.status
    best = np.asarray(result.best_value)
    runs = int(best.size)
    non_finite = np.asarray(status.non_finite).reshape(-1)
    evaluations = np.asarray(result.evaluations).reshape(-1)
    diverged = np.asarray(status.diverged).reshape(-1)
    skipped = np.asarray(status.skipped_steps).reshape(-1)
    stalled = np.asarray(status.stalled).reshape(-1)
    budget = np.asarray(status.budget).reshape(-1)

    def of(count: int) -> str:
        return f"{count} of {runs} runs" if runs > 1 else "the run"

    problems = []
    bad_best = int(np.sum(~np.isfinite(best)))
    if bad_best:
        problems.append(f"{of(bad_best)} found no finite objective value")
    hit = int(np.sum(non_finite > 0))
    if hit:
        problems.append(f"{of(hit)} met non-finite objective values ({int(non_finite.sum())} of "
                        f"{int(evaluations.sum())} evaluations; treated as worst)")
    if int(np.sum(diverged)):
        text = f"{of(int(np.sum(diverged)))} diverged (non-finite search state"
        if int(skipped.sum()):
            text += f"; {int(skipped.sum())} steps skipped in all"
        problems.append(text + ")")
    if int(np.sum(stalled)):
        problems.append(f"{of(int(np.sum(stalled)))} stalled (no improvement over the last "
                        f"{STALL_FRACTION:.0%} of the iterations: converged before the budget ran out, or stuck; "
                        f"median {int(np.median(evaluations))} of {int(np.max(budget))} evaluations used)")
    if not problems:
        return None
    return (f"{name}: " if name else "") + "; ".join(problems)


def full_precision(run):
    """Decorate an optimiser's ``run`` so that it is traced under full matmul precision (see module)."""

    @functools.wraps(run)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return run(*args, **kwargs)

    return wrapped


# ----------------------------------------------------------------------------------------------------
# evaluation helpers


def clip_to_bounds(x: jax.Array, bounds: Bounds) -> jax.Array:
    """Project onto the box (identity when ``bounds`` is None)."""
    if bounds is None:
        return x
    return jnp.clip(x, bounds[0], bounds[1])


def safe_values(values: jax.Array) -> jax.Array:
    """Replace NaN objective values with +inf so a failed evaluation never becomes the best."""
    return jnp.where(jnp.isnan(values), jnp.inf, values)


def count_non_finite(values: jax.Array, mask=None) -> jax.Array:
    """Number of non-finite entries of ``values`` (only where ``mask``, if given), as int32."""
    bad = ~jnp.isfinite(values)
    if mask is not None:
        bad = bad & mask
    return jnp.sum(bad).astype(jnp.int32)


def update_best(best_x, best_value, candidates, values):
    """Keep the best of the incumbent and a batch ``candidates (P, D)``, ``values (P,)``."""
    values = safe_values(values)
    i = jnp.argmin(values)
    better = values[i] < best_value
    return jnp.where(better, candidates[i], best_x), jnp.where(better, values[i], best_value)


def all_finite(*arrays) -> jax.Array:
    """``True`` when every entry of every array is finite."""
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in arrays]))


def padded_objective(objective: Objective, rows: int) -> Objective:
    """``objective`` called on batches of exactly ``rows`` points, whatever batch the optimiser passes.

    A batch ``(P, D)`` is padded to ``ceil(P / rows) * rows`` rows (the extra rows repeat the first
    row), evaluated as one call ``objective((rows, D))`` when ``P <= rows`` or as a ``lax.map`` of
    such calls over the ``ceil(P / rows)`` blocks, and the padding's values are dropped: the result
    is ``(P,)``, row by row the values of ``objective`` (for an objective that evaluates its rows
    independently, as every objective of this interface does). So a ``jax.jit`` objective is traced
    once, at ``(rows, D)``, for every batch size of every optimiser that calls it (Modified Price's
    initial set and single trials, a population), instead of once per size. The padded rows are
    computed, so ``rows`` is the trade: 1 on a CPU (no wasted work; a population becomes a loop of
    single evaluations), a population size on an accelerator, where the extra rows run in parallel.

    Note that inside one jitted program XLA still compiles each *call site* of the objective (an
    optimiser that evaluates in two places, as Modified Price does, holds two copies); the padding
    saves the tracing of a new shape, not that.

    Args:
      objective: ``(P, D) -> (P,)``.
      rows: the one batch size ``objective`` sees, an int >= 1.
    Returns the wrapped ``(P, D) -> (P,)`` objective (raises ``ValueError`` for a batch that is not 2-D).
    """
    check_callable("objective (padded_objective)", objective, "(P, D) -> (P,)")
    check_int("rows (padded_objective)", rows, 1)

    def padded(thetas):
        shape = shape_of("thetas (padded_objective)", thetas)
        if len(shape) != 2:
            raise ValueError(f"thetas (padded_objective): expected a batch (P, D), got shape {shape}")
        size, blocks = shape[0], max(1, -(-shape[0] // rows))
        thetas = jnp.asarray(thetas)
        if size == rows:
            return objective(thetas)
        filler = jnp.broadcast_to(thetas[:1], (blocks * rows - size, shape[1]))
        full = jnp.concatenate([thetas, filler]) if blocks * rows > size else thetas
        if blocks == 1:
            return objective(full)[:size]
        values = jax.lax.map(objective, full.reshape(blocks, rows, shape[1]))
        return values.reshape(blocks * rows)[:size]

    return padded


# ----------------------------------------------------------------------------------------------------
# validation: the optimisers' own vocabulary on top of :mod:`vjax.validation` (one message format,
# ``<argument>: expected ..., got ...``). A setting is named ``<optimiser>.<field>`` (``CEM.initial_std``),
# a ``run`` argument ``<argument> (<optimiser>.run)``.


def is_concrete(value) -> bool:
    """True unless ``value`` holds a JAX tracer."""
    return not is_traced(value)


def is_number(value) -> bool:
    """A concrete real scalar (Python, NumPy or a concrete 0-d JAX array), not a bool."""
    if is_traced(value) or isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (numbers.Real, np.generic, np.ndarray, jax.Array)) and np.ndim(value) == 0


def _run_argument(argument: str, name: str) -> str:
    return f"{argument} ({name}.run)"


def check_static_int(value, name: str, owner: str, minimum: int) -> None:
    """A static integer setting (a population size): a Python/NumPy int, not a bool, ``>= minimum``."""
    check_int(f"{owner}.{name}", value, minimum)


def check_choice(value, name: str, owner: str, allowed) -> None:
    """A static setting that must be one of ``allowed``."""
    validation.check_choice(f"{owner}.{name}", value, allowed)


def check_hyperparameter(value, name: str, owner: str, *, low=None, high=None, low_open: bool = True,
                         high_open: bool = False) -> None:
    """Check a numeric hyperparameter (a pytree leaf) when it is concrete; skip it when traced.

    The value must be a real number (or array of them), finite, and inside the interval given by
    ``low``/``high`` (open or closed ends). Raises ``TypeError`` for a bool or a non-number,
    ``ValueError`` otherwise, naming ``owner.name``, what it got and what is expected.
    """
    if is_traced(value):
        return
    check_real_array(f"{owner}.{name}", value, low, high, lo_open=low_open, hi_open=high_open)


def check_key(key, name: str) -> None:
    """A PRNG key for one run: a typed key ``jax.random.key(seed)`` of shape ``()`` or a raw ``uint32 (2,)``."""
    validation.check_key(_run_argument("key", name), key)


def check_iterations(num_iterations, name: str) -> None:
    check_int(_run_argument("num_iterations", name), num_iterations, 1, what="the budget")


def as_x0(x0, name: str) -> jax.Array:
    """``x0`` as a floating ``(D,)`` array (integers are cast to the default float dtype)."""
    label = _run_argument("x0", name)
    check_shape(label, x0, (None,), "a flat vector of the D >= 1 parameters")
    if shape_of(label, x0)[0] < 1:
        raise ValueError(f"{label}: expected a flat vector of D >= 1 parameters, got shape (0,)")
    check_real_array(label, x0)
    x = jnp.asarray(x0)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def check_bounds(bounds, x: jax.Array, name: str) -> None:
    if bounds is None:
        return
    label = _run_argument("bounds", name)
    if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
        items = f" of {len(bounds)} items" if hasattr(bounds, "__len__") else ""
        raise ValueError(f"{label}: expected a pair (lower, upper), each a scalar or ({x.shape[0]},), "
                         f"got {type(bounds).__name__}{items}")
    for side, b in zip(("lower", "upper"), bounds):
        side_label = _run_argument(f"the {side} bound", name)
        check_shape_in(side_label, b, [(), (1,), x.shape], "a scalar, or one bound per parameter")
        check_real_array(side_label, b)
    if is_traced(bounds):
        return
    lower, upper = (np.broadcast_to(np.asarray(b, dtype=float), x.shape) for b in bounds)
    if np.any(lower >= upper):
        raise ValueError(f"{label}: expected every lower bound < its upper bound, got lower {lower} and upper "
                         f"{upper}")


def check_objective(objective, x: jax.Array, population_sizes, name: str) -> None:
    """The objective maps ``(P, D)`` of ``x``'s dtype to ``(P,)`` of the same dtype, for each P used.

    Checked with ``jax.eval_shape`` (traces, computes nothing) before the search is traced.
    """
    label = _run_argument("objective", name)
    check_callable(label, objective, "(P, D) -> (P,)")
    for size in dict.fromkeys(population_sizes):
        batch = f"for a batch of shape ({size}, {x.shape[0]})"
        probe = jax.ShapeDtypeStruct((size, x.shape[0]), x.dtype)
        out = jax.eval_shape(objective, probe)
        if not isinstance(out, jax.ShapeDtypeStruct):
            raise ValueError(f"{label}: expected one array of shape ({size},) {batch}, got "
                             f"{jax.tree.structure(out)}")
        if out.shape != (size,):
            hint = " (a scalar: the objective must evaluate every row of the batch)" if out.shape == () else (
                " (drop the trailing axis)" if out.shape == (size, 1) else "")
            raise ValueError(f"{label}: expected shape ({size},) {batch}, got shape {out.shape}{hint}")
        if not jnp.issubdtype(out.dtype, jnp.floating):
            raise ValueError(f"{label}: expected floating values, got dtype {out.dtype}")
        if out.dtype != x.dtype:
            raise ValueError(
                f"{label}: expected {x.dtype} values (the search runs in x0's dtype), got {out.dtype} values for "
                f"{x.dtype} parameters; pass x0 as {out.dtype} (x0.astype(jnp.{out.dtype})) or make the "
                f"objective return {x.dtype}")


def validate_run_arguments(x0, num_iterations, bounds=None, name: str = "optimiser", *, key=None,
                           objective=None, population_sizes=(), needs_key: bool = False):
    """Check the public ``run`` arguments before the search is traced; return ``(x0, bounds)`` normalised.

    Values are checked only where concrete (see the module docstring); shapes and dtypes always.
    ``x0`` comes back as a floating ``(D,)`` array, ``bounds`` broadcast to it (or None).
    """
    check_iterations(num_iterations, name)
    if needs_key:
        check_key(key, name)
    x = as_x0(x0, name)
    check_bounds(bounds, x, name)
    if objective is not None:
        check_objective(objective, x, population_sizes, name)
    return x, as_bounds(bounds, x)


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
