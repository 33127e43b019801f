"""A failure atlas of the Girona 500: which targets stay reachable under every single-thruster failure.

For every horizontal thruster (surge port, surge starboard, sway; a heave failure is handled by the
depth controller and listed for completeness) x a grid of health values x a set of targets, search a
state-dependent Fourier policy (order 3, on the three horizontal thrusters; a thruster at health h
delivers h of its thrust, so partial failures use what is left) with CMA-ES, all cells in ONE vmapped
call sharded over the local devices. A target counts as reachable when the best policy ends within
0.2 m of it (Kormushev et al., "Robot Learning for Persistent Autonomy" §4, cost eq. 8).

Writes ``atlas.csv`` (thruster, health, target, reachable, final distance, cost), ``summary.json`` and
``atlas.png`` (one heatmap per target: final distance over failed thruster x health, reachable cells
marked), and prints the table.

    python -m experiments.failure_atlas --quick
"""

from __future__ import annotations

import itertools
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import Progress, base_parser, cli, compiler_options, format_table, parse_args, status_note
from vjax.auv.params import THRUSTER_NAMES, cola2_params
from vjax.io import save_figure, write_csv, write_json
from vjax.optim import CMAES
from vjax.parallel import sharded_vmap
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import choose_engine

QUICK_TIME = "8 cells, about 15 s on 2 CPU cores"


def main(argv=None):
    parser = base_parser(__doc__, "results/failure_atlas", quick=QUICK_TIME)
    parser.add_argument("--engine", default="auto", choices=("auto", "matrix", "fleet", "fused"),
                        help="episode engine (vjax.policy.recovery_fleet); auto: fused on a GPU, else fleet")
    args = parse_args(parser, argv)
    engine = choose_engine(args.engine)
    progress = Progress("failure_atlas")
    if args.quick:
        thrusters, healths, generations = (1, 4), (0.0, 0.5), 8
        targets = ((3.0, 0.0), (0.0, 3.0))
    else:
        thrusters, healths, generations = (0, 1, 2, 4), (0.0, 0.25, 0.5, 0.75, 1.0), 120
        targets = ((3.0, 0.0), (0.0, 3.0), (-3.0, 0.0), (2.0, 2.0), (0.0, -3.0))
    params = cola2_params()
    task = recovery.RecoveryTask()
    controlled = recovery.HORIZONTAL_THRUSTERS
    policy = FourierPolicy(kind="state", num_outputs=len(controlled))
    cells = list(itertools.product(thrusters, healths, targets))
    health = np.ones((len(cells), 5))
    for c, (thruster, h, _) in enumerate(cells):
        health[c, thruster] = h
    target = np.array([t for _, _, t in cells])
    dim = policy.num_parameters
    optimiser = CMAES(initial_std=0.3, population_size=16)
    bounds = (-jnp.ones(dim), jnp.ones(dim))

    def cell(key, health_row, target_xy):
        objective = recovery.recovery_objective(params, health_row, policy, controlled, task, target_xy, engine)
        result = optimiser.run(key, objective, jnp.zeros(dim), generations, bounds)
        episode = recovery.policy_episode(params, health_row, policy, result.best_x, controlled, task,
                                          target_xy=target_xy)
        return result.best_value, episode.final_distance, episode.finite, result

    progress(f"{len(cells)} cells (thruster x health x target), CMA-ES {generations} generations x 16 each, one call")
    start = time.perf_counter()
    options = compiler_options(args.quick)
    run = jax.jit(jax.vmap(cell), compiler_options=options) if options else sharded_vmap(cell)
    cost, distance, finite, results = jax.block_until_ready(run(
        jax.random.split(jax.random.key(args.seed), len(cells)), jnp.asarray(health, jnp.float32),
        jnp.asarray(target, jnp.float32)))
    wall = time.perf_counter() - start
    cost, distance, finite = map(np.asarray, (cost, distance, finite))
    reachable = finite & (distance < task.stop_radius_m + 1e-6)
    rows = [[THRUSTER_NAMES[t], h, f"({x:g}, {y:g})", bool(r), float(d), float(c)]
            for (t, h, (x, y)), r, d, c in zip(cells, reachable, distance, cost)]
    write_csv(args.out / "atlas.csv", ["failed_thruster", "health", "target_xy_m", "reachable", "final_distance_m",
                                       "cost"], rows)
    write_json(args.out / "summary.json", {
        "cells": len(cells), "wall_s": wall, "generations": generations, "population": 16,
        "diverged": int((~finite).sum()),
        "reachable_fraction": float(reachable.mean()),
        "table": [dict(zip(("failed_thruster", "health", "target", "reachable", "final_distance_m", "cost"), r))
                  for r in rows],
    })
    header = ["failed thruster", "health", *[f"({x:g},{y:g})" for x, y in targets]]
    body = []
    for t in thrusters:
        for h in healths:
            marks = []
            for tg in targets:
                i = cells.index((t, h, tg))
                marks.append(f"{'yes' if reachable[i] else 'no '} {distance[i]:.2f}")
            body.append([THRUSTER_NAMES[t], h, *marks])
    plot(args.out, thrusters, healths, targets, cells, distance, reachable, task.stop_radius_m, generations)
    note = status_note(results, "CMA-ES over the atlas cells")
    print(f"Failure atlas: reachable within {task.stop_radius_m:g} m (final distance m); {len(cells)} cells in "
          f"{wall:.1f} s\n" + format_table(header, body, "{:.2f}") + (f"\nnote: {note}" if note else ""), flush=True)
    return reachable


