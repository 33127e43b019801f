"""Population policy search over thousands of parallel MJX simulations: the thruster-failure recovery
of Kormushev et al., "Robot Learning for Persistent Autonomy" §4.5 (eq. 8, Fig. 13-14) in the MJX
I-AUV world (vjax.sim: Girona 500, ECA arm folded and locked, Fossen hydrodynamics in the MJX step),
beside the pure-JAX engine on the same task.

The right surge thruster is broken and the vehicle must reach 3 m north (the 0.2 m stop rule of eq. 8).
The state-dependent Fourier policy (32 parameters on the two working horizontal thrusters) is searched
by CMA-ES and OpenAI-ES (evosax; population 4,096 by default: one generation is one vmapped batch of
4,096 MJX episodes of 60 s) and by Modified Price's and differential evolution with the budgets of
experiments/fault_recovery.py (the chapter's optimisers); every method is repeated over seeds (50, the
chapter's count) in one vmapped call, so ``parallel_worlds`` = population x repeats worlds step at once.
Quick mode (a CPU smoke run) keeps the task (the broken thruster, the 3 m target, the 0.2 m stop rule)
with episodes of 30 s instead of 60 (the quick searches' best policies reach the target in 7 to 22 s,
most in about 10) and smaller budgets, and
evaluates every batch as blocks of one policy (``--pad-rows``): each engine's episode is then traced
once for all the searches. The same searches, with the same seeds and settings, run on the pure-JAX engine
(vjax.policy.recovery_fleet: fused on a GPU, fleet elsewhere). The best policies of both are then
replayed in both worlds (each engine's own success and the transfer to the other).

Writes, under ``--out``: ``summary.json`` (``success_rate``, ``population``, ``parallel_worlds``,
``wall_s`` of the MJX searches at the top; per engine ``mjx`` and ``pure_jax``: per method
``success_rate`` (final distance < 0.2 m), ``final_distance_median``/``_mean``, ``cost_median`` (eq. 8),
``evaluations``, ``wall_s``, ``compile_s``, ``transfer_success_rate`` (the policies replayed in the
other engine); ``generation_timing`` (not in quick mode): one generation of ``population`` episodes,
compile and run time, world-steps per second, for both engines; the process's wall and CPU time and
the CPU load while it ran), ``trajectories_3d.png``,
``learning_curves.png``, ``transfer.png`` and a table vs the chapter on stdout. Finished searches are
stored under ``--out``/parts (a rerun resumes; ``--fresh`` recomputes).

    python -m experiments.mjx_fault_recovery --quick            # CPU smoke run, a few minutes
    python -m experiments.mjx_fault_recovery --timing-only      # one generation of 4,096 x 60 s episodes
    python -m experiments.mjx_fault_recovery                     # the full search (GPU)
"""

from __future__ import annotations

import os
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import (Parts, Progress, base_parser, bounded, cli, compiler_options, format_table,
                                parse_args, positive_float, positive_int, status_note)
from experiments.fault_recovery import BROKEN, fmt, make_optimisers
from experiments.paper_numbers import FIG13_CLAIM, RECOVERY_REPEATS, TOLERANCES
from vjax.auv.params import cola2_params
from vjax.io import save_figure, write_json
from vjax.optim import CMAES, OpenES
from vjax.optim.base import padded_objective
from vjax.policy import episode as lane
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import choose_engine
from vjax.sim import recovery as mjx_recovery

METHODS = ("CMA-ES", "OpenES", "Price", "DE")
CHAPTER_METHODS = ("Price", "DE")  # of the chapter's three (Price, SA, DE)
ENGINES = ("mjx", "pure_jax")
QUICK_TIME = ("population 32, 2 repeats, 4 generations, 100 episodes for Price/DE, episodes of 30 s, arm 'none', "
              "no separate generation timing; about 120 CPU seconds with a cold compilation cache (175 s wall on 2 "
              "cores shared at load 5), mostly compiling the MJX episode (once per place an "
              "optimiser evaluates it: 7 copies, and the replay)")


non_negative_int = bounded(int, 0)


