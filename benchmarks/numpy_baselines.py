"""Straightforward NumPy implementations of vjax's hot paths: the baselines of the benchmarks and an
independent cross-check in the tests. Written from the papers' equations, not from vjax's code."""

from __future__ import annotations

import numpy as np


def tsk_output_numpy(centres, widths, outputs, table, num_sets, x):
    """Zero-order TSK (eq. 2 of Ahmadzadeh et al. 2013) by explicit product over the rule grid.

    centres / widths: lists of (N_i,) arrays; outputs (K,); table: rule -> output index (row-major over
    num_sets); x (N, n). Returns (N,).
    """
    n = x.shape[0]
    strengths = np.ones((n, 1))
    for i, (c, s) in enumerate(zip(centres, widths)):
        z = np.exp(-(((x[:, i:i + 1] - c[None, :]) / s[None, :]) ** 2))  # (N, N_i)
        strengths = (strengths[:, :, None] * z[:, None, :]).reshape(n, -1)
    y = np.asarray(outputs)[np.asarray(table)]
    return strengths @ y / strengths.sum(axis=1)


def split_theta(theta, num_sets):
    """Inverse of vjax.fuzzy.to_vector for one vector: centres, widths (exp of log), outputs."""
    offsets = np.cumsum([0, *num_sets, *num_sets])
    k = len(num_sets)
    centres = [theta[offsets[i]:offsets[i + 1]] for i in range(k)]
    widths = [np.exp(theta[offsets[k + i]:offsets[k + i + 1]]) for i in range(k)]
    return centres, widths, theta[offsets[-1]:]


def tuning_objective_numpy(thetas, inputs, targets, num_sets, table):
    """J = 1/2 sum (f - y)^2 for each row of thetas (P, D): a plain loop over the population."""
    values = np.empty(thetas.shape[0])
    for p, theta in enumerate(thetas):
        centres, widths, outputs = split_theta(theta, num_sets)
        residual = tsk_output_numpy(centres, widths, outputs, table, num_sets, inputs) - targets
        values[p] = 0.5 * np.sum(residual**2)
    return values