def plot(out, thrusters, healths, targets, cells, distance, reachable, radius, generations):
    """One heatmap per target: the best policy's final distance [m] for every failed thruster x health,
    reachable cells (within ``radius``) outlined and marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    grids = np.full((len(targets), len(thrusters), len(healths)), np.nan)
    marks = np.zeros(grids.shape, bool)
    for c, (t, h, tg) in enumerate(cells):
        index = targets.index(tg), thrusters.index(t), healths.index(h)
        grids[index], marks[index] = distance[c], reachable[c]
    finite = grids[np.isfinite(grids)]
    norm = LogNorm(max(min(finite.min(), radius) / 2, 1e-3), max(finite.max(), 2 * radius)) if finite.size else None
    panel = max(2.6, 0.9 * len(healths))
    cols = min(3, len(targets))
    rows = -(-len(targets) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(max(8.0, 2.5 + panel * cols), (1.4 + 0.5 * len(thrusters)) * rows + 0.8),
                             squeeze=False, constrained_layout=True, sharey=True)
    for ax in axes.ravel()[len(targets):]:
        ax.axis("off")
    for k, ((x, y), ax) in enumerate(zip(targets, axes.ravel())):
        im = ax.imshow(np.ma.masked_invalid(grids[k]), cmap="viridis_r", norm=norm, aspect="auto")
        ax.set_facecolor("0.85")
        for (i, j), d in np.ndenumerate(grids[k]):
            ax.text(j, i, "diverged" if not np.isfinite(d) else f"{d:.3f}" + (" ok" if marks[k, i, j] else ""),
                    ha="center", va="center", fontsize=8,
                    color="white" if np.isfinite(d) and norm(d) > 0.55 else "black")
            if marks[k, i, j]:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=2))
        ax.set_xticks(range(len(healths)), [f"{h:g}" for h in healths])
        ax.set_xlabel("its health (1 = healthy)", fontsize=8)
        ax.set_yticks(range(len(thrusters)), [THRUSTER_NAMES[t] for t in thrusters])
        if k % cols == 0:
            ax.set_ylabel("failed thruster")
        ax.set_title(f"target ({x:g}, {y:g}) m", fontsize=9)
    if norm is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), label="final distance to target [m]")
    fig.suptitle(f"Girona 500 failure atlas: best state-dependent Fourier policy (order 3),\nCMA-ES {generations} "
                 f"generations x 16; red box: target reached (final distance < {radius:g} m)", fontsize=9)
    save_figure(fig, out / "atlas.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(cli(main))
