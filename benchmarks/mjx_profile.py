"""Where the time of one MJX world step goes (issue 11: "where a goal is missed, say why: kernels per
step, what dominates").

MJX's ``step`` is a fixed sequence of stages (mujoco/mjx/_src/forward.py, 3.17.0: ``fwd_position`` =
kinematics, com_pos, camlight, tendon, crb, tendon_armature, factor_m, collision, make_constraint,
transmission; ``sensor_pos``;
``fwd_velocity`` = com_vel, passive, rne; ``sensor_vel``; ``fwd_actuation``; ``fwd_acceleration``;
``solve``, skipped without constraint rows; ``sensor_acc``; ``euler``), checked in the run: the stages
applied in turn reproduce one ``mjx.step`` (the largest difference of qpos and qvel is reported). Each stage is timed alone as ``benchmarks/mjx.py`` times a step:
S calls of the ``vmap``ped stage in one jitted ``lax.scan`` over N worlds, starting from the worlds'
data after one ``mjx.forward`` (so every field a stage reads is valid), beside the whole stock
``mjx.step`` and the world's hydro step (:meth:`vjax.sim.env.World.physics_step`) in the same run. A
stage's time alone is not exactly its share inside the fused step (XLA fuses across stages there), so
the table gives the sum of the stages beside the whole step. Per stage: microseconds per step of all N
worlds, its share of the stages' sum, the kernels one scan iteration launches and the bytes they move
(an upper bound, :func:`benchmarks.common.loop_body_kernels`). The stages are MJX internals
(``mujoco.mjx._src``): the script names the version it ran on.

Appends the table to docs/benchmarks.md (unless ``--no-report``) and writes ``mjx_profile.json`` and
``mjx_profile.md`` under ``--out``.

    python -m benchmarks.mjx_profile [--config vehicle+arm] [--n 32768] [--steps 20] [--quick]
"""

from __future__ import annotations

import argparse
import glob
import re
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
from mujoco.mjx._src import forward as mjx_forward
from mujoco.mjx._src import sensor as mjx_sensor
from mujoco.mjx._src import smooth as mjx_smooth
from mujoco.mjx._src import solver as mjx_solver
from mujoco.mjx._src import collision_driver, constraint

from benchmarks.common import append_report, loop_body_kernels, time_call
from benchmarks.mjx import CONFIGS, hydro_runner, make_world, world_inputs
from vjax.io import atomic_open, write_json

STAGES = (  # (name, function of (model, data)) in mjx.step's order
    ("fwd_position/kinematics", mjx_smooth.kinematics),
    ("fwd_position/com_pos", mjx_smooth.com_pos),
    ("fwd_position/camlight", mjx_smooth.camlight),
    ("fwd_position/tendon", mjx_smooth.tendon),
    ("fwd_position/crb", mjx_smooth.crb),
    ("fwd_position/tendon_armature", mjx_smooth.tendon_armature),
    ("fwd_position/factor_m", mjx_smooth.factor_m),
    ("fwd_position/collision", collision_driver.collision),
    ("fwd_position/make_constraint", constraint.make_constraint),
    ("fwd_position/transmission", mjx_smooth.transmission),
    ("sensor_pos", mjx_sensor.sensor_pos),
    ("fwd_velocity", mjx_forward.fwd_velocity),
    ("sensor_vel", mjx_sensor.sensor_vel),
    ("fwd_actuation", mjx_forward.fwd_actuation),
    ("fwd_acceleration", mjx_forward.fwd_acceleration),
    ("solve", mjx_solver.solve),
    ("sensor_acc", mjx_sensor.sensor_acc),
    ("euler", mjx_forward.euler),
)
HEADER = ["part", "us/step", "share of stages %", "kernels/step", "MB/step (bound)", "compile s"]


