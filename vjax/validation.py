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


def check_int(name: str, x, minimum: int | None = None, what: str = "") -> int:
    """A Python/NumPy integer (not a bool) >= ``minimum``; ``TypeError``/``ValueError`` otherwise.

    ``what`` describes the number, e.g. ``"the budget"``."""
    detail = f" ({what})" if what else ""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{name}: expected an integer{detail}, got {type(x).__name__} {x!r}")
    if minimum is not None and int(x) < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}{detail}, got {int(x)}")
    return int(x)


def check_real(name: str, x, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
               hi_open: bool = False, what: str = "") -> float:
    """A finite real number (not a bool) in the interval; ``TypeError``/``ValueError`` otherwise."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        if isinstance(x, (np.ndarray, jax.Array)) and np.shape(x) == () and not is_traced(x):
            x = float(x)
        else:
            raise TypeError(f"{name}: expected a real number, got {type(x).__name__} {x!r}")
    if lo is None and hi is None:
        check_finite(name, float(x))
    else:
        check_range(name, float(x), lo, hi, lo_open=lo_open, hi_open=hi_open, what=what)
    return float(x)


def check_real_array(name: str, x, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                     hi_open: bool = False, what: str = "") -> None:
    """Real numbers of any shape (a scalar or an array; not bool, not complex): ``TypeError`` otherwise
    (runs on tracers too, from the dtype); the concrete values must be finite and, where ``lo``/``hi`` are
    given, inside the interval (:func:`check_range`; skipped for tracers)."""
    if isinstance(x, (bool, np.bool_)):
        raise TypeError(f"{name}: expected real numbers, got bool {x!r}")
    shape_of(name, x)
    dtype = np.dtype(x.dtype) if hasattr(x, "dtype") else np.asarray(x).dtype
    if dtype == bool or not np.issubdtype(dtype, np.number) or np.issubdtype(dtype, np.complexfloating):
        raise TypeError(f"{name}: expected real numbers, got dtype {dtype}")
    if lo is None and hi is None:
        check_finite(name, x)
    else:
        check_range(name, x, lo, hi, lo_open=lo_open, hi_open=hi_open, what=what)


def check_choice(name: str, x, allowed, what: str = "") -> None:
    """Raise ``ValueError`` unless ``x`` is one of ``allowed`` (a static setting: a name, a variant)."""
    allowed = tuple(allowed)
    try:
        ok = x in allowed
    except TypeError:  # an unhashable or incomparable object
        ok = False
    if not ok:
        detail = f" ({what})" if what else ""
        raise ValueError(f"{name}: expected one of {allowed}{detail}, got {x!r}")


def check_shape_in(name: str, x, shapes: Sequence[Shape], what: str = "") -> tuple[int, ...]:
    """Raise ``ValueError`` unless ``x`` has one of ``shapes`` (each as in :func:`check_shape`). Runs on
    tracers too. Returns the actual shape."""
    got = shape_of(name, x)
    for shape in shapes:
        try:
            return check_shape(name, x, shape)
        except ValueError:
            pass
    detail = f" ({what})" if what else ""
    expected = " or ".join(format_shape(tuple(s)) for s in shapes)
    raise ValueError(f"{name}: expected shape {expected}{detail}, got shape {got}")


def check_callable(name: str, x, what: str = "") -> None:
    """Raise ``TypeError`` unless ``x`` is callable; ``what`` says what it maps, e.g. ``"(P, D) -> (P,)"``."""
    if not callable(x):
        detail = f" {what}" if what else ""
        raise TypeError(f"{name}: expected a function{detail}, got {type(x).__name__}")


def check_key(name: str, key, batch_ndim: int = 0) -> None:
    """A PRNG key: a typed key (``jax.random.key(seed)``) of shape ``()`` or a raw ``uint32 (2,)`` key
    (``jax.random.PRNGKey``); with ``batch_ndim`` = B, a batch of such keys with B leading axes.
    ``TypeError`` for something that is not a key, ``ValueError`` for a key batch of the wrong rank.
    Runs on tracers too (dtype and shape only)."""
    expected = "one PRNG key of shape ()" if batch_ndim == 0 else f"a {batch_ndim}-D batch of PRNG keys"
    if not (hasattr(key, "dtype") and hasattr(key, "shape")) or isinstance(key, (bool, numbers.Number)):
        shown = f" {key!r}" if key is None or isinstance(key, (bool, numbers.Number)) else ""
        raise TypeError(f"{name}: expected a PRNG key (jax.random.key(seed)), got {type(key).__name__}{shown}")
    shape = tuple(int(d) for d in key.shape)
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        batch = shape
    elif np.dtype(key.dtype) == np.uint32 and shape[-1:] == (2,):
        batch = shape[:-1]
    else:
        raise TypeError(f"{name}: expected a PRNG key (jax.random.key(seed) or a raw uint32 (2,) key), got an "
                        f"array of dtype {key.dtype} and shape {shape}")
    if len(batch) != batch_ndim:
        hint = " (vmap over the keys for several runs)" if batch_ndim == 0 else ""
        got = f"a batch of shape {batch}" if batch else "one key"
        raise ValueError(f"{name}: expected {expected}{hint}, got {got}")
