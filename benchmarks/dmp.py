"""Benchmark of the extended DMP (Carrera et al. 2014 eq. 1-10): fits and 8-DoF rollouts per second.

* Fits: B skills (3 demonstrations x 200 samples, 8 DoF, K = 20, consistent variant) fitted in one
  vmapped, jitted call, for B = 1 ... 1e4, against the NumPy implementation of the same equations
  (``benchmarks/numpy_baselines.py``) looping over skills.
* Rollouts: B reproductions of 1,000 steps (8 DoF, K = 20, from B different starts) in one call, for
  B = 1 ... 1e5, against the NumPy rollout vectorised over the batch and looping over time.
Goal on one H100: at least 1e5 8-DoF rollouts per second.

    python -m benchmarks.dmp [--quick] [--no-report]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import add_row, append_report, time_call
from benchmarks.numpy_baselines import dmp_fit_numpy, dmp_rollout_numpy
from vjax.data.demonstrations import valve_reaching_demonstrations
from vjax.dmp import DMPConfig, RolloutConfig, fit_from_arrays, fit_many, initial_state, prepare_demonstrations, rollout
from vjax.dmp.frames import POSE8_ANGLE_DIMS


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--fit-sizes", type=int, nargs="+", default=None, help="skills per fit call")
    parser.add_argument("--skip-rollouts", action="store_true")
    args = parser.parse_args(argv)
    config = DMPConfig(num_gaussians=20, kp_min=20.0, kp_max=200.0, angle_dims=POSE8_ANGLE_DIMS)
    times, positions = valve_reaching_demonstrations(jax.random.key(0), num_demos=3, num_dofs=8, dt=0.05,
                                                     duration_range_s=(9.95, 9.95))
    demos = prepare_demonstrations(times, positions, config=config)
    fit_sizes = args.fit_sizes or ([1, 10, 100] if args.quick else [1, 10, 100, 1000, 10_000, 100_000])
    rows = []
    fit_batch = jax.jit(jax.vmap(lambda d: fit_from_arrays(d, config)))
    fit_chunked = jax.jit(lambda d: fit_many(d, config, 1024))  # bounded memory above 1e4 skills
    single = [np.asarray(a) for a in (demos.time, demos.position, demos.velocity, demos.acceleration)]
    start = time.perf_counter()
    numpy_fits = 3
    for _ in range(numpy_fits):
        dmp_fit_numpy(list(single[0]), list(single[1]), list(single[2]), list(single[3]), 20, 20.0, 200.0)
    numpy_fit_s = (time.perf_counter() - start) / numpy_fits
    for size in fit_sizes:
        batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (size,) + x.shape), demos)
        if size <= 1024:
            seconds = time_call(fit_batch, batch, repeats=2)
        else:  # compile once, then time a single call (a warm-up call would double a long run)
            compiled = fit_chunked.lower(batch).compile()
            start = time.perf_counter()
            jax.block_until_ready(compiled(batch))
            seconds = time.perf_counter() - start
        add_row(rows, [size, seconds, size / seconds, numpy_fit_s * size, 1 / numpy_fit_s, numpy_fit_s * size / seconds])
    text = append_report("dmp: fits per second (8 DoF, K = 20, 3 demos x 200 samples, consistent)"
                         + (" [quick]" if args.quick else ""),
                         ["skills", "vjax s", "vjax fits/s", "numpy s (est.)", "numpy fits/s", "speed-up"], rows,
                         "NumPy timed on one skill and scaled linearly (a loop over skills). Above 1024 skills "
                         "the fit runs in chunks of 1024 (vjax.dmp.fit_many).",
                         write=not args.no_report)
    print(text)

    if args.skip_rollouts:
        return
    model = fit_from_arrays(demos, config)
    steps = 1000
    rollout_config = RolloutConfig(num_steps=steps, dt=0.01)
    final_only = jax.jit(jax.vmap(lambda s: rollout(model, initial_state(model, s), rollout_config).position[-1]))
    sizes = [1, 100, 10_000] if args.quick else [1, 100, 10_000, 100_000]
    rows = []
    m = jax.tree.map(np.asarray, model)
    for size in sizes:
        starts = np.asarray(model.attractors[0]) + 0.1 * np.random.default_rng(0).standard_normal((size, 8))
        seconds = time_call(final_only, jnp.asarray(starts, model.attractors.dtype), repeats=2)
        numpy_size = min(size, 1000)
        start = time.perf_counter()
        dmp_rollout_numpy(m.time_centres, m.time_width, m.attractors, m.stiffness, m.damping, float(m.alpha),
                          float(m.duration), starts[:numpy_size], steps, 0.01)
        numpy_s = (time.perf_counter() - start) * size / numpy_size
        add_row(rows, [size, steps, seconds, size / seconds, size * steps / seconds, numpy_s, size / numpy_s,
                     numpy_s / seconds])
    text = append_report("dmp: 8-DoF rollouts of 1,000 steps per second (K = 20)" + (" [quick]" if args.quick else ""),
                         ["rollouts", "steps", "vjax s", "rollouts/s", "steps/s", "numpy s", "numpy rollouts/s",
                          "speed-up"], rows,
                         "NumPy: vectorised over the batch, a Python loop over the 1,000 steps; timed on at most "
                         "1,000 rollouts and scaled linearly. Goal on one H100: >= 1e5 rollouts/s."
                         + ("" if args.quick else ""), write=not args.no_report)
    print(text)


if __name__ == "__main__":
    main()
