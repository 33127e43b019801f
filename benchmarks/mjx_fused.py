"""Benchmark of the model-specific step of the vehicle + arm world (:mod:`vjax.sim.fused`) beside the MJX
world's own step, MuJoCo C, and one generation of the population search (issue 11's goals).

The world (``--world``) is ``vehicle+arm`` of :mod:`benchmarks.mjx` (the Girona 500 with the actuated ECA
arm, its joint-limit rows, 2 ms MuJoCo steps, float32) or ``vehicle+arm+panel`` (every end-effector pressed
on valve handle 1: the contact, valve friction and limit rows live, solved by the fused step's Newton
iterations), with the same random worlds (:func:`benchmarks.mjx.world_inputs`).
Rows, measured in the same run so that the ratios are honest:

* ``MuJoCo C`` on this host (one thread and all cores; :func:`benchmarks.mjx.measure_c`);
* ``hydro (World.physics_step)``: the MJX world's step (:func:`benchmarks.mjx.measure_mjx`), the baseline;
* ``fused xla`` / ``fused pallas``: :meth:`vjax.sim.fused.FusedArmWorld.rollout`, S steps with the action
  held, as one ``fori_loop`` of the component step under XLA, or one Pallas kernel (each program a block
  of worlds, every step in registers);
* ``generation``: 4,096 episodes of 60 s at 10 Hz (50 MuJoCo steps per action: 1.23e8 world-steps) as
  :meth:`~vjax.sim.fused.FusedArmWorld.episode`, goal < 5 s; with ``--mjx-generation`` also the MJX
  world's own (:func:`benchmarks.mjx.measure_generation`).

Agreement: the fused step's state after S steps against the MJX world's on the same N worlds (float32
both; the float64 agreement is tests/test_sim_fused.py's) is reported in the notes.

    python -m benchmarks.mjx_fused [--quick] [--world vehicle+arm+panel] [--sizes N ...] [--no-report] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import mjx as bench_mjx
from benchmarks.common import add_row, append_report, goal_device_note, report_failure, time_call
from vjax.sim.fused import FusedArmWorld

WORLDS = ("vehicle+arm", "vehicle+arm+panel")


def world_name(fused: FusedArmWorld) -> str:
    return WORLDS[1] if fused.model.panel else WORLDS[0]


def measure_fused(bench, fused: FusedArmWorld, backend: str, n: int) -> None:
    """One row: S fused steps of ``n`` worlds."""
    d, thrust, params, action = bench_mjx.world_inputs(fused.world, n, seed=n)
    args = (d.qpos, d.qvel, thrust, action, params.health)
    start = time.perf_counter()  # the rollout's own jit: with a persistent cache, agreement() reuses it
    compiled = fused._rollout_jit.lower(*args, num_steps=bench.steps, backend=backend, block_size=None,
                                        interpret=None).compile()
    compile_s = time.perf_counter() - start
    seconds = time_call(compiled, *args, repeats=2, min_seconds=0.2)
    qpos = compiled(*args)[0]
    if not bool(jnp.all(jnp.isfinite(qpos))):
        raise FloatingPointError(f"fused {backend} N={n}: non-finite state after {bench.steps} steps")
    rate = n * bench.steps / seconds
    name = world_name(fused)
    one, every = bench.c_rates.get((name, "1"), float("nan")), bench.c_rates.get((name, "all"), float("nan"))
    variant = ", line search unrolled" if fused.model.unroll_line_search else ""
    add_row(bench.rows, [name, f"fused {backend} (vjax.sim.fused{variant})", n, bench.steps, seconds, rate, rate / one,
                         rate / every, compile_s, ""])


def agreement(bench, fused: FusedArmWorld, backend: str, n: int) -> dict:
    """Max |qpos| and |qvel| differences after S steps between the fused step and World.physics_step."""
    world = fused.world
    d, thrust, params, action = bench_mjx.world_inputs(world, n, seed=n)  # measure_fused's / measure_mjx's worlds
    ref_d, ref_thrust = bench_mjx.hydro_runner(world, bench.steps)(d, thrust, params, action)
    qpos, qvel, out_thrust = fused.rollout(d.qpos, d.qvel, thrust, action, params.health, bench.steps, backend=backend)
    return dict(backend=backend, n=n, steps=bench.steps,
                max_qpos_error=float(jnp.max(jnp.abs(qpos - ref_d.qpos))),
                max_qvel_error=float(jnp.max(jnp.abs(qvel - ref_d.qvel))),
                max_thrust_error=float(jnp.max(jnp.abs(out_thrust - ref_thrust))),
                max_qvel=float(jnp.max(jnp.abs(ref_d.qvel))))


def measure_generation(bench, fused: FusedArmWorld, backend: str, episodes: int, duration_s: float,
                       timestep: float) -> dict:
    """One generation of fused episodes (random thrust commands every 0.1 s, arm targets held)."""
    substeps = max(1, int(round(bench_mjx.CONTROL_DT / timestep)))
    control_steps = max(1, int(round(duration_s / bench_mjx.CONTROL_DT)))
    d, thrust, params, action = bench_mjx.world_inputs(fused.world, episodes, seed=1)
    rng = np.random.default_rng(2)
    actions = jnp.broadcast_to(action[:, None], (episodes, control_steps, action.shape[1]))
    actions = actions.at[..., :5].set(jnp.asarray(rng.uniform(-60, 60, (episodes, control_steps, 5)), actions.dtype))
    args = (d.qpos, d.qvel, thrust, actions, params.health)
    run = jax.jit(lambda *a: fused._episode(*a, substeps=substeps, backend=backend, block_size=None,
                                            interpret=None)[0])
    start = time.perf_counter()
    compiled = run.lower(*args).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    qpos = jax.block_until_ready(compiled(*args))
    seconds = time.perf_counter() - start
    world_steps = episodes * control_steps * substeps
    name = world_name(fused)
    one, every = bench.c_rates.get((name, "1"), float("nan")), bench.c_rates.get((name, "all"), float("nan"))
    rate = world_steps / seconds
    add_row(bench.rows, [name, f"generation: {episodes} episodes x {duration_s:g} s, fused {backend} episode",
                         episodes, control_steps * substeps, seconds, rate, rate / one, rate / every, compile_s, ""])
    return dict(backend=backend, episodes=episodes, duration_s=duration_s, substeps=substeps, world_steps=world_steps,
                wall_s=seconds, compile_s=compile_s, rate=rate, finite=bool(jnp.all(jnp.isfinite(qpos))))


def notes(bench, fused: FusedArmWorld, generations: list, checks: list, quick: bool) -> str:
    name = world_name(fused)
    goal = bench_mjx.GOALS[name]
    what = (f"every end-effector pressed on valve handle 1 (contact, valve friction and limit rows live; the fused "
            f"step's {fused.model.solver_iterations} Newton iterations with {fused.model.ls_iterations}-step exact line "
            f"searches{' (unrolled)' if fused.model.unroll_line_search else ''} in every world)"
            if fused.model.panel else "joint-limit rows")
    lines = [f"{name} world of benchmarks/mjx.py (actuated arm, {what}, MuJoCo step 2 ms, float32). hydro: "
             "the MJX world's World.physics_step (baseline); fused: vjax.sim.fused.FusedArmWorld.rollout, the same "
             "physics written out for this tree (backend xla: a fori_loop of the component step; pallas: one kernel, "
             "every step in registers); no sensors are evaluated by the fused step. x C: over MuJoCo C (stock "
             "physics, float64) on 1 thread / all cores of this host."]
    fused_rows = [r for r in bench.rows if r[1].startswith("fused") and r[2] >= bench_mjx.GOAL_N]
    hydro = {r[2]: r[5] for r in bench.rows if r[1].startswith("hydro (")}
    if fused_rows:
        best = max(fused_rows, key=lambda r: r[5])
        verdict = "met" if best[5] >= goal else "MISSED"
        lines.append(f"Goal {name} >= {goal:.0e} world-steps/s at N >= {bench_mjx.GOAL_N}: {best[5]:.3g} ({best[1]}, "
                     f"N = {best[2]}; {verdict}{'; quick sizes, not the goal run' if quick else ''}){goal_device_note()}.")
        for r in fused_rows:
            if r[2] in hydro:
                lines.append(f"{r[1]} at N = {r[2]}: {r[5] / hydro[r[2]]:.1f}x the MJX world's step in this run.")
    for g in generations:
        verdict = ("met" if g["wall_s"] < bench_mjx.GENERATION_GOAL_S else "MISSED") if g["episodes"] >= 4096 \
            else "not the goal size"
        lines.append(f"Generation, fused {g['backend']}: {g['episodes']} episodes x {g['duration_s']:g} s ({g['substeps']} "
                     f"MuJoCo steps per 0.1 s action, {g['world_steps']:.3g} world-steps): {g['wall_s']:.3g} s run + "
                     f"{g['compile_s']:.3g} s compile (goal < {bench_mjx.GENERATION_GOAL_S:g} s: {verdict})"
                     f"{goal_device_note()}.")
    if bench.generation:
        g = bench.generation
        lines.append(f"Generation, MJX World.rollout in this run: {g['wall_s']:.3g} s run + {g['compile_s']:.3g} s compile.")
    for c in checks:
        lines.append(f"Agreement, fused {c['backend']} vs World.physics_step (float32, {c['n']} worlds, {c['steps']} "
                     f"steps): max |qpos| difference {c['max_qpos_error']:.2g}, max |qvel| difference "
                     f"{c['max_qvel_error']:.2g} (max |qvel| {c['max_qvel']:.2g}), thrust {c['max_thrust_error']:.2g}.")
    if bench.skipped:
        lines.append("Skipped when the time budget ran out: " + ", ".join(bench.skipped) + ".")
    lines += list(bench.failures.values())
    return " ".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a CPU smoke run)")
    parser.add_argument("--world", choices=WORLDS, default=WORLDS[0])
    parser.add_argument("--solver-iterations", type=int, default=8, help="the panel world's Newton iterations")
    parser.add_argument("--ls-iterations", type=int, default=8, help="the panel world's line-search steps")
    parser.add_argument("--unroll-line-search", action="store_true",
                        help="the panel world's line search as straight-line code (fewer XLA:GPU loop iterations)")
    parser.add_argument("--no-report", action="store_true", help="do not append to docs/benchmarks.md")
    parser.add_argument("--sizes", type=int, nargs="+", default=None,
                        help="numbers of parallel worlds (default 1024 4096 16384 32768 65536; quick 4)")
    parser.add_argument("--hydro-sizes", type=int, nargs="*", default=None,
                        help="N at which the MJX world's step is timed as the baseline (default 32768; quick 4)")
    parser.add_argument("--backends", nargs="+", default=None, choices=("pallas", "xla"),
                        help="default pallas and xla; the panel world xla only (its Pallas kernel's GPU compile did "
                             "not finish in 8.5 minutes on an H200, 2026-12-25)")
    parser.add_argument("--xla-sizes", type=int, nargs="*", default=None,
                        help="the N at which the xla backend is timed (default: --sizes)")
    parser.add_argument("--check-n", type=int, default=None,
                        help="worlds of the agreement check (default 1024; quick 4; the same N as a timed row "
                             "reuses its compiled programs through a persistent compilation cache)")
    parser.add_argument("--steps", type=int, default=None, help="MuJoCo steps per timed call (default 50; quick 3)")
    parser.add_argument("--generation", type=int, nargs=2, default=None, metavar=("EPISODES", "SECONDS"),
                        help="the generation (default 4096 60, none for the panel world; quick 4 0.2; 0 0: skip)")
    parser.add_argument("--generation-backends", nargs="*", default=None, choices=("pallas", "xla"),
                        help="the backends of the generation rows (default: --backends)")
    parser.add_argument("--mjx-generation", action="store_true", help="also time the MJX world's generation")
    parser.add_argument("--timestep", type=float, default=0.002)
    parser.add_argument("--budget-s", type=float, default=None, help="stop starting rows after this (default 400)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks_mjx_fused"))
    args = parser.parse_args(argv)
    if args.backends is None:
        args.backends = ("xla",) if args.world == WORLDS[1] else ("pallas", "xla")
    sizes = args.sizes or ([4] if args.quick else [1024, 4096, 16_384, 32_768, 65_536])
    hydro_sizes = args.hydro_sizes if args.hydro_sizes is not None else ([4] if args.quick else [32_768])
    episodes, duration = args.generation or ((4, 0.2) if args.quick else (0, 0.0) if args.world == WORLDS[1]
                                             else (4096, 60.0))
    budget = args.budget_s if args.budget_s is not None else (float("inf") if args.quick else 400.0)
    bench = bench_mjx.Bench(steps=args.steps or (3 if args.quick else 50), budget_s=budget)
    name = args.world
    world = bench_mjx.make_world(name, args.timestep)
    fused = FusedArmWorld(world, solver_iterations=args.solver_iterations, ls_iterations=args.ls_iterations,
                          unroll_line_search=args.unroll_line_search)
    try:
        bench_mjx.measure_c(bench, name, world, nstep=200 if args.quick else 2000)
    except Exception as error:  # noqa: BLE001 (a failed baseline must not end the benchmark)
        report_failure(bench.failures, f"MuJoCo C {name}", error)
    xla_sizes = set(sizes if args.xla_sizes is None else args.xla_sizes)
    backends_at = lambda n: [b for b in args.backends if b != "xla" or n in xla_sizes]  # noqa: E731
    check_n = args.check_n or (4 if args.quick else 1024)
    # the first size's rows, the baseline and the agreement check first (a run cut short by its budget keeps
    # the goal rows with their baseline), then the other sizes, the generation and the sizes below the goal's N
    goal_sizes = [n for n in sizes if n >= bench_mjx.GOAL_N or args.quick]
    jobs = [("fused", b, n) for n in goal_sizes[:1] for b in backends_at(n)]
    jobs += [("hydro", None, n) for n in hydro_sizes]
    jobs += [("check", b, check_n) for b in backends_at(check_n)]
    jobs += [("fused", b, n) for n in goal_sizes[1:] for b in backends_at(n)]
    generation_backends = args.backends if args.generation_backends is None else args.generation_backends
    jobs += [("generation", b, episodes) for b in generation_backends if episodes > 0]
    jobs += [("fused", b, n) for n in sizes if n < bench_mjx.GOAL_N and not args.quick for b in backends_at(n)]
    if args.mjx_generation and episodes > 0:
        jobs.append(("mjx-generation", None, episodes))
    generations, checks = [], []
    for kind, backend, n in jobs:
        label = f"{kind} {backend or ''} N={n}"
        if bench.time_left() <= 0:
            bench.skipped.append(label)
            continue
        print(f"[mjx_fused] {label} ({time.perf_counter() - bench.start:.0f} s)", file=sys.stderr, flush=True)
        try:
            if kind == "fused":
                measure_fused(bench, fused, backend, n)
            elif kind == "hydro":
                bench_mjx.measure_mjx(bench, name, world, "hydro", n)
            elif kind == "generation":
                generations.append(measure_generation(bench, fused, backend, episodes, duration, args.timestep))
            elif kind == "check":
                checks.append(agreement(bench, fused, backend, n))
            else:
                bench_mjx.measure_generation(bench, name, args.timestep, episodes, duration)
        except Exception as error:  # noqa: BLE001 (one failed row must not end the run)
            report_failure(bench.failures, label, error)
    bench.rows.sort(key=lambda r: (not r[1].startswith("MuJoCo"), r[1].startswith("generation"), r[1], r[2]))
    text = append_report(f"mjx_fused: the model-specific {name} step (vjax.sim.fused)" + (" [quick]" if args.quick else ""),
                         bench_mjx.HEADER, bench.rows, notes(bench, fused, generations, checks, args.quick),
                         write=not args.no_report)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mjx_fused.md").write_text(text)
    (args.out / "mjx_fused.json").write_text(json.dumps(
        {"world": name, "solver_iterations": fused.model.solver_iterations,
         "ls_iterations": fused.model.ls_iterations, "unroll_line_search": fused.model.unroll_line_search,
         "header": bench_mjx.HEADER, "rows": bench.rows,
         "generations": generations, "checks": checks,
         "mjx_generation": bench.generation, "skipped": bench.skipped, "failures": bench.failures,
         "device": jax.devices()[0].device_kind, "wall_s": time.perf_counter() - bench.start}, indent=1, default=str))
    return bench, generations, checks


if __name__ == "__main__":
    main()