def device_kernels(trace_dir: str) -> list[float]:
    """Durations [s] of the kernels in the trace under ``trace_dir`` (``jax.profiler.ProfileData``, no
    TensorBoard needed): the first accelerator plane's stream lines (memory copies left out); on a host
    without one, the CPU thunks that name an HLO op (loops and calls left out: their bodies' thunks are
    events of their own)."""
    files = glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True)
    if not files:
        raise FileNotFoundError(f"no .xplane.pb under {trace_dir}")
    planes = list(jax.profiler.ProfileData.from_file(files[0]).planes)
    for plane in planes:
        if plane.name.startswith("/device:"):
            found = [e.duration_ns * 1e-9 for line in plane.lines
                     if "stream" in line.name.lower() and "memcpy" not in line.name.lower() for e in line.events]
            if found:
                return found
    return [e.duration_ns * 1e-9 for plane in planes for line in plane.lines for e in line.events
            if (op := dict(e.stats).get("hlo_op")) is not None and not re.match(r"(while|conditional|call)\b", str(op))]


def launches(compiled, args, steps: int, calls: int = 2) -> tuple[float, float, float]:
    """(kernel launches per step, device busy time per step [s], wall time per step [s]) of ``calls``
    calls of a compiled S-step scan under ``jax.profiler.trace``: a busy time well below the wall time is
    a step bound by launches and synchronisation (each solver iteration's loop condition goes to the
    host), not by the GPU's arithmetic or memory."""
    jax.block_until_ready(compiled(*args))
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir):
            start = time.perf_counter()
            for _ in range(calls):
                jax.block_until_ready(compiled(*args))
            wall = time.perf_counter() - start
        kernels = device_kernels(trace_dir)
    per_step = calls * steps
    return len(kernels) / per_step, sum(kernels) / per_step, wall / per_step


def scan_runner(model, fn, steps: int):
    """jit of ``steps`` calls of ``vmap(fn(model, .))`` in a ``lax.scan`` over a batch of Data."""
    step = jax.vmap(lambda x: fn(model, x))
    return jax.jit(lambda d: jax.lax.scan(lambda x, _: (step(x), None), d, None, length=steps)[0])


def timed(runner, args, steps: int) -> tuple[float, int, float, float, object]:
    """(seconds per step, kernels per step, MB per step, compile s, the compiled program) of a jitted scan
    runner."""
    start = time.perf_counter()
    compiled = runner.lower(*args).compile()
    compile_s = time.perf_counter() - start
    try:
        kernels, traffic = loop_body_kernels(compiled.as_text())
    except ValueError:  # a stage with no work left after tracing (no loop in the HLO)
        kernels, traffic = 0, 0
    seconds = time_call(compiled, *args, repeats=2, min_seconds=0.2) / steps
    return seconds, kernels, traffic / 1e6, compile_s, compiled


def profile(config: str, n: int, steps: int) -> dict:
    """The rows of the module doc for ``n`` worlds of ``config`` (benchmarks.mjx.CONFIGS)."""
    world = make_world(config, 0.002)
    d, thrust, params, action = world_inputs(world, n, seed=n)
    model = world.model
    if world.n_arm:
        d = d.replace(ctrl=action[:, 5:])
    ready = jax.jit(jax.vmap(lambda x: mjx.forward(model, x)))(d)
    rows = []
    for name, fn in STAGES:
        seconds, kernels, mb, compile_s, _ = timed(scan_runner(model, fn, steps), (ready,), steps)
        rows.append([name, seconds * 1e6, 0.0, kernels, mb, compile_s])
    stages = [fn for name, fn in STAGES if name != "solve" or ready._impl.efc_J.size]

    def composed(x):
        for fn in stages:
            x = fn(model, x)
        return x

    one = jax.jit(jax.vmap(composed))(ready)
    reference = jax.jit(jax.vmap(lambda x: mjx.step(model, x)))(ready)
    difference = max(float(jnp.max(jnp.abs(getattr(one, f) - getattr(reference, f)))) for f in ("qpos", "qvel"))
    total = sum(r[1] for r in rows)
    for r in rows:
        r[2] = 100.0 * r[1] / total
    whole, traced = [], {}
    for label, runner, args in (("stock mjx.step (whole)", scan_runner(model, mjx.step, steps), (ready,)),
                                ("hydro World.physics_step (whole)", hydro_runner(world, steps),
                                 (d, thrust, params, action))):
        seconds, kernels, mb, compile_s, compiled = timed(runner, args, steps)
        whole.append([label, seconds * 1e6, 100.0 * seconds * 1e6 / total, kernels, mb, compile_s])
        count, busy, wall = launches(compiled, args, steps)
        traced[label] = dict(kernels_per_step=count, device_busy_us_per_step=busy * 1e6, wall_us_per_step=wall * 1e6,
                             busy_fraction=busy / wall)
    overhead = time_call(jax.jit(lambda x: jax.tree.map(lambda a: a + 0 if a.dtype != bool else a, x)), ready,
                         repeats=2, min_seconds=0.2) / steps
    rows.append(["sum of the stages", total, 100.0, sum(r[3] for r in rows), sum(r[4] for r in rows),
                 sum(r[5] for r in rows)])
    return dict(config=config, n=n, steps=steps, rows=rows + whole, header=HEADER, traced=traced,
                call_overhead_us_per_step=overhead * 1e6,
                device=jax.devices()[0].device_kind, mujoco=mujoco.__version__, stages_vs_step_max_abs=difference,
                world_steps_per_s={r[0]: n / (r[1] * 1e-6) for r in whole})