def methods(dim: int, population: int, generations: int, evaluations: int) -> dict:
    """name -> (optimiser, iterations): CMA-ES and OpenES with ``population`` for ``generations``; Price
    and DE as experiments/fault_recovery.py builds them for ``evaluations`` episodes."""
    chapter = make_optimisers(dim, evaluations)
    return {
        "CMA-ES": (CMAES(initial_std=0.3, population_size=population), generations),
        "OpenES": (OpenES(initial_std=0.3, final_std=0.03, learning_rate=0.1, population_size=population),
                   generations),
        "Price": chapter["Price"],
        "DE": chapter["DE"],
    }


def search(objective, optimiser, iterations: int, repeats: int, seed: int, dim: int, options):
    """``repeats`` runs of ``optimiser`` in one ``jit(vmap)`` (same keys for every engine); returns
    (result, wall_s, compile_s)."""
    keys = jax.random.split(jax.random.key(seed), repeats)
    starts = jnp.zeros((repeats, dim), jnp.float32)
    bounds = (-jnp.ones(dim, jnp.float32), jnp.ones(dim, jnp.float32))
    one = lambda k, x: optimiser.run(k, objective, x, iterations, bounds)  # noqa: E731
    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(one)).lower(keys, starts).compile(compiler_options=options)
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    result = jax.block_until_ready(compiled(keys, starts))
    return result, time.perf_counter() - start, compile_s


def generation_timing(objective, population: int, dim: int, steps_per_episode: int, seed: int, options,
                      runs: int = 3) -> dict:
    """One generation: ``population`` episodes of random policies in the box, compiled once, run
    ``runs`` times (the median is reported)."""
    thetas = jax.random.uniform(jax.random.key(seed), (population, dim), jnp.float32, -1.0, 1.0)
    start = time.perf_counter()
    compiled = jax.jit(objective).lower(thetas).compile(compiler_options=options)
    compile_s = time.perf_counter() - start
    walls = []
    for _ in range(runs):
        start = time.perf_counter()
        jax.block_until_ready(compiled(thetas))
        walls.append(time.perf_counter() - start)
    wall = float(np.median(walls))
    return {"population": population, "compile_s": compile_s, "wall_s": wall, "runs": runs,
            "world_steps_per_s": population * steps_per_episode / wall, "steps_per_episode": steps_per_episode}


def compiled_run(fn, x, options):
    """``jit(fn)(x)`` compiled with the experiment's XLA ``options`` (quick mode on a CPU: level 0)."""
    return jax.jit(fn).lower(x).compile(compiler_options=options)(x)


def replay_pure_jax(params, policy, controlled, task, thetas, options=None):
    """The matrix engine's recorded episodes of ``thetas (N, D)`` with their NED poses (N, T, 6)."""
    episode = lane.make_episode(lane.matrix_step(params, task), lane.lane_constants(params), task, policy, controlled)
    health = list(jnp.asarray(BROKEN))
    target = list(jnp.asarray(task.target_xy, jnp.float32))

    def one(theta):
        return mjx_recovery.lane_rollout(episode, task.num_steps, list(theta), health, target)

    return compiled_run(jax.vmap(one), jnp.asarray(thetas, jnp.float32), options)


def replay_mjx(world, params, policy, controlled, task, thetas, options=None):
    """The MJX world's recorded episodes of ``thetas (N, D)`` with their NED poses (N, T, 6)."""
    one = lambda th: mjx_recovery.mjx_recovery_rollout(world, task, policy, th, params, controlled)  # noqa: E731
    return compiled_run(jax.vmap(one), jnp.asarray(thetas, jnp.float32), options)


def metrics(episodes, task, rows) -> dict:
    """Success rate, final distance and cost of the replayed episodes ``rows`` (indices)."""
    finite = np.asarray(episodes.finite)[rows]
    final = np.asarray(episodes.final_distance)[rows]
    cost = np.asarray(episodes.cost)[rows]
    success = finite & (final < task.stop_radius_m + 1e-6)
    ok = finite if finite.any() else np.ones_like(finite)
    return {"success_rate": float(success.mean()), "final_distance_median": float(np.median(final[ok])),
            "final_distance_mean": float(np.mean(final[ok])), "cost_median": float(np.median(cost[ok])),
            "diverged": int((~finite).sum())}


