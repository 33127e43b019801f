"""Matrix products at true float32 (or float64) precision, for all of vjax.

On NVIDIA GPUs since Ampere, JAX computes a float32 ``@``/``jnp.einsum`` in TensorFloat-32 by
default: the inputs are rounded to a 10-bit mantissa (JAX documentation, "Matmul precision"). That is
a fine default for neural networks but not for a simulator or a least-squares fit. On an H100 it made
the matrix form of the Girona 500 episodes (``vjax.auv.fossen``) differ in cost from the component form
(``vjax.auv.fleet``, elementwise, no matrix products) by 2 % for 64 random policies, while on a CPU both
agree to 1e-5 (docs/benchmarks.md, 2026-12-15). Every matrix product in vjax therefore goes through
:func:`matmul` or :func:`einsum`, which ask for ``Precision.HIGHEST``; on a CPU this changes nothing.
``tests/test_numerics.py`` checks that the jaxprs of the library's entry points hold no product of
lower precision.

:func:`safe_norm`: a Euclidean norm whose gradient at 0 is 0 (``jnp.linalg.norm``'s is NaN there), for norms
of sensor readings that are differentiated through (the force level, distances).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

HIGHEST = jax.lax.Precision.HIGHEST


def matmul(a, b):
    """``a @ b`` at full precision (``jnp.matmul`` semantics: batching, vectors)."""
    return jnp.matmul(a, b, precision=HIGHEST)


def einsum(subscripts: str, *operands):
    """``jnp.einsum(subscripts, *operands)`` at full precision."""
    return jnp.einsum(subscripts, *operands, precision=HIGHEST)


def safe_norm(x, axis=-1):
    """Euclidean norm over ``axis`` with gradient 0 (not NaN) at x = 0."""
    squared = jnp.sum(jnp.square(x), axis=axis)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)
