"""Shared input checks for vjax's public entry points: one message format, one rule about tracing.

Every public function checks its arguments before any ``jit`` (issue 10: no silent wrong number) and
raises ``ValueError`` (a wrong value or shape) or ``TypeError`` (a wrong kind of object) whose message
names the argument, says what it got and what it expects, e.g.::

    health: expected shape (5,) (one coefficient per thruster), got shape (1,)
    x: expected finite values, got 1 NaN or inf entries (first at index (3, 0))

The tracing rule (the one rule every check here follows):

* **Shape checks always run**, on concrete arrays and on tracers alike (a tracer's shape is static),
  so a wrong shape is caught even when the user's own ``jit``/``vmap``/``grad`` traces the function.
  Under ``vmap`` the shape seen is the per-example shape.
* **Value checks (finite, range, sign) run only on concrete values.** When an argument is a JAX tracer
  (the public function is being traced inside a user's ``jit``/``vmap``/``grad``/``scan``), its values
  do not exist yet and the check is skipped; validating on the concrete values before calling the
  traced function is then the caller's job (the library's own jitted entry points validate first and
  trace after). The checks therefore never break ``jit``/``vmap`` of internal functions, never add
  operations to a traced program and never force a device-to-host copy inside one.

Value checks read the whole array on the host (``np.asarray``): call them at public boundaries only,
not in inner loops.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import jax
import numpy as np

Shape = Sequence[int | None]


def is_traced(tree) -> bool:
    """True when any leaf of ``tree`` is a JAX tracer (the value is not known yet)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(tree))


def shape_of(name: str, x) -> tuple[int, ...]:
    """The shape of an array-like (tracers included); ``TypeError`` naming ``name`` for a non-array."""
    if x is None or isinstance(x, (str, bytes, dict)) or callable(x) and not hasattr(x, "shape"):
        raise TypeError(f"{name}: expected a numeric array, got {type(x).__name__}")
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return tuple(int(d) for d in x.shape)
    try:
        array = np.asarray(x)
    except (TypeError, ValueError) as error:  # ragged nested sequences
        raise TypeError(f"{name}: expected a numeric array, got {type(x).__name__} ({error})") from None
    if array.dtype == object or not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
        raise TypeError(f"{name}: expected a numeric array, got {type(x).__name__} of dtype {array.dtype}")
    return array.shape


def format_shape(shape: Shape) -> str:
    """``(5,)``, ``(..., 2)`` style; None is any size (``N``), a leading Ellipsis any batch."""
    parts = ["..." if d is Ellipsis else ("N" if d is None else str(d)) for d in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def check_shape(name: str, x, shape: Shape, what: str = "") -> tuple[int, ...]:
    """Raise ``ValueError`` unless ``x`` has ``shape`` (None: any size; a leading ``...``: any batch).

    ``what`` describes the entries, e.g. ``"one coefficient per thruster"``. Runs on tracers too.
    Returns the actual shape."""
    got = shape_of(name, x)
    shape = tuple(shape)
    if shape and shape[0] is Ellipsis:
        tail = shape[1:]
        ok = len(got) >= len(tail) and all(e is None or e == g for e, g in zip(tail, got[len(got) - len(tail):]))
    else:
        ok = len(got) == len(shape) and all(e is None or e == g for e, g in zip(shape, got))
    if not ok:
        detail = f" ({what})" if what else ""
        raise ValueError(f"{name}: expected shape {format_shape(shape)}{detail}, got shape {got}")
    return got


def concrete(x) -> np.ndarray | None:
    """``x`` as a float NumPy array, or None when it is traced (its values are not known)."""
    if is_traced(x):
        return None
    array = np.asarray(x)
    if array.dtype == bool:
        return array
    return array.astype(float) if not np.issubdtype(array.dtype, np.floating) else array


def _first_bad(mask: np.ndarray) -> str:
    index = tuple(int(i) for i in np.argwhere(mask)[0])
    return f" (first at index {index if len(index) != 1 else index[0]})" if index else ""


def check_finite(name: str, x) -> None:
    """Raise ``ValueError`` if a concrete ``x`` holds NaN or inf (skipped for tracers)."""
    values = concrete(x)
    if values is None:
        return
    bad = ~np.isfinite(values)
    if np.any(bad):
        raise ValueError(f"{name}: expected finite values, got {int(bad.sum())} NaN or inf entries{_first_bad(bad)}")


def check_range(name: str, x, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                hi_open: bool = False, what: str = "") -> None:
    """Raise ``ValueError`` unless every entry of a concrete ``x`` is finite and within the interval
    (``lo``/``hi`` None: unbounded on that side; ``*_open``: strict). Skipped for tracers."""
    values = concrete(x)
    if values is None:
        return
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    interval = f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}{right}"
    detail = f" ({what})" if what else ""
    bad = ~np.isfinite(values)
    if lo is not None:
        bad |= (values <= lo) if lo_open else (values < lo)
    if hi is not None:
        bad |= (values >= hi) if hi_open else (values > hi)
    if np.any(bad):
        nonfinite = int(np.sum(~np.isfinite(values)))
        if values.size == 1:
            got = f"{values.reshape(()).item()!r}"
        else:
            shown = np.array2string(values.ravel()[:8], precision=4, separator=", ")
            count = f"{int(bad.sum())} outside" + (f", {nonfinite} of them NaN or inf" if nonfinite else "")
            got = f"{shown}{' ...' if values.size > 8 else ''} ({count}{_first_bad(bad)})"
        raise ValueError(f"{name}: expected {'finite ' if nonfinite else ''}values in {interval}{detail}, got {got}")


def check_array(name: str, x, shape: Shape, *, finite: bool = True, what: str = "") -> tuple[int, ...]:
    """Shape check (always) and, for a concrete ``x``, a finiteness check. Returns the shape."""
    got = check_shape(name, x, shape, what)
    if finite:
        check_finite(name, x)
    return got


def check_instance(name: str, x, kind: type | tuple[type, ...]) -> None:
    """Raise ``TypeError`` unless ``x`` is an instance of ``kind``."""
    if not isinstance(x, kind):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise TypeError(f"{name}: expected a {names}, got {type(x).__name__}")


def check_int(name: str, x, minimum: int | None = None) -> int:
    """A Python/NumPy integer (not a bool) >= ``minimum``; ``TypeError``/``ValueError`` otherwise."""
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{name}: expected an integer, got {type(x).__name__} {x!r}")
    if minimum is not None and int(x) < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {int(x)}")
    return int(x)


def check_real(name: str, x, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
               hi_open: bool = False) -> float:
    """A finite real number (not a bool) in the interval; ``TypeError``/``ValueError`` otherwise."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        if isinstance(x, (np.ndarray, jax.Array)) and np.shape(x) == () and not is_traced(x):
            x = float(x)
        else:
            raise TypeError(f"{name}: expected a real number, got {type(x).__name__} {x!r}")
    if lo is None and hi is None:
        check_finite(name, float(x))
    else:
        check_range(name, float(x), lo, hi, lo_open=lo_open, hi_open=hi_open)
    return float(x)
