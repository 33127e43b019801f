"""Benchmark of the MJX I-AUV world (vjax.sim; Kormushev et al., "Robot Learning for Persistent Autonomy"
§4): world-steps per second of N parallel worlds, beside stock ``mjx.step`` and MuJoCo C on the CPU.

Three worlds of :mod:`vjax.sim.mjcf` at MuJoCo's 2 ms step: ``vehicle`` (the Girona 500 alone),
``vehicle+arm`` (with the actuated 4-joint ECA arm, position servos) and ``vehicle+arm+panel`` (with the
valve panel: the end-effector pressed on a handle, so the contact, valve friction and limit rows are live
and MJX's constraint solver runs). For each, N = 1 ... 32,768 worlds (different states, thrust commands,
arm targets and thruster health) are stepped S times in one jitted ``lax.scan`` of a ``vmap``ped step:

* ``hydro``: :meth:`vjax.sim.env.World.physics_step` (the world's step: Fossen hydrodynamics with the
  added mass in the mass matrix, buoyancy, arm drag, thruster lag; its parameter-only terms computed
  once per call as :meth:`World.rollout` does), float32, every product at full precision;
* ``mjx.step``: stock MJX on the same model (no hydrodynamics, JAX's default precision): the hydro
  step's overhead is the ratio of the two;
* ``MuJoCo C``: ``mj_step`` of the same model (stock physics, float64) on the CPU through
  ``mujoco.rollout``, one thread and all cores (one MjData per thread), measured in the same run: the
  baseline of the ``x C`` columns.

Compile time (``jit(...).lower(...).compile()``) is reported beside the run time, and the kernels one
step launches (the optimised HLO of the scan body, :func:`benchmarks.common.loop_body_kernels`).
One generation of the population search: 4,096 episodes of 60 s at the chapter's 10 Hz control rate
(50 MuJoCo steps of 2 ms per action: 1.23e8 world-steps) as one ``jit(vmap(World.rollout))``; goal < 5 s.
Goals on one H100: >= 4e7 world-steps/s for vehicle + arm with hydro at N >= 16,384, >= 1e7 with the
panel contacts.

Measurements run in order of priority (C baselines, the goal rows, the generation, the rest) and stop
when ``--budget-s`` is spent, so a time-limited GPU call always gets the goal rows; skipped rows are
named in the notes. Appends the table to docs/benchmarks.md (unless ``--no-report``) and writes
``mjx.md`` and ``mjx.json`` under ``--out``.

    python -m benchmarks.mjx [--quick] [--no-report] [--sizes N ...] [--configs ...] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco import rollout as mj_rollout

from benchmarks.common import add_row, append_report, goal_device_note, loop_body_kernels, report_failure, time_call
from vjax.sim import frames, mjcf
from vjax.sim.env import World, make_params_batch

CONFIGS = {
    "vehicle": dict(arm="none", panel=False),
    "vehicle+arm": dict(arm="actuated", panel=False),
    "vehicle+arm+panel": dict(arm="actuated", panel=True),
}
GOALS = {"vehicle+arm": 4e7, "vehicle+arm+panel": 1e7}  # world-steps/s, hydro, N >= 16,384, one H100
GOAL_N = 16_384
CONTROL_DT = 0.1  # [s] the chapter's control period (60 s episodes of 600 actions)
GENERATION_GOAL_S = 5.0
HEADER = ["world", "step", "N", "steps", "s/call", "world-steps/s", "x C 1 thread", "x C all cores", "compile s",
          "kernels/step"]


@dataclasses.dataclass
class Bench:
    """Settings and what was measured so far."""

    steps: int
    budget_s: float
    start: float = dataclasses.field(default_factory=time.perf_counter)
    rows: list = dataclasses.field(default_factory=list)
    c_rates: dict = dataclasses.field(default_factory=dict)
    generation: dict = dataclasses.field(default_factory=dict)
    skipped: list = dataclasses.field(default_factory=list)
    failures: dict = dataclasses.field(default_factory=dict)

    def time_left(self) -> float:
        return self.budget_s - (time.perf_counter() - self.start)


def make_world(name: str, timestep: float, substeps: int = 1, caps=None, **config) -> World:
    """The benchmark world ``name`` (CONFIGS); ``caps = (iterations, ls_iterations)`` caps MuJoCo's
    constraint solver (default: the world's, :class:`vjax.sim.mjcf.WorldConfig`); ``config`` sets other
    WorldConfig fields (``solver="CG"``)."""
    limits = {} if caps is None else dict(solver_iterations=caps[0], ls_iterations=caps[1])
    return World(config=mjcf.WorldConfig(timestep=timestep, **CONFIGS[name], **limits, **config), substeps=substeps)


def contact_offset(world: World) -> np.ndarray:
    """NED position [m] of the vehicle (level, arm folded) at which the end-effector sphere presses 1 mm
    into handle 1's bar (as tests/test_sim.py's force-torque check)."""
    m = world.mj_model
    data = mujoco.MjData(m)
    data.qpos[world._arm_qpos] = world.config.folded_arm
    mujoco.mj_kinematics(m, data)
    tip, handle = data.site("ee_tip").xpos, data.geom("handle1").xpos
    gap = mjcf.EE_RADIUS + mjcf.HANDLE_RADIUS - 1e-3
    return np.asarray(frames.vec_mj_to_ned(jnp.asarray([handle[0] - gap - tip[0], handle[1] - tip[1],
                                                        handle[2] - tip[2]])))


def world_inputs(world: World, n: int, seed: int = 0):
    """(data, thrust, params, action) of ``n`` different worlds: random poses, velocities, lag states,
    thrust commands, arm targets (within the joint limits) and thruster health; in the panel world every
    vehicle starts with the end-effector on handle 1 (within 1 mm) with the surge thrusters pushing."""
    rng = np.random.default_rng(seed)
    dtype = world.vehicle.mass_kg.dtype
    if world.config.panel:
        eta = np.zeros((n, 6))
        eta[:, :3] = contact_offset(world) + rng.uniform(-1e-3, 1e-3, (n, 3))
        nu = np.zeros((n, 6))
        command = np.tile([-15.0, -15.0, 0.0, 0.0, 0.0], (n, 1))
    else:
        eta = np.concatenate([rng.normal(0, 0.5, (n, 3)), rng.uniform(-0.3, 0.3, (n, 3))], axis=1)
        nu = rng.normal(0, 0.1, (n, 6))
        command = rng.uniform(-60.0, 60.0, (n, 5))
    thrust = command * rng.uniform(0.0, 1.0, (n, 1))
    parts = [command]
    arm = np.tile(np.asarray(world.config.folded_arm), (n, 1))
    if world.n_arm:
        limits = [lim if lim is not None else (-1.0, 1.0) for lim in mjcf.JOINT_LIMITS]
        targets = np.stack([rng.uniform(lo, hi, n) for lo, hi in limits], axis=1)
        parts.append(arm if world.config.panel else targets)
    action = jnp.asarray(np.concatenate(parts, axis=1), dtype)
    health = rng.uniform(0.5, 1.0, (n, 5))
    params = make_params_batch(world, n, health=jnp.asarray(health, dtype))
    if world.n_arm:
        data = jax.vmap(lambda e, v, a: world.initial_data(eta=e, nu=v, arm_qpos=a))(
            jnp.asarray(eta, dtype), jnp.asarray(nu, dtype), jnp.asarray(arm, dtype))
    else:
        data = jax.vmap(lambda e, v: world.initial_data(eta=e, nu=v))(jnp.asarray(eta, dtype), jnp.asarray(nu, dtype))
    return data, jnp.asarray(thrust, dtype), params, action


def hydro_runner(world: World, steps: int, sensors: bool = True):
    """jit of S vmapped :meth:`World.physics_step` in a ``lax.scan`` (parameter terms once per call;
    ``sensors``: evaluate the force-torque sensor in every step, as an observed step does)."""

    def run(d, thrust, params, action):
        constants = jax.vmap(world.step_constants)(params)
        step = jax.vmap(lambda *a: world.physics_step(*a, sensors=sensors), in_axes=(0, 0, 0, 0, None, 0))

        def body(carry, _):
            return step(carry[0], carry[1], params, action, None, constants), None

        return jax.lax.scan(body, (d, thrust), None, length=steps)[0]

    return jax.jit(run)


def stock_runner(world: World, steps: int):
    """jit of S vmapped stock ``mjx.step`` (same model, ctrl = the arm targets) in a ``lax.scan``."""
    model = world.model

    def run(d, thrust, params, action):
        del thrust, params
        if world.n_arm:
            d = d.replace(ctrl=action[:, 5:])
        step = jax.vmap(lambda x: mjx.step(model, x))
        return jax.lax.scan(lambda x, _: (step(x), None), d, None, length=steps)[0]

    return jax.jit(run)


def measure_c(bench: Bench, name: str, world: World, nstep: int) -> None:
    """MuJoCo C ``mj_step`` rates [world-steps/s] through mujoco.rollout: one thread, and all cores."""
    model = world.mj_model
    d, _, _, action = world_inputs(world, 1)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(d.qpos[0], float)
    data.qvel[:] = np.asarray(d.qvel[0], float)
    if model.nu:
        data.ctrl[:] = np.asarray(action[0, 5:], float)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    threads = os.cpu_count() or 1
    for label, datas, batch in (("MuJoCo C, 1 thread", data, 1),
                                (f"MuJoCo C, {threads} threads", [mujoco.MjData(model) for _ in range(threads)],
                                 4 * threads)):
        states = np.tile(state, (batch, 1))
        control = np.tile(data.ctrl, (batch, nstep, 1)) if model.nu else None
        run = lambda: mj_rollout.rollout(model, datas, states, control, nstep=nstep)  # noqa: E731
        seconds = time_call(run, repeats=2, min_seconds=0.3)
        rate = batch * nstep / seconds
        bench.c_rates[(name, "1" if batch == 1 else "all")] = rate
        add_row(bench.rows, [name, label, batch, nstep, seconds, rate, float("nan"), float("nan"), 0.0, ""])
    one, every = bench.c_rates[(name, "1")], bench.c_rates[(name, "all")]
    for row in bench.rows[-2:]:
        row[6], row[7] = row[5] / one, row[5] / every


def measure_mjx(bench: Bench, name: str, world: World, mode: str, n: int) -> None:
    """One row: ``mode`` "hydro" (the world's step), "stock" (``mjx.step``), "capped" / "mujoco-line-search"
    / "cg-solver" (the hydro step of a world built with a capped solver / with MuJoCo's 50-step line search
    / with MuJoCo's CG solver instead of Newton) or
    "no-sensors" (the hydro step without the force-torque sensor's acceleration stage)."""
    if mode == "stock":
        runner = stock_runner(world, bench.steps)
    else:
        runner = hydro_runner(world, bench.steps, sensors=mode != "no-sensors")
    args = world_inputs(world, n, seed=n)
    start = time.perf_counter()
    compiled = runner.lower(*args).compile()
    compile_s = time.perf_counter() - start
    try:
        kernels = loop_body_kernels(compiled.as_text())[0]
    except ValueError:
        kernels = ""
    seconds = time_call(compiled, *args, repeats=2, min_seconds=0.2)
    out = compiled(*args)
    qpos = (out if mode == "stock" else out[0]).qpos
    if not bool(jnp.all(jnp.isfinite(qpos))):
        raise FloatingPointError(f"{name} {mode} N={n}: non-finite state after {bench.steps} steps")
    rate = n * bench.steps / seconds
    one, every = bench.c_rates.get((name, "1"), float("nan")), bench.c_rates.get((name, "all"), float("nan"))
    caps = (world.config.solver_iterations, world.config.ls_iterations)
    label = {"hydro": "hydro (World.physics_step)", "stock": "stock mjx.step",
             "capped": f"hydro, solver <= {caps[0]} / line search <= {caps[1]} iterations",
             "mujoco-line-search": f"hydro, MuJoCo's line search <= {caps[1]} iterations (solver <= {caps[0]})",
             "cg-solver": f"hydro, CG solver (<= {caps[0]} / line search <= {caps[1]} iterations)",
             "no-sensors": "hydro, no force-torque sensor stage"}[mode]
    add_row(bench.rows, [name, label, n, bench.steps, seconds, rate, rate / one, rate / every, compile_s, kernels])


def measure_generation(bench: Bench, name: str, timestep: float, episodes: int, duration_s: float,
                       longest_s: float = 30.0) -> None:
    """One generation: ``episodes`` rollouts of ``duration_s`` at 10 Hz (CONTROL_DT) in one jit(vmap),
    timed on its first call after compiling. Where the hydro rate measured before (same world, N >= the
    episodes) predicts more than ``longest_s``, shorter episodes are run and the wall time scaled to the
    full duration (said in the row and the notes: the rollout's cost is linear in its length)."""
    substeps = max(1, int(round(CONTROL_DT / timestep)))
    world = make_world(name, timestep, substeps)
    full_n = max(1, int(round(duration_s / CONTROL_DT)))
    measured = [r[5] for r in bench.rows if r[0] == name and r[1].startswith("hydro (") and r[2] >= episodes]
    predicted = episodes * full_n * substeps / max(measured) if measured else 0.0
    actions_n = full_n if predicted <= longest_s else max(1, int(full_n * longest_s / predicted))
    d, _, params, action = world_inputs(world, episodes, seed=1)
    states = jax.vmap(world.reset)(jax.random.split(jax.random.PRNGKey(0), episodes), params)
    states = states.replace(data=d)
    rng = np.random.default_rng(2)
    actions = jnp.broadcast_to(action[:, None], (episodes, actions_n, world.action_size))
    actions = actions.at[..., :5].set(jnp.asarray(rng.uniform(-60, 60, (episodes, actions_n, 5)), actions.dtype))
    run = jax.jit(jax.vmap(lambda s, a: world.rollout(s, a)[0].data.qpos))
    start = time.perf_counter()
    compiled = run.lower(states, actions).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    qpos = jax.block_until_ready(compiled(states, actions))
    seconds = time.perf_counter() - start
    world_steps = episodes * actions_n * substeps
    scale = full_n / actions_n
    bench.generation = dict(world=name, episodes=episodes, duration_s=duration_s, control_dt_s=CONTROL_DT,
                            substeps=substeps, timestep_s=timestep, world_steps=episodes * full_n * substeps,
                            wall_s=seconds * scale, compile_s=compile_s, rate=world_steps / seconds,
                            measured_duration_s=actions_n * CONTROL_DT, finite=bool(jnp.all(jnp.isfinite(qpos))))
    what = "" if scale == 1 else f" (scaled from {actions_n * CONTROL_DT:g} s episodes)"
    add_row(bench.rows, [name, f"generation: {episodes} episodes x {duration_s:g} s, World.rollout{what}", episodes,
                         full_n * substeps, seconds * scale, world_steps / seconds,
                         world_steps / seconds / bench.c_rates.get((name, "1"), float("nan")),
                         world_steps / seconds / bench.c_rates.get((name, "all"), float("nan")), compile_s, ""])


def plan(configs, sizes, stock_sizes, capped: bool, ablations: tuple = (), generation: bool = True) -> list:
    """The MJX measurements in order of priority: goal rows (hydro, N >= 16,384, the goal worlds), the
    generation, the vehicle alone at those sizes, stock mjx.step there, the capped solver (worlds with
    constraint rows) there, the ``ablations`` (modes of :func:`measure_mjx`, worlds with an arm, the
    largest N), then the smaller sizes."""
    big = [n for n in sizes if n >= GOAL_N] or [max(sizes)]
    small = [n for n in sizes if n not in big]
    jobs = [(c, "hydro", n) for c in configs if c in GOALS for n in big]
    if generation:
        jobs.append(("generation", None, None))
    jobs += [(c, "hydro", n) for c in configs if c not in GOALS for n in big]
    jobs += [(c, "stock", n) for c in configs for n in big if n in stock_sizes]
    if capped:
        jobs += [(c, "capped", n) for c in configs if CONFIGS[c]["arm"] != "none" for n in big]
    jobs += [(c, mode, max(big)) for mode in ablations for c in configs if CONFIGS[c]["arm"] != "none"]
    jobs += [(c, "hydro", n) for c in configs for n in reversed(small)]
    jobs += [(c, "stock", n) for c in configs for n in reversed(small) if n in stock_sizes]
    return jobs


def notes(bench: Bench, quick: bool) -> str:
    lines = ["hydro: vjax.sim World.physics_step (Fossen hydrodynamics in the MJX step, float32, products at full "
             "precision); stock mjx.step: the same model without hydrodynamics (JAX's default precision); MuJoCo C: "
             "mj_step of the same model (stock physics, no hydrodynamics, float64) through mujoco.rollout; x C: "
             "world-steps/s over MuJoCo C's on 1 thread / all cores of this host. MuJoCo step 2 ms; compile s: "
             "jit(...).lower(...).compile(); kernels/step: the launches of one scan iteration in the optimised HLO "
             "(an inner solver loop counts as one). vehicle+arm+panel: every end-effector pressed on a valve handle "
             "(contact, valve friction and limit rows live); vehicle+arm has the arm's joint-limit rows: MJX's Newton "
             "solver runs every step in both, its while loop until the slowest world of the batch has converged "
             "(caps 100 / 8 iterations, vjax.sim.mjcf.WorldConfig: MuJoCo's 100 and a line search of 8 instead of 50, whose "
             "scan MJX runs to its end in every world under vmap; the capped rows: mujoco_playground-like caps)."]
    for name, goal in GOALS.items():
        rows = [r for r in bench.rows if r[0] == name and r[1].startswith("hydro (") and r[2] >= GOAL_N]
        if rows:  # the world's own step (its default solver caps) only; capped and ablation rows beside it
            best = max(rows, key=lambda r: r[5])
            verdict = "met" if best[5] >= goal else "MISSED"
            lines.append(f"Goal {name} hydro >= {goal:.0e} world-steps/s at N >= {GOAL_N}: {best[5]:.3g} at "
                         f"N = {best[2]} ({verdict}{'; quick sizes, not the goal run' if quick else ''}){goal_device_note()}.")
            others = [r for r in bench.rows if r[0] == name and r[1].startswith("hydro,") and r[2] >= GOAL_N]
            same_n = {r[2]: r[5] for r in rows}
            lines += [f"{name} '{r[1]}' at N = {r[2]}: {r[5]:.3g}"
                      + (f" ({r[5] / same_n[r[2]]:.2f}x the world's step there)." if r[2] in same_n else ".")
                      for r in others]
        else:
            lines.append(f"Goal {name} hydro at N >= {GOAL_N}: not measured in this run.")
    g = bench.generation
    if g:
        verdict = "met" if g["wall_s"] < GENERATION_GOAL_S and g["episodes"] >= 4096 else (
            "not the goal size" if g["episodes"] < 4096 else "MISSED")
        lines.append(f"Generation ({g['world']}): {g['episodes']} episodes x {g['duration_s']:g} s at "
                     f"{1 / g['control_dt_s']:g} Hz ({g['substeps']} MuJoCo steps of {g['timestep_s'] * 1e3:g} ms per "
                     f"action, {g['world_steps']:.3g} world-steps): {g['wall_s']:.3g} s run + {g['compile_s']:.3g} s "
                     f"compile (goal < {GENERATION_GOAL_S:g} s: {verdict}){goal_device_note()}"
                     + ("." if g["measured_duration_s"] >= g["duration_s"] - 1e-9 else
                        f"; measured on {g['measured_duration_s']:g} s episodes and scaled (cost linear in length)."))
    if bench.skipped:
        lines.append("Skipped when the time budget ran out: " + ", ".join(bench.skipped) + ".")
    lines += list(bench.failures.values())
    return " ".join(lines)


def main(argv=None) -> Bench:
    """Measure, print, append the table and write it under --out; returns what was measured."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a CPU smoke run)")
    parser.add_argument("--no-report", action="store_true", help="do not append to docs/benchmarks.md")
    parser.add_argument("--sizes", type=int, nargs="+", default=None,
                        help="numbers of parallel worlds N (default 1 1024 16384 32768; --quick: 2)")
    parser.add_argument("--stock-sizes", type=int, nargs="+", default=None,
                        help="the N at which stock mjx.step is timed too (default: every N >= 16384, or the "
                             "largest; --quick: every N)")
    parser.add_argument("--configs", nargs="+", default=tuple(CONFIGS), choices=tuple(CONFIGS))
    parser.add_argument("--steps", type=int, default=None, help="MuJoCo steps per timed call (default 50; quick 3)")
    parser.add_argument("--generation", type=int, nargs=2, default=None, metavar=("EPISODES", "SECONDS"),
                        help="the generation-equivalent timing (default 4096 60; --quick 4 0.3; 0 0: skip it)")
    parser.add_argument("--generation-config", default="vehicle+arm", choices=tuple(CONFIGS))
    parser.add_argument("--timestep", type=float, default=0.002, help="MuJoCo time step [s]")
    parser.add_argument("--capped-solver", type=int, nargs=2, default=(4, 8), metavar=("ITERATIONS", "LS"),
                        help="also time the hydro step of the worlds with an arm with MuJoCo's solver capped at "
                             "these iterations (mujoco_playground-like; default 4 8; 0 0: skip)")
    parser.add_argument("--ablations", nargs="*", default=(), choices=("mujoco-line-search", "cg-solver", "no-sensors"),
                        help="profile rows at the largest N (worlds with an arm): 'mujoco-line-search' (the world with "
                             "MuJoCo's default 50 line-search steps instead of its 8; vjax.sim.mjcf.WorldConfig), 'cg-solver' (the "
                             "world with MuJoCo's CG constraint solver instead of Newton), "
                             "'no-sensors' (the step without the force-torque sensor's acceleration stage)")
    parser.add_argument("--budget-s", type=float, default=None,
                        help="stop starting MJX measurements after this many seconds (default 180; quick: none)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks_mjx"))
    args = parser.parse_args(argv)
    sizes = args.sizes or ([2] if args.quick else [1, 1024, 16_384, 32_768])
    big = [n for n in sizes if n >= GOAL_N] or [max(sizes)]
    stock_sizes = set(args.stock_sizes or (sizes if args.quick else big))
    episodes, duration = args.generation or ((4, 0.3) if args.quick else (4096, 60.0))
    budget = args.budget_s if args.budget_s is not None else (float("inf") if args.quick else 180.0)
    bench = Bench(steps=args.steps or (3 if args.quick else 50), budget_s=budget)
    worlds = {name: make_world(name, args.timestep) for name in args.configs}
    capped = min(args.capped_solver) > 0
    capped_worlds = {name: make_world(name, args.timestep, caps=args.capped_solver) for name in args.configs
                     if capped and CONFIGS[name]["arm"] != "none"}
    mujoco_ls_worlds = {name: make_world(name, args.timestep, caps=(100, 50)) for name in args.configs
                        if "mujoco-line-search" in args.ablations and CONFIGS[name]["arm"] != "none"}
    cg_worlds = {name: make_world(name, args.timestep, solver="CG") for name in args.configs
                 if "cg-solver" in args.ablations and CONFIGS[name]["arm"] != "none"}
    for name, world in worlds.items():
        try:
            measure_c(bench, name, world, nstep=200 if args.quick else 2000)
        except Exception as error:  # noqa: BLE001 (a baseline that fails must not end the benchmark)
            report_failure(bench.failures, f"MuJoCo C {name}", error)
    for name, mode, n in plan(args.configs, sizes, stock_sizes, capped, tuple(args.ablations),
                              generation=episodes > 0):
        label = f"generation ({args.generation_config})" if name == "generation" else f"{name} {mode} N={n}"
        if bench.time_left() <= 0:
            bench.skipped.append(label)
            continue
        print(f"[mjx] {label} ({time.perf_counter() - bench.start:.0f} s)", file=sys.stderr, flush=True)
        try:
            if name == "generation":
                measure_generation(bench, args.generation_config, args.timestep, episodes, duration)
            else:
                chosen = {"capped": capped_worlds, "mujoco-line-search": mujoco_ls_worlds,
                          "cg-solver": cg_worlds}.get(mode, worlds)
                measure_mjx(bench, name, chosen[name], mode, n)
        except Exception as error:  # noqa: BLE001 (one failed row, e.g. out of memory, must not end the run)
            report_failure(bench.failures, label, error)
    order = {name: i for i, name in enumerate(CONFIGS)}
    bench.rows.sort(key=lambda r: (order[r[0]], not r[1].startswith("MuJoCo"), r[1], r[2]))
    text = append_report("mjx: world-steps per second of the MJX I-AUV world (vjax.sim)" + (" [quick]" if args.quick else ""),
                         HEADER, bench.rows, notes(bench, args.quick), write=not args.no_report)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mjx.md").write_text(text)
    (args.out / "mjx.json").write_text(json.dumps(
        {"header": HEADER, "rows": bench.rows, "generation": bench.generation, "skipped": bench.skipped,
         "failures": bench.failures, "c_rates": {f"{k[0]} {k[1]}": v for k, v in bench.c_rates.items()},
         "device": jax.devices()[0].device_kind, "wall_s": time.perf_counter() - bench.start}, indent=1, default=str))
    return bench


if __name__ == "__main__":
    main()
