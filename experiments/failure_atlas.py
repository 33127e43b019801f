"""A failure atlas of the Girona 500: which targets stay reachable under every single-thruster failure.

For every horizontal thruster (surge port, surge starboard, sway; a heave failure is handled by the
depth controller and listed for completeness) x a grid of health values x a set of targets, search a
state-dependent Fourier policy (order 3, on the three horizontal thrusters; a thruster at health h
delivers h of its thrust, so partial failures use what is left) with CMA-ES, all cells in ONE vmapped
call sharded over the local devices. A target counts as reachable when the best policy ends within
0.2 m of it (Kormushev et al., "Robot Learning for Persistent Autonomy" §4, cost eq. 8).

Writes ``atlas.csv`` (thruster, health, target, reachable, final distance, cost) and ``summary.json``,
and prints the table.

    python -m experiments.failure_atlas --quick
"""

from __future__ import annotations

import itertools
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import Progress, base_parser, format_table
from vjax.auv.params import THRUSTER_NAMES, cola2_params
from vjax.io import write_csv, write_json
from vjax.optim import CMAES
from vjax.parallel import sharded_vmap
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import choose_engine


def main(argv=None):
    parser = base_parser(__doc__.splitlines()[0], "results/failure_atlas")
    parser.add_argument("--engine", default="auto", choices=("auto", "matrix", "fleet", "fused"),
                        help="episode engine (vjax.policy.recovery_fleet); auto: fused on a GPU, else fleet")
    args = parser.parse_args(argv)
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
        return result.best_value, episode.final_distance, episode.finite

    progress(f"{len(cells)} cells (thruster x health x target), CMA-ES {generations} generations x 16 each, one call")
    start = time.perf_counter()
    cost, distance, finite = jax.block_until_ready(sharded_vmap(cell)(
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
    print(f"Failure atlas: reachable within 0.2 m (final distance m); {len(cells)} cells in {wall:.1f} s\n"
          + format_table(header, body, "{:.2f}"))
    return reachable


if __name__ == "__main__":
    main()