def notes(result: dict) -> str:
    stages = sorted(result["rows"][:len(STAGES)], key=lambda r: -r[1])
    top = ", ".join(f"{r[0]} {r[2]:.0f} %" for r in stages[:4])
    rates = "; ".join(f"{k} {v:.3g} world-steps/s, under the profiler {t['kernels_per_step']:.0f} kernel launches a "
                      f"step, the device busy {t['device_busy_us_per_step']:.0f} us of the step's "
                      f"{t['wall_us_per_step']:.0f} us ({100 * t['busy_fraction']:.0f} %)"
                      for (k, v), t in zip(result["world_steps_per_s"].items(), result["traced"].values()))
    return (f"{result['config']}, N = {result['n']} worlds, {result['steps']} steps a call, MuJoCo "
            f"{result['mujoco']}; a call's fixed cost (one jitted pass over the batch's Data, no loop): "
            f"{result['call_overhead_us_per_step']:.3g} us per step of a call, included in every row (MJX stages from mujoco.mjx._src, each timed alone as S vmapped calls in a "
            f"lax.scan from the data after one mjx.forward; share: of the stages' sum; the whole steps' share "
            f"column: their time over that sum, below 100 % where XLA fuses across stages; kernels/step and "
            f"MB/step: the scan body's launches and an upper bound of the bytes they move; the stages in turn "
            f"reproduce one mjx.step to {result['stages_vs_step_max_abs']:.2g} in qpos and qvel). Largest: {top}. "
            f"Whole steps: {rates}.")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="vehicle+arm", choices=tuple(CONFIGS))
    parser.add_argument("--n", type=int, default=None, help="parallel worlds (default 32768; quick 4)")
    parser.add_argument("--steps", type=int, default=None, help="calls per timed scan (default 20; quick 2)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a CPU smoke run)")
    parser.add_argument("--no-report", action="store_true", help="do not append to docs/benchmarks.md")
    parser.add_argument("--out", type=Path, default=Path("results/mjx_profile"))
    args = parser.parse_args(argv)
    n = args.n if args.n is not None else (4 if args.quick else 32768)
    steps = args.steps if args.steps is not None else (2 if args.quick else 20)
    if n < 1 or steps < 1:
        raise ValueError(f"--n and --steps must be >= 1, got {n} and {steps}")
    result = profile(args.config, n, steps)
    title = f"mjx_profile: one MJX world step by stage ({args.config}, N = {n})" + (" [quick]" if args.quick else "")
    text = append_report(title, HEADER, result["rows"], notes(result), write=not args.no_report)
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_open(args.out / "mjx_profile.md") as f:
        f.write(text)
    write_json(args.out / "mjx_profile.json", result)
    print(text)
    return result


if __name__ == "__main__":
    main()
