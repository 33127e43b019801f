"""Trajectory-similarity metrics for reproductions (as used on the LASA handwriting benchmark,
Khansari-Zadeh & Billard 2011): RMSE after time alignment, dynamic time warping (DTW) distance,
swept error area (SEA) and final-point error. All pure JAX; DTW runs over anti-diagonals in one scan.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vjax.validation import check_array, check_int


def _check_path(name: str, path, dims: int | None = None) -> int:
    """``path (T, D)``, T >= 1, D >= 1 (``dims`` when given), finite where concrete; returns D."""
    shape = check_array(name, path, (None, dims), what="T samples x D dimensions")
    if shape[0] < 1 or shape[1] < 1:
        raise ValueError(f"{name}: expected at least one sample in at least one dimension, got shape {shape}")
    return shape[1]


def _check_pair(reproduction, demonstration, first: str = "reproduction", second: str = "demonstration"):
    dims = _check_path(first, reproduction)
    _check_path(second, demonstration, dims)


def resample(path, num_points: int):
    """Resample ``path (T, D)`` to ``num_points`` samples uniform in normalised time (linear)."""
    _check_path("path", path)
    check_int("num_points", num_points, 2)
    path = jnp.asarray(path)
    t_old = jnp.linspace(0.0, 1.0, path.shape[0])
    t_new = jnp.linspace(0.0, 1.0, num_points)
    return jax.vmap(lambda column: jnp.interp(t_new, t_old, column), in_axes=1, out_axes=1)(path)


def time_aligned_rmse(reproduction, demonstration, num_points: int = 1000):
    """Root of the mean squared Euclidean distance after resampling both to ``num_points`` in
    normalised time. ``reproduction (T, D)``, ``demonstration (T', D)``; validated."""
    _check_pair(reproduction, demonstration)
    a, b = resample(reproduction, num_points), resample(demonstration, num_points)
    return jnp.sqrt(jnp.mean(jnp.sum(jnp.square(a - b), axis=-1)))


def dtw_distance(a, b):
    """DTW distance: the minimum over monotone alignments of the summed Euclidean distances.

    ``a (n, D)``, ``b (m, D)``; the recursion D[i, j] = c[i, j] + min(D[i-1, j], D[i, j-1], D[i-1, j-1])
    is evaluated one anti-diagonal i + j = k at a time (n + m - 1 scan steps, each vectorised).
    Validated: both 2-D with the same D, at least one sample, finite where concrete.
    """
    _check_pair(a, b, "a", "b")
    a, b = jnp.asarray(a), jnp.asarray(b)
    n, m = a.shape[0], b.shape[0]
    cost = jnp.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    inf = jnp.asarray(jnp.inf, cost.dtype)
    rows = jnp.arange(n + 1)
    diagonal0 = jnp.full(n + 1, inf).at[0].set(0.0)  # cells (i, 0 - i): only (0, 0)
    diagonal1 = jnp.full(n + 1, inf)  # cells on i + j = 1 are borders

    def body(carry, k):
        before, last = carry  # diagonals k - 2 and k - 1, indexed by i
        cols = k - rows
        valid = (rows >= 1) & (cols >= 1) & (cols <= m)
        c = cost[jnp.clip(rows - 1, 0, n - 1), jnp.clip(cols - 1, 0, m - 1)]
        up = jnp.concatenate([jnp.full(1, inf), last[:-1]])  # (i - 1, j)
        diag = jnp.concatenate([jnp.full(1, inf), before[:-1]])  # (i - 1, j - 1)
        left = last  # (i, j - 1)
        current = jnp.where(valid, c + jnp.minimum(jnp.minimum(up, diag), left), inf)
        return (last, current), None

    (_, final), _ = jax.lax.scan(body, (diagonal0, diagonal1), jnp.arange(2, n + m + 1))
    return final[n]


def _triangle_area(p0, p1, p2):
    u, v = p1 - p0, p2 - p0
    uu, vv, uv = jnp.sum(u * u, -1), jnp.sum(v * v, -1), jnp.sum(u * v, -1)
    return 0.5 * jnp.sqrt(jnp.maximum(uu * vv - uv * uv, 0.0))


def swept_error_area(reproduction, demonstration, num_points: int = 1000):
    """SEA: the area swept between the two paths after time alignment, summed over the quadrilaterals
    (a_i, a_{i+1}, b_{i+1}, b_i), each split into two triangles (any dimension). Validated as
    :func:`time_aligned_rmse`."""
    _check_pair(reproduction, demonstration)
    a, b = resample(reproduction, num_points), resample(demonstration, num_points)
    return jnp.sum(_triangle_area(a[:-1], a[1:], b[1:]) + _triangle_area(a[:-1], b[1:], b[:-1]))


def final_point_error(reproduction, demonstration):
    """Euclidean distance between the last points of ``reproduction (T, D)`` and ``demonstration (T', D)``."""
    _check_pair(reproduction, demonstration)
    reproduction, demonstration = jnp.asarray(reproduction), jnp.asarray(demonstration)
    return jnp.linalg.norm(reproduction[-1] - demonstration[-1])
