"""Zero-order Takagi-Sugeno-Kang (TSK) fuzzy systems over a grid rule base.

Implements eq. 2 of Ahmadzadeh, Kormushev & Caldwell (ICRA 2013), "Autonomous Robotic Valve Turning:
A Hierarchical Learning Approach" (§V), and eq. 4-5 of Kormushev et al., "Robot Learning for Persistent
Autonomy" (§3.7), following Wang (1999), "A Course in Fuzzy Systems and Control":

* Gaussian membership functions  Z = exp(-((x - c) / sigma)^2)  (the papers' form, no factor 1/2),
* singleton fuzzifier and product inference: the firing strength of a rule is the product of the
  memberships of its antecedent sets, w_r = prod_i Z_{i, s_i(r)},
* centre-average defuzzifier  f = sum_r w_r y_r / sum_r w_r  (eq. 2), zero-order: every rule's
  consequent is one of a small set of output constants y_k.

The rule base is a complete grid: every combination of one linguistic set per input is a rule, and the
static :class:`RuleBase` says which output constant each grid cell fires (the tutor's "conscious
knowledge"). The tunable parameters (centres, widths, output constants; the "subconscious knowledge")
are a pytree, :class:`TSKParams`.

Numerics: the defuzzifier is evaluated as ``softmax(log w) . y`` with ``log w_r = -sum_i ((x_i - c) /
sigma)^2``. This is exactly eq. 2, but it never divides by zero, even for an input so far from every
centre that every w_r underflows to 0 in floating point.

Every public function here validates its arguments first (:mod:`vjax.validation`: shapes always,
values where concrete) and raises ``ValueError``/``TypeError`` naming the argument; without it a wrong
number of input columns would be silently clamped by JAX's indexing and a zero width would give NaN.

For optimisation the parameters are mapped to one flat unconstrained vector by :func:`to_vector`
(widths enter as log-widths, so every optimiser keeps them positive) and back by :func:`from_vector`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.numerics import matmul
from vjax.validation import (
    check_array,
    check_finite,
    check_instance,
    check_int,
    check_range,
    check_real,
    check_shape,
    is_traced,
    shape_of,
)


@dataclasses.dataclass(frozen=True)
class RuleBase:
    """Static structure of a grid TSK system.

    Attributes:
      num_sets: number of linguistic sets per input, e.g. ``(3, 3)``.
      table: for every grid cell, in row-major (C) order over ``num_sets``, the index of the output
        constant that the rule fires; length ``prod(num_sets)``.
      num_outputs: number of output constants.
      input_names / set_names / output_names: labels for figures and docs.
    """

    num_sets: tuple[int, ...]
    table: tuple[int, ...]
    num_outputs: int
    input_names: tuple[str, ...] = ()
    set_names: tuple[tuple[str, ...], ...] = ()
    output_names: tuple[str, ...] = ()

    def __post_init__(self):
        if len(self.num_sets) < 1 or any(int(n) < 1 for n in self.num_sets):
            raise ValueError(f"num_sets must list at least one input with >= 1 set each, got {self.num_sets}")
        num_rules = math.prod(self.num_sets)
        if num_rules < 1 or len(self.table) != num_rules:
            raise ValueError(
                f"rule table has {len(self.table)} entries but the grid of sets {self.num_sets} has "
                f"{num_rules} cells: the table must give one output index per cell (row-major)"
            )
        if self.num_outputs < 1:
            raise ValueError(f"num_outputs must be >= 1, got {self.num_outputs}")
        bad = [k for k in self.table if not 0 <= int(k) < self.num_outputs]
        if bad:
            raise ValueError(f"rule table refers to output indices {bad} outside [0, {self.num_outputs})")
        if self.input_names and len(self.input_names) != len(self.num_sets):
            raise ValueError("input_names must have one name per input")
        if self.set_names and tuple(len(s) for s in self.set_names) != tuple(self.num_sets):
            raise ValueError("set_names must have one name per set of each input")
        if self.output_names and len(self.output_names) != self.num_outputs:
            raise ValueError("output_names must have one name per output constant")

    @property
    def num_inputs(self) -> int:
        return len(self.num_sets)

    @property
    def num_rules(self) -> int:
        return math.prod(self.num_sets)

    @property
    def num_parameters(self) -> int:
        """Length of the flat parameter vector: 2 per set (centre, width) plus the outputs."""
        return 2 * sum(self.num_sets) + self.num_outputs

    def parameter_names(self) -> list[str]:
        """Names of the entries of :func:`to_vector`, in order (``c[input,set]``, ``log_sigma[..]``, ``y[..]``)."""
        inputs = self.input_names or tuple(f"u{i + 1}" for i in range(self.num_inputs))
        sets = self.set_names or tuple(tuple(str(j) for j in range(n)) for n in self.num_sets)
        names = [f"c[{inputs[i]},{sets[i][j]}]" for i in range(self.num_inputs) for j in range(self.num_sets[i])]
        names += [f"log_sigma[{inputs[i]},{sets[i][j]}]" for i in range(self.num_inputs) for j in range(self.num_sets[i])]
        outputs = self.output_names or tuple(str(k) for k in range(self.num_outputs))
        names += [f"y[{o}]" for o in outputs]
        return names


@struct.dataclass
class TSKParams:
    """Tunable parameters of a zero-order TSK system.

    Attributes:
      centres: one array ``(num_sets[i],)`` per input.
      widths: one array ``(num_sets[i],)`` per input, sigma > 0 (same units as the input).
      outputs: ``(num_outputs,)`` output constants y_k.
    """

    centres: tuple[jax.Array, ...]
    widths: tuple[jax.Array, ...]
    outputs: jax.Array


def _check_rules(rules) -> None:
    check_instance("rules", rules, RuleBase)


def _check_structure(params, num_sets: tuple[int, ...] | None, name: str) -> tuple[int, ...]:
    """Shapes (always) and values (when concrete) of ``params``; returns the number of sets per input."""
    check_instance(name, params, TSKParams)
    for part in ("centres", "widths"):
        value = getattr(params, part)
        if not isinstance(value, (tuple, list)):
            raise TypeError(f"{name}.{part}: expected a tuple of one array per input, got {type(value).__name__}")
    if num_sets is None:  # no rule base given: read the number of sets from the centres
        inferred = []
        for i, c in enumerate(params.centres):
            shape = shape_of(f"{name}.centres[{i}]", c)
            if len(shape) != 1 or shape[0] < 1:
                raise ValueError(f"{name}.centres[{i}]: expected shape (num_sets,) (one centre per set of input "
                                 f"{i}), got shape {shape}")
            inferred.append(shape[0])
        num_sets = tuple(inferred)
    if len(params.centres) != len(num_sets) or len(params.widths) != len(num_sets):
        raise ValueError(
            f"{name}: expected {len(num_sets)} centre and {len(num_sets)} width arrays (one per input of the "
            f"rule base), got {len(params.centres)} centre and {len(params.widths)} width arrays"
        )
    if not num_sets:
        raise ValueError(f"{name}: expected at least one input, got none")
    for i, (c, s, n) in enumerate(zip(params.centres, params.widths, num_sets)):
        check_array(f"{name}.centres[{i}]", c, (n,), what=f"one centre per set of input {i}")
        check_array(f"{name}.widths[{i}]", s, (n,), what=f"one width per set of input {i}")
        check_range(f"{name}.widths[{i}]", s, 0.0, None, lo_open=True,
                    what="Gaussian widths sigma must be > 0; 0 gives 0/0 = NaN")
    return tuple(num_sets)


def validate_params(params: TSKParams, rules: RuleBase, name: str = "params") -> None:
    """Raise ``ValueError``/``TypeError`` unless ``params`` matches ``rules``: one centre and one width
    array ``(num_sets[i],)`` per input, outputs ``(num_outputs,)``, finite values, widths > 0.

    Shapes are checked always; values only where concrete (the rule of :mod:`vjax.validation`)."""
    _check_rules(rules)
    _check_structure(params, tuple(rules.num_sets), name)
    check_array(f"{name}.outputs", params.outputs, (rules.num_outputs,), what="one constant per rule output")


def validate_inputs(inputs, num_inputs: int, name: str = "inputs"):
    """Check a batch of fuzzy-system inputs ``(..., num_inputs)``: right last axis, finite values.

    Returns a NumPy array for concrete inputs (a tracer is returned unchanged, shape-checked only)."""
    check_shape(name, inputs, (..., num_inputs), what=f"the last axis holds the {num_inputs} inputs")
    if is_traced(inputs):
        return inputs
    check_finite(name, inputs)
    return np.asarray(inputs)


_NO_RULES = object()


def _check_call(params, rules, x, name: str = "x"):
    """The checks of every public evaluation: parameters (against ``rules`` unless ``_NO_RULES``) and inputs."""
    if rules is _NO_RULES:
        num_inputs = len(_check_structure(params, None, "params"))
    else:
        validate_params(params, rules)
        num_inputs = rules.num_inputs
    validate_inputs(x, num_inputs, name)
    return jnp.asarray(x)


def log_memberships(params: TSKParams, x: jax.Array) -> tuple[jax.Array, ...]:
    """Log Gaussian memberships ``log Z = -((x_i - c)/sigma)^2`` per input.

    Args:
      x: ``(..., num_inputs)``.
    Returns:
      one array ``(..., num_sets[i])`` per input.
    """
    return tuple(
        -jnp.square((x[..., i, None] - c) / s) for i, (c, s) in enumerate(zip(params.centres, params.widths))
    )


def memberships(params: TSKParams, x: jax.Array) -> tuple[jax.Array, ...]:
    """Gaussian memberships ``Z = exp(-((x - c)/sigma)^2)``, one ``(..., num_sets[i])`` array per input.

    ``x``: ``(..., num_inputs)`` with ``num_inputs = len(params.centres)``; validated (public)."""
    x = _check_call(params, _NO_RULES, x)
    return tuple(jnp.exp(z) for z in log_memberships(params, x))


def log_firing_strengths(params: TSKParams, x: jax.Array) -> jax.Array:
    """Log of the product-inference firing strengths of every grid rule: ``(..., num_rules)``, row-major."""
    logs = log_memberships(params, x)
    total = logs[0]
    for z in logs[1:]:
        total = total[..., :, None] + z[..., None, :]
        total = total.reshape(*total.shape[:-2], -1)
    return total


def _normalised_firing_strengths(params: TSKParams, x: jax.Array) -> jax.Array:
    return jax.nn.softmax(log_firing_strengths(params, x), axis=-1)


def normalised_firing_strengths(params: TSKParams, x: jax.Array) -> jax.Array:
    """``w_r / sum_r w_r`` for every rule, ``(..., num_rules)``; computed as a softmax (no 0/0).

    ``x``: ``(..., num_inputs)``; validated (public)."""
    x = _check_call(params, _NO_RULES, x)
    return _normalised_firing_strengths(params, x)


def rule_outputs(params: TSKParams, rules: RuleBase) -> jax.Array:
    """The consequent y of every grid rule, ``(num_rules,)``."""
    return params.outputs[jnp.asarray(rules.table)]


def _tsk_output(params: TSKParams, rules: RuleBase, x: jax.Array) -> jax.Array:
    return matmul(_normalised_firing_strengths(params, x), rule_outputs(params, rules))


def tsk_output(params: TSKParams, rules: RuleBase, x: jax.Array) -> jax.Array:
    """Output of the zero-order TSK system, eq. 2 (2013 paper): ``f = sum w_r y_r / sum w_r``.

    Args:
      params: the tunable parameters (validated against ``rules``: shapes, finite, widths > 0).
      rules: the static rule base.
      x: inputs ``(..., num_inputs)``, finite (any magnitude: the softmax form never divides by 0).
    Returns:
      ``(...,)`` outputs, always within ``[min y, max y]``.
    Raises:
      ValueError / TypeError before any computation for a wrong shape (e.g. 1 or 3 input columns for a
      2-input rule base: JAX would clamp the column index and silently reuse or drop a column), a NaN
      or inf input or parameter, or a width <= 0. Values are checked only where concrete
      (:mod:`vjax.validation`), so this function stays usable inside ``jit``/``vmap``/``grad``.
    """
    x = _check_call(params, rules, x)
    return _tsk_output(params, rules, x)


def to_vector(params: TSKParams) -> jax.Array:
    """Flatten to the unconstrained optimisation vector ``[centres..., log widths..., outputs]``, ``(D,)``."""
    _check_structure(params, None, "params")
    check_shape("params.outputs", params.outputs, (None,), what="the output constants")
    check_finite("params.outputs", params.outputs)
    return jnp.concatenate(
        [*map(jnp.ravel, params.centres), *(jnp.log(jnp.ravel(s)) for s in params.widths), jnp.ravel(params.outputs)]
    )


def from_vector(theta: jax.Array, rules: RuleBase) -> TSKParams:
    """Inverse of :func:`to_vector`: ``theta (D,)`` (or ``(..., D)``) with ``D = rules.num_parameters``.

    Raises ``ValueError`` for a wrong last axis, a NaN/inf entry or a log-width so negative that its
    width underflows to 0 (values checked where concrete)."""
    _check_rules(rules)
    check_shape("theta", theta, (..., rules.num_parameters),
                what=f"{sum(rules.num_sets)} centres, {sum(rules.num_sets)} log-widths, then {rules.num_outputs} outputs")
    check_finite("theta", theta)
    theta = jnp.asarray(theta)
    splits = np.cumsum([*rules.num_sets, *rules.num_sets])
    pieces = jnp.split(theta, splits, axis=-1)
    n = rules.num_inputs
    params = TSKParams(
        centres=tuple(pieces[:n]),
        widths=tuple(jnp.exp(p) for p in pieces[n : 2 * n]),
        outputs=pieces[2 * n],
    )
    for i, s in enumerate(params.widths):
        check_range(f"theta (widths of input {i}, exp of the log-widths)", s, 0.0, None, lo_open=True,
                    what=f"a log-width below log of the smallest {theta.dtype} underflows to width 0")
    return params


def make_params(centres: Sequence, widths: Sequence, outputs, rules: RuleBase, dtype=None) -> TSKParams:
    """Build and validate :class:`TSKParams` from nested sequences (public constructor).

    ``centres``/``widths``: one sequence ``(num_sets[i],)`` per input; ``outputs``: ``(num_outputs,)``."""
    _check_rules(rules)
    for part, value in (("centres", centres), ("widths", widths)):
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise TypeError(f"{part}: expected a sequence of {rules.num_inputs} arrays (one per input), "
                            f"got {type(value).__name__}")
        if len(value) != rules.num_inputs:
            raise ValueError(f"{part}: expected {rules.num_inputs} arrays (one per input of the rule base), "
                             f"got {len(value)}")
        for i, v in enumerate(value):
            shape_of(f"{part}[{i}]", v)
    shape_of("outputs", outputs)
    params = TSKParams(
        centres=tuple(jnp.asarray(c, dtype=dtype) for c in centres),
        widths=tuple(jnp.asarray(s, dtype=dtype) for s in widths),
        outputs=jnp.asarray(outputs, dtype=dtype),
    )
    validate_params(params, rules)
    return params


def output_surface(params: TSKParams, rules: RuleBase, grid: jax.Array) -> jax.Array:
    """Output on a grid of inputs ``(G, num_inputs)`` -> ``(G,)`` (Fig. 7 surfaces, Table II); validated."""
    _check_rules(rules)
    check_shape("grid", grid, (None, rules.num_inputs), what="one row per grid point, one column per input")
    grid = _check_call(params, rules, grid, "grid")
    return _tsk_output(params, rules, grid)


def input_grid(num_inputs: int, points_per_axis: int, fixed: dict[int, float] | None = None) -> jax.Array:
    """A regular grid over ``[0, 1]^num_inputs``, ``(points^k, num_inputs)``; ``fixed`` pins inputs to values.

    ``num_inputs`` >= 1, ``points_per_axis`` >= 2 (integers), ``fixed``: ``{input index: finite value}``."""
    num_inputs = check_int("num_inputs", num_inputs, 1)
    points_per_axis = check_int("points_per_axis", points_per_axis, 2)
    fixed = {} if fixed is None else fixed
    if not isinstance(fixed, dict):
        raise TypeError(f"fixed: expected a dict {{input index: value}}, got {type(fixed).__name__}")
    for i, value in fixed.items():
        check_int("fixed (input index)", i, 0)
        if i >= num_inputs:
            raise ValueError(f"fixed: input index {i} out of range; expected 0 <= index < {num_inputs}")
        check_real(f"fixed[{i}]", value)
    axes = [
        np.array([fixed[i]]) if i in fixed else np.linspace(0.0, 1.0, points_per_axis) for i in range(num_inputs)
    ]
    mesh = np.meshgrid(*axes, indexing="ij")
    return jnp.asarray(np.stack([m.ravel() for m in mesh], axis=-1))