def cpu_seconds() -> float:
    """User + system CPU time of this process so far [s] (the wall time depends on who else shares the CPU)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def cpu_load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def main(argv=None):
    parser = base_parser(__doc__, "results/mjx_fault_recovery", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--population", type=positive_int, default=None,
                        help="CMA-ES / OpenES population, one vmapped batch of MJX episodes (default 4096, quick 32)")
    parser.add_argument("--generations", type=positive_int, default=None,
                        help="CMA-ES / OpenES generations (default 12, quick 4)")
    parser.add_argument("--evaluations", type=positive_int, default=None,
                        help="Price / DE episode budget (default 3000 as experiments/fault_recovery.py, quick 100)")
    parser.add_argument("--repeats", type=positive_int, default=None,
                        help=f"repeats (seeds) per method, vmapped (default {RECOVERY_REPEATS}, quick 2)")
    parser.add_argument("--methods", nargs="+", default=None, choices=METHODS, help="run only these methods")
    parser.add_argument("--engines", nargs="+", default=list(ENGINES), choices=ENGINES, help="run only these engines")
    parser.add_argument("--substeps", type=positive_int, default=1,
                        help="MuJoCo steps per 0.1 s episode step (the MuJoCo time step is 0.1 s / substeps)")
    parser.add_argument("--arm", default=None, choices=("locked", "none"),
                        help="'locked': the folded arm welded to the vehicle (the task's I-AUV; default); 'none': no "
                             "arm bodies, the same physics with the arm drag at 0 (default in quick mode: XLA's "
                             "optimisation level 0 on a CPU runs the locked arm's 7 bodies 20x slower)")
    parser.add_argument("--horizon", type=positive_float, default=None,
                        help="episode length T of eq. 8 [s] (default the chapter's 60; quick 30: the quick searches' "
                             "best policies reach the 3 m target in 7 to 22 s)")
    parser.add_argument("--pad-rows", type=non_negative_int, default=None,
                        help="evaluate every batch of policies as blocks of this many rows "
                             "(vjax.optim.base.padded_objective), so each engine's episode is traced once for all optimisers and batch sizes; 0: no "
                             "padding (default 1 on a CPU, where the padded rows would cost their full time; 0 on an "
                             "accelerator, where tracing is a small part of the time)")
    parser.add_argument("--timing-only", action="store_true",
                        help="only time one generation of --population episodes in each engine, then stop")
    args = parse_args(parser, argv)
    progress = Progress("mjx_fault_recovery")
    parts = Parts(args, __file__, progress)
    options = compiler_options(args.quick)
    population = args.population or (32 if args.quick else 4096)
    generations = args.generations or (4 if args.quick else 12)
    evaluations = args.evaluations or (100 if args.quick else 3000)
    repeats = args.repeats or (2 if args.quick else RECOVERY_REPEATS)
    selected = [m for m in METHODS if not args.methods or m in args.methods]
    task = recovery.RecoveryTask(horizon_s=args.horizon or (30.0 if args.quick else 60.0))
    pad_rows = (1 if jax.default_backend() == "cpu" else 0) if args.pad_rows is None else args.pad_rows
    params = cola2_params()
    controlled = recovery.working_thrusters(BROKEN)
    policy = FourierPolicy(kind="state", num_outputs=len(controlled))
    dim = policy.num_parameters
    args.arm = args.arm or ("none" if args.quick else "locked")
    world = mjx_recovery.recovery_world(task, args.substeps, arm=args.arm)
    world_params = mjx_recovery.recovery_params(world, health=BROKEN)
    engine = choose_engine("auto")
    objectives = {
        "mjx": mjx_recovery.mjx_recovery_objective(world, task, policy, world_params, controlled),
        "pure_jax": recovery.recovery_objective(params, BROKEN, policy, controlled, task, engine=engine),
    }
    if pad_rows:  # one trace of each engine's episode, at (pad_rows, D), for every search
        objectives = {name: padded_objective(f, pad_rows) for name, f in objectives.items()}
    device = jax.devices()[0].device_kind
    summary = {
        "task": {"target_xy_m": list(task.target_xy), "horizon_s": task.horizon_s, "dt_s": task.dt,
                 "stop_radius_m": task.stop_radius_m, "broken_thruster": "surge starboard (right)",
                 "policy": "state-dependent Fourier, order 3", "parameters": dim},
        "world": {"arm": args.arm, "panel": False, "mujoco_timestep_s": world.config.timestep,
                  "substeps": args.substeps, "arm_drag": "0 (the vjax.auv vehicle has none)"},
        "population": population, "parallel_worlds": population * repeats, "repeats": repeats,
        "device": device, "pure_jax_engine": engine, "quick": bool(args.quick), "pad_rows": pad_rows,
        "cpu_load_start": cpu_load(),
    }
    progress(f"{device}: state policy D={dim}, population {population}, {repeats} repeats, engines {args.engines}")

    timing = {}
    for name in args.engines if args.timing_only or not args.quick else ():  # quick: the searches' own times
        timing[name] = parts.get(f"timing_{name}", lambda name=name: generation_timing(
            objectives[name], population, dim, task.num_steps * (args.substeps if name == "mjx" else 1), args.seed,
            options), population=population, device=device, engine=name, xla=options, arm=args.arm,
            substeps=args.substeps)
        progress(f"{name}: one generation of {population} episodes of {task.horizon_s:g} s: "
                 f"{timing[name]['wall_s']:.3f} s ({timing[name]['world_steps_per_s']:.3g} world-steps/s; "
                 f"compile {timing[name]['compile_s']:.1f} s)")
    summary["generation_timing"] = timing
    if args.timing_only:
        summary["cpu_load_end"] = cpu_load()
        write_json(args.out / "summary.json", summary)
        print(format_table(["engine", "population", "generation s", "world-steps/s", "compile s"],
                           [[n, t["population"], f"{t['wall_s']:.3f}", f"{t['world_steps_per_s']:.3g}",
                             f"{t['compile_s']:.1f}"] for n, t in timing.items()])
              + "\ngoal (issue 11): one generation of 4,096 episodes of 60 s in under 5 s on one H100", flush=True)
        return summary

    runs = {}
    for name in args.engines:
        for method, (optimiser, iterations) in methods(dim, population, generations, evaluations).items():
            if method not in selected:
                continue

            def run(name=name, optimiser=optimiser, iterations=iterations, method=method):
                result, wall, compile_s = search(objectives[name], optimiser, iterations, repeats, args.seed, dim,
                                                 options)
                return {"best_x": np.asarray(result.best_x).tolist(),
                        "best_value": np.asarray(result.best_value).tolist(),
                        "curve_value": np.asarray(result.history.best_value).tolist(),
                        "curve_evaluations": np.asarray(result.history.evaluations).tolist(),
                        "evaluations": int(np.asarray(result.evaluations).max()), "iterations": iterations,
                        "population": optimiser.population_size, "wall_s": wall, "compile_s": compile_s,
                        "status": status_note(result, f"{name} {method}")}

            runs[(name, method)] = part = parts.get(
                f"run_{name}_{method}", run, engine=name, method=method, iterations=iterations, repeats=repeats,
                optimiser=repr(optimiser), device=device, xla=options, arm=args.arm, substeps=args.substeps)
            progress(f"{name:8s} {method:6s}: best cost median {np.median(part['best_value']):.2f}, "
                     f"{part['evaluations']} evaluations, {part['wall_s']:.1f} s "
                     f"(+ {part['compile_s']:.1f} s compiling)")

    # replay every best policy in both worlds (its own success and the transfer)
    keys = list(runs)
    thetas = np.concatenate([np.asarray(runs[k]["best_x"], np.float32) for k in keys])
    progress(f"replaying {len(thetas)} best policies in both worlds")
    start = time.perf_counter()
    replayed = {"mjx": replay_mjx(world, world_params, policy, controlled, task, thetas, options),
                "pure_jax": replay_pure_jax(params, policy, controlled, task, thetas, options)}
    replayed = jax.tree.map(np.asarray, replayed)
    summary["replay_s"] = time.perf_counter() - start
    progress(f"replayed in {summary['replay_s']:.1f} s (compiling included)")
    offsets = np.cumsum([0] + [len(runs[k]["best_x"]) for k in keys])
    records = {name: {} for name in args.engines}
    for (name, method), lo, hi in zip(keys, offsets[:-1], offsets[1:]):
        part, rows = runs[(name, method)], np.arange(lo, hi)
        other = "pure_jax" if name == "mjx" else "mjx"
        own = metrics(replayed[name][0], task, rows)
        record = {**own, "transfer_success_rate": metrics(replayed[other][0], task, rows)["success_rate"],
                  "transfer_cost_median": metrics(replayed[other][0], task, rows)["cost_median"],
                  "evaluations": part["evaluations"], "iterations": part["iterations"],
                  "population": part["population"], "parallel_worlds": part["population"] * repeats,
                  "wall_s": part["wall_s"], "compile_s": part["compile_s"]}
        if part.get("status"):
            record["status"] = part["status"]
        records[name][method] = record
    for name in args.engines:
        done = records[name].values()
        all_rows = [r for r in done]
        summary[name] = {"success_rate": float(np.mean([r["success_rate"] for r in all_rows])) if all_rows else None,
                         "wall_s": float(sum(r["wall_s"] for r in all_rows)),
                         "compile_s": float(sum(r["compile_s"] for r in all_rows)),
                         "population": population, "parallel_worlds": population * repeats, "methods": records[name]}
    if "mjx" in summary:
        summary["success_rate"] = summary["mjx"]["success_rate"]
        summary["wall_s"] = summary["mjx"]["wall_s"]
    summary["paper"] = {"claim": FIG13_CLAIM, "repeats": RECOVERY_REPEATS,
                        "success_rate_min": TOLERANCES["success_rate_min"]}
    summary["cpu_load_end"] = cpu_load()
    summary["process_cpu_s"] = cpu_seconds()
    summary["process_wall_s"] = time.perf_counter() - progress.start
    write_json(args.out / "summary.json", summary)
    plot(args.out, task, keys, offsets, replayed, runs)
    print(table(summary, records, task, repeats), flush=True)
    return summary


def table(summary, records, task, repeats) -> str:
    need = TOLERANCES["success_rate_min"]
    rows = []
    for name, by_method in records.items():
        for method, r in by_method.items():
            verdict = (("holds" if r["success_rate"] >= need else "not reproduced") if method in CHAPTER_METHODS
                       else "(not in the chapter)")
            rows.append([method, name, r["population"], r["parallel_worlds"], f"{r['success_rate']:.2f}",
                         fmt(r["final_distance_median"]), fmt(r["cost_median"], "{:.2f}"),
                         f"{r['transfer_success_rate']:.2f}", r["evaluations"], f"{r['wall_s']:.1f}",
                         f"{r['compile_s']:.1f}", verdict])
    lines = [f"Fault recovery in the MJX world vs the pure-JAX engine: right surge thruster broken, 3 m target, "
             f"{repeats} repeats per method (chapter §4: {RECOVERY_REPEATS}); device {summary['device']}",
             format_table(["method", "engine", "population", "parallel worlds", "success", "final dist m", "cost",
                           "transfer success", "evals", "wall s", "compile s", "chapter: every optimiser reaches"],
                          rows),
             f"success: final distance < {task.stop_radius_m:g} m (eq. 8 stop rule); transfer: the same best "
             f"policies replayed in the other engine; chapter (Fig. 13): '{FIG13_CLAIM}' (holds here if success >= "
             f"{TOLERANCES['success_rate_min']:g}; SA is in experiments/fault_recovery.py)"]
    for name, t in summary["generation_timing"].items():
        lines.append(f"one generation, {name}: {t['population']} episodes of {task.horizon_s:g} s in "
                     f"{t['wall_s']:.3f} s "
                     f"({t['world_steps_per_s']:.3g} world-steps/s), compile {t['compile_s']:.1f} s "
                     f"(goal on one H100: < 5 s at 4,096)")
    for name, by_method in records.items():
        for method in ("CMA-ES", "OpenES"):
            r = by_method.get(method)
            if r:
                lines.append(f"{method}, {name}: {r['wall_s'] / r['iterations']:.3f} s per generation of "
                             f"{r['population']} "
                             f"x {repeats} repeats = {r['parallel_worlds']} parallel episodes of {task.horizon_s:g} s")
    lines.append(f"process: {summary['process_wall_s']:.0f} s wall, {summary['process_cpu_s']:.0f} s CPU; CPU load "
                 f"(1, 5, 15 min) at start {summary['cpu_load_start']}, end {summary['cpu_load_end']}")
    return "\n".join(lines)


def plot(out, task, keys, offsets, replayed, runs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    colors = {"CMA-ES": "tab:purple", "OpenES": "tab:orange", "Price": "tab:blue", "DE": "tab:green"}
    styles = {"mjx": "-", "pure_jax": "--"}
    labels = {"mjx": "MJX world", "pure_jax": "pure-JAX engine"}

    fig = plt.figure(figsize=(12, 5.5))
    for col, name in enumerate(ENGINES):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        eta = replayed[name][1]
        handles = []
        for (engine, method), lo, hi in zip(keys, offsets[:-1], offsets[1:]):
            if engine != name:
                continue
            for i in range(lo, hi):
                ax.plot(eta[i, :, 0], eta[i, :, 1], eta[i, :, 2], color=colors[method], lw=0.7)
            handles.append(Line2D([], [], color=colors[method], label=f"{method} ({hi - lo} repeats)"))
        ax.scatter([0], [0], [0], color="k", marker="o")
        low, high = min(float(eta[..., 2].min()), 0.0), max(float(eta[..., 2].max()), 0.0)
        ax.plot([task.target_xy[0]] * 2, [task.target_xy[1]] * 2, [low, high], color="k", ls=":", lw=1.5)
        handles += [Line2D([], [], color="k", marker="o", ls="", label="start"),
                    Line2D([], [], color="k", ls=":",
                           label=f"target {task.target_xy} m (eq. 8 is horizontal: any depth)")]
        ax.set_xlabel("north x [m]")
        ax.set_ylabel("east y [m]")
        ax.set_zlabel("depth z [m]")
        ax.invert_zaxis()
        ax.set_title(f"best policies found in the {labels[name]}, replayed there", fontsize=9)
        ax.legend(handles=handles, fontsize=7, loc="upper left")
    fig.suptitle("Fault recovery (right surge thruster broken): 3-D trajectories of the learned state policies",
                 fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "trajectories_3d.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.5, 5))
    for (name, method) in keys:
        part = runs[(name, method)]
        value = np.asarray(part["curve_value"], float)  # (R, I)
        evals = np.median(np.asarray(part["curve_evaluations"], float), axis=0)
        median = np.median(value, axis=0)
        ax.plot(evals, median, styles[name], color=colors[method], label=f"{method}, {labels[name]}")
        if value.shape[0] > 1:
            ax.fill_between(evals, *np.percentile(value, [25, 75], axis=0), color=colors[method], alpha=0.12)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("episode evaluations")
    ax.set_ylabel("best cost so far, eq. 8 (median over repeats; 25-75 % shaded)")
    ax.set_title("Learning curves: MJX world (solid) vs pure-JAX engine (dashed)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "learning_curves.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 5))
    mjx_cost, pure_cost = replayed["mjx"][0].cost, replayed["pure_jax"][0].cost
    for (name, method), lo, hi in zip(keys, offsets[:-1], offsets[1:]):
        ax.scatter(pure_cost[lo:hi], mjx_cost[lo:hi], color=colors[method], marker="o" if name == "mjx" else "x",
                   s=18, label=f"{method}, found in the {labels[name]}")
    finite = np.isfinite(mjx_cost) & np.isfinite(pure_cost)
    if finite.any():
        lo, hi = float(min(mjx_cost[finite].min(), pure_cost[finite].min())), float(
            max(mjx_cost[finite].max(), pure_cost[finite].max()))
        ax.plot([lo, hi], [lo, hi], color="0.6", lw=0.8, label="equal cost")
    ax.set_xlabel("cost in the pure-JAX engine (eq. 8)")
    ax.set_ylabel("cost in the MJX world (eq. 8)")
    ax.set_title("The same best policies in both worlds", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "transfer.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(cli(main))
