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


def validate_params(params: TSKParams, rules: RuleBase) -> None:
    """Raise ``ValueError`` unless ``params`` matches ``rules`` and is finite with positive widths.

    Call at a public boundary, outside ``jit`` (it reads concrete values).
    """
    if len(params.centres) != rules.num_inputs or len(params.widths) != rules.num_inputs:
        raise ValueError(
            f"parameters have {len(params.centres)} centre and {len(params.widths)} width arrays, "
            f"the rule base expects {rules.num_inputs} inputs"
        )
    for i, (c, s, n) in enumerate(zip(params.centres, params.widths, rules.num_sets)):
        c, s = np.asarray(c), np.asarray(s)
        if c.shape != (n,) or s.shape != (n,):
            raise ValueError(f"input {i}: centres {c.shape} and widths {s.shape} must both have shape ({n},)")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(s))):
            raise ValueError(f"input {i}: centres and widths must be finite, got {c} and {s}")
        if np.any(s <= 0):
            raise ValueError(f"input {i}: widths must be > 0, got {s}")
    y = np.asarray(params.outputs)
    if y.shape != (rules.num_outputs,):
        raise ValueError(f"outputs have shape {y.shape}, the rule base expects ({rules.num_outputs},)")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"output constants must be finite, got {y}")


def validate_inputs(inputs, num_inputs: int, name: str = "inputs") -> np.ndarray:
    """Check a batch of fuzzy-system inputs ``(..., num_inputs)``: right last axis, finite values."""
    x = np.asarray(inputs)
    if x.ndim < 1 or x.shape[-1] != num_inputs:
        raise ValueError(f"{name} must have shape (..., {num_inputs}), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contain NaN or inf ({int(np.sum(~np.isfinite(x)))} entries); expected finite values")
    return x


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
    """Gaussian memberships ``Z = exp(-((x - c)/sigma)^2)``, one ``(..., num_sets[i])`` array per input."""
    return tuple(jnp.exp(z) for z in log_memberships(params, x))


def log_firing_strengths(params: TSKParams, x: jax.Array) -> jax.Array:
    """Log of the product-inference firing strengths of every grid rule: ``(..., num_rules)``, row-major."""
    logs = log_memberships(params, x)
    total = logs[0]
    for z in logs[1:]:
        total = total[..., :, None] + z[..., None, :]
        total = total.reshape(*total.shape[:-2], -1)
    return total


def normalised_firing_strengths(params: TSKParams, x: jax.Array) -> jax.Array:
    """``w_r / sum_r w_r`` for every rule, ``(..., num_rules)``; computed as a softmax (no 0/0)."""
    return jax.nn.softmax(log_firing_strengths(params, x), axis=-1)


def rule_outputs(params: TSKParams, rules: RuleBase) -> jax.Array:
    """The consequent y of every grid rule, ``(num_rules,)``."""
    return params.outputs[jnp.asarray(rules.table)]


def tsk_output(params: TSKParams, rules: RuleBase, x: jax.Array) -> jax.Array:
    """Output of the zero-order TSK system, eq. 2 (2013 paper): ``f = sum w_r y_r / sum w_r``.

    Args:
      params: the tunable parameters.
      rules: the static rule base.
      x: inputs ``(..., num_inputs)``.
    Returns:
      ``(...,)`` outputs, always within ``[min y, max y]``.
    """
    x = jnp.asarray(x)
    return matmul(normalised_firing_strengths(params, x), rule_outputs(params, rules))


def to_vector(params: TSKParams) -> jax.Array:
    """Flatten to the unconstrained optimisation vector ``[centres..., log widths..., outputs]``, ``(D,)``."""
    return jnp.concatenate(
        [*map(jnp.ravel, params.centres), *(jnp.log(jnp.ravel(s)) for s in params.widths), jnp.ravel(params.outputs)]
    )


def from_vector(theta: jax.Array, rules: RuleBase) -> TSKParams:
    """Inverse of :func:`to_vector`: ``theta (D,)`` with ``D = rules.num_parameters``."""
    if theta.shape[-1] != rules.num_parameters:
        raise ValueError(f"parameter vector has length {theta.shape[-1]}, the rule base needs {rules.num_parameters}")
    splits = np.cumsum([*rules.num_sets, *rules.num_sets])
    pieces = jnp.split(theta, splits, axis=-1)
    n = rules.num_inputs
    return TSKParams(
        centres=tuple(pieces[:n]),
        widths=tuple(jnp.exp(p) for p in pieces[n : 2 * n]),
        outputs=pieces[2 * n],
    )


def make_params(centres: Sequence, widths: Sequence, outputs, rules: RuleBase, dtype=None) -> TSKParams:
    """Build and validate :class:`TSKParams` from nested sequences (public constructor)."""
    params = TSKParams(
        centres=tuple(jnp.asarray(c, dtype=dtype) for c in centres),
        widths=tuple(jnp.asarray(s, dtype=dtype) for s in widths),
        outputs=jnp.asarray(outputs, dtype=dtype),
    )
    validate_params(params, rules)
    return params


def output_surface(params: TSKParams, rules: RuleBase, grid: jax.Array) -> jax.Array:
    """Output on a grid of inputs ``(G, num_inputs)`` -> ``(G,)`` (Fig. 7 surfaces, Table II)."""
    return tsk_output(params, rules, grid)


def input_grid(num_inputs: int, points_per_axis: int, fixed: dict[int, float] | None = None) -> jax.Array:
    """A regular grid over ``[0, 1]^num_inputs``, ``(points^k, num_inputs)``; ``fixed`` pins inputs to values."""
    fixed = fixed or {}
    axes = [
        np.array([fixed[i]]) if i in fixed else np.linspace(0.0, 1.0, points_per_axis) for i in range(num_inputs)
    ]
    mesh = np.meshgrid(*axes, indexing="ij")
    return jnp.asarray(np.stack([m.ravel() for m in mesh], axis=-1))
