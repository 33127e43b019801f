"""Thruster-failure recovery of the Girona 500: Fig. 12-14 of Kormushev et al., "Robot Learning for
Persistent Autonomy" §4.5.

The right (starboard) surge thruster is broken and the vehicle must move 3 m in surge. Writes, under
``--out``:

* ``fig12_thruster_commands.png``: the original controller's thruster commands, healthy vs broken;
* ``fig13_policies.png``: trajectories and velocity profiles of the time- and state-dependent
  policies found by every optimiser over all repeats;
* ``fig14_trajectories.png``: healthy original controller, broken original controller, learned policy;
* ``fig_gradient_vs_derivative_free.png``: GD-BPTT beside Price, SA, DE and CMA-ES, per policy kind:
  success rate and median final distance of the best-so-far policies against wall time and against
  episodes simulated (every search on the same engine: the fused kernels on a GPU, GD-BPTT through
  their hand-written adjoint);
* ``summary.json``: per policy x optimiser ``success_rate`` (final distance < 0.2 m),
  ``final_distance_mean``/``_std``/``_median``, ``cost_median`` (eq. 8), ``path_length_median_m``,
  ``time_to_target_median_s``, ``evaluations_to_first_success_median`` (when the best-so-far policy
  first succeeds, from 20 checkpoints per run), ``evaluations``, ``wall_s``, ``compile_s`` (plus
  diverged runs and the optimiser's status when not clean), and the original controller's final
  error with and without the failure. Where every method succeeds (quick mode), cost, path length,
  time to target and evaluations to first success are what separate them. Each record also has
  ``gradient_evaluations`` and ``episodes_simulated`` (see :data:`COUNTING`) and its progress
  ``curve``; ``comparison`` holds the gradient-vs-derivative-free table (:func:`comparison`).

Policies: constant (2 parameters), time-dependent (8), state-dependent (32) Fourier policies on the two
working horizontal thrusters; optimisers: Modified Price's, simulated annealing and differential
evolution (the chapter's three), CMA-ES, and gradient descent (Adam) through the differentiable
dynamics (backpropagation through time), each repeated over seeds in one vmapped call sharded over
the local devices (the chapter repeats each 50 times). Every optimiser gets about the same number of
episode evaluations. Each finished run is stored at once under ``--out``/parts (its best policies,
checkpoints, times and engine); a rerun with the same settings and code on the same device reuses it
and replays the episodes, so an interrupted experiment resumes where it stopped (``--fresh``
recomputes).

    python -m experiments.fault_recovery --quick
"""

from __future__ import annotations

import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import (Parts, Progress, base_parser, cli, compiler_options, error_summary, format_table,
                                parse_args, positive_int, status_note)
from vjax.auv.params import THRUSTER_NAMES, cola2_params
from vjax.io import save_figure, write_json
from vjax.optim import CMAES, DifferentialEvolution, GradientDescent, ModifiedPrice, SimulatedAnnealing
from vjax.parallel import sharded_vmap
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import choose_engine

BROKEN = np.array([1.0, 0.0, 1.0, 1.0, 1.0], np.float32)  # right (starboard) surge thruster off (NumPy: importing
# this module must not start a JAX backend)
POLICY_KINDS = ("constant", "time", "state")
PAPER_OPTIMISERS = ("Price", "SA", "DE")
OPTIMISERS = ("Price", "SA", "DE", "CMA-ES", "GD-BPTT")
QUICK_TIME = "3 repeats, 160 episodes per search; about 1.5 minutes on 2 CPU cores, mostly compiling 15 searches"


def make_optimisers(num_parameters: int, evaluations: int) -> dict:
    """name -> (optimiser, iterations) with about ``evaluations`` episodes each."""
    price_population = max(num_parameters + 2, min(10 * num_parameters, evaluations // 4))
    return {
        "Price": (ModifiedPrice(population_size=price_population), max(1, (evaluations - price_population) * 2 // 3)),
        "SA": (SimulatedAnnealing(initial_std=0.3, final_std=0.01, population_size=4), max(1, evaluations // 4)),
        "DE": (DifferentialEvolution(population_size=20), max(1, evaluations // 20 - 1)),
        "CMA-ES": (CMAES(initial_std=0.3, population_size=16), max(1, evaluations // 16)),
        "GD-BPTT": (GradientDescent(0.02, "adam", name="GD-BPTT"), max(1, evaluations // 4)),
    }


def search(params, kind: str, name: str, optimiser, iterations: int, repeats: int, seed: int, task,
           engine: str = "auto", options: dict | None = None):
    """Run ``repeats`` searches in one call; returns (result, wall_s, compile_s, engine). With XLA
    ``options`` (quick mode on a CPU, :func:`experiments.common.compiler_options`) the repeats are one
    ``jit(vmap)`` compiled with them, else :func:`vjax.parallel.sharded_vmap` over the local devices."""
    engine = choose_engine(engine, name == "GD-BPTT")
    controlled = recovery.working_thrusters(BROKEN)
    policy = FourierPolicy(kind=kind, num_outputs=len(controlled))
    objective = recovery.recovery_objective(params, BROKEN, policy, controlled, task, engine=engine)
    dim = policy.num_parameters
    bounds = (-jnp.ones(dim), jnp.ones(dim))
    keys = jax.random.split(jax.random.key(seed), repeats)
    # GD starts from small random policies (from zero all repeats would be identical)
    starts = 0.05 * jax.random.normal(jax.random.key(seed + 1), (repeats, dim)) if name == "GD-BPTT" else jnp.zeros(
        (repeats, dim))
    one = lambda k, x: optimiser.run(k, objective, x, iterations, bounds)  # noqa: E731
    start = time.perf_counter()
    try:
        if options:
            compiled = jax.jit(jax.vmap(one)).lower(keys, starts).compile(compiler_options=options)
        else:
            compiled = sharded_vmap(one).compile(keys, starts)
    except Exception as error:  # a GPU toolchain whose Pallas/Triton lowering rejects the kernel
        if engine != "fused":
            raise
        warnings.warn(f"the fused (Pallas) engine did not compile ({error_summary(error)}); "
                      "falling back to the fleet engine", stacklevel=2)
        return search(params, kind, name, optimiser, iterations, repeats, seed, task, "fleet", options)
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    result = jax.block_until_ready(compiled(keys, starts))
    wall = time.perf_counter() - start
    return result, wall, compile_s, engine


def _best_episodes(params, kind: str, best_x, task):
    controlled = recovery.working_thrusters(BROKEN)
    policy = FourierPolicy(kind=kind, num_outputs=len(controlled))
    return jax.vmap(lambda th: recovery.policy_episode(params, BROKEN, policy, th, controlled, task,
                                                       record=True))(best_x)


def episode_replay(options: dict | None = None):
    """``replay(params, kind, best_x (N, D), task)``: recorded episodes (trajectories included) of the
    policies ``best_x`` of one kind, jitted with XLA ``options``; one compilation per kind (and N),
    shared by all its optimisers."""
    return jax.jit(_best_episodes, static_argnames=("kind", "task"), compiler_options=options)


best_episodes = episode_replay()


CHECKPOINTS = 20  # points along each run's best-so-far path replayed to find its first success


def checkpoint_index(iterations: int) -> np.ndarray:
    """``CHECKPOINTS`` iteration indices from the first to the last (repeated when there are fewer
    iterations): the same count for every optimiser, so the replay compiles once per policy kind."""
    return np.linspace(0, iterations - 1, CHECKPOINTS).round().astype(int)


def path_length(positions) -> np.ndarray:
    """``positions (..., T, 2)`` -> the length of each path [m] (a stopped episode's frozen state adds 0)."""
    return np.linalg.norm(np.diff(np.asarray(positions), axis=-2), axis=-1).sum(-1)


def describe(kind: str, part: dict, task, dim: int, replay=best_episodes, gradient: bool = False) -> tuple[dict, object]:
    """Replay a stored run's checkpoints and final policies (with ``replay``, see :func:`episode_replay`);
    returns the summary record and the final episodes (with trajectories). ``gradient``: the run is
    GD-BPTT's (its evaluations are gradients, see :func:`progress_curve`)."""
    best_x = np.asarray(part["best_x"], float)  # (R, D)
    path_x = np.asarray(part["checkpoint_x"], float)  # (R, C, D)
    repeats = best_x.shape[0]
    thetas = np.concatenate([path_x, best_x[:, None]], axis=1).reshape(-1, dim)
    replay = replay(cola2_params(), kind, jnp.asarray(thetas, jnp.float32), task)  # fresh or resumed alike
    replay = jax.tree.map(lambda a: np.asarray(a).reshape(repeats, CHECKPOINTS + 1, *np.shape(a)[1:]), replay)
    episodes = jax.tree.map(lambda a: a[:, -1], replay)
    finite = np.asarray(episodes.finite)
    final = np.asarray(episodes.final_distance)
    success = finite & (final < task.stop_radius_m + 1e-6)
    reached_path = np.asarray(replay.finite & replay.reached)[:, :-1]  # (R, C)
    evaluations_path = np.asarray(part["checkpoint_evaluations"], float)  # (R, C)
    first = np.where(reached_path.any(1), evaluations_path[np.arange(repeats), np.argmax(reached_path, 1)], np.nan)
    lengths = path_length(np.asarray(episodes.positions)[..., :2])
    best_value = np.asarray(part["best_value"], dtype=float)
    curve = progress_curve(part, np.asarray(replay.finite), np.asarray(replay.final_distance), task.stop_radius_m,
                           gradient)
    wall_path = np.asarray(curve["wall_s"][:-1])
    first_wall = np.where(reached_path.any(1), wall_path[np.argmax(reached_path, 1)], np.nan)

    def stat(values, fn):
        values = np.asarray(values, float)[finite]
        return float(fn(values)) if values.size else None

    record = {
        "parameters": dim,
        "success_rate": float(success.mean()),
        "final_distance_mean": stat(final, np.mean),
        "final_distance_std": stat(final, np.std),
        "final_distance_median": stat(final, np.median),
        "cost_mean": stat(best_value, np.mean),
        "cost_median": stat(best_value, np.median),
        "path_length_median_m": stat(lengths, np.median),
        "time_to_target_median_s": (float(np.median(np.asarray(episodes.end_time)[success]))
                                    if success.any() else None),
        "evaluations_to_first_success_median": (float(np.nanmedian(first)) if np.isfinite(first).any() else None),
        "wall_s_to_first_success_median": (float(np.nanmedian(first_wall)) if np.isfinite(first_wall).any()
                                           else None),
        "evaluations": part["evaluations"],
        "gradient_evaluations": curve["gradient_evaluations"][-1],
        "episodes_simulated": curve["episodes_simulated"][-1],
        "iterations": part["iterations"],
        "wall_s": part["wall_s"],
        "compile_s": part["compile_s"],
        "diverged_runs": int((~finite).sum()),
        "engine": part["engine"],
    }
    if part.get("status"):
        record["status"] = part["status"]
    record["curve"] = curve
    return record, episodes


def progress_curve(part: dict, finite, final_distance, radius: float, gradient: bool = False) -> dict:
    """The search's progress at its ``CHECKPOINTS`` checkpoints and at its end, from the replayed
    best-so-far policies (``finite``, ``final_distance``: ``(R, C + 1)``): per point the success rate
    and the median final distance over repeats, against the evaluations, the episodes simulated and the
    wall time.

    Counting: ``evaluations`` is the optimiser's count (an objective call for the derivative-free
    methods; for GD-BPTT one value-and-gradient, its ``gradient_evaluations``). ``episodes_simulated``
    counts passes through the 600-step dynamics: one per derivative-free evaluation; two per gradient
    (the forward episode and the reverse adjoint sweep over the same steps) plus one for GD's last
    point, which is only evaluated. The wall time at a checkpoint is the run's wall time times the
    fraction of its iterations done (a run is one compiled call; its iterations cost about the same,
    the initial population of Price and DE falling in the first)."""
    index = checkpoint_index(part["iterations"])
    evaluations = np.median(np.asarray(part["checkpoint_evaluations"], float), axis=0)
    evaluations = np.append(evaluations, float(part["evaluations"]))
    gradients = evaluations if gradient else np.zeros_like(evaluations)
    episodes = 2 * evaluations if gradient else evaluations
    if gradient:
        episodes[-1] = 2 * (evaluations[-1] - 1) + 1  # the last point: a value only
    wall = np.append(part["wall_s"] * (index + 1) / part["iterations"], part["wall_s"])
    success = np.asarray(finite) & (np.asarray(final_distance) < radius + 1e-6)
    distance = np.where(np.asarray(finite), np.asarray(final_distance), np.nan)
    medians = [float(np.nanmedian(col)) if np.isfinite(col).any() else None for col in distance.T]
    return {"evaluations": evaluations.tolist(), "gradient_evaluations": gradients.tolist(),
            "episodes_simulated": episodes.tolist(), "wall_s": wall.tolist(),
            "success_rate": success.mean(0).tolist(), "final_distance_median": medians}


def main(argv=None):
    parser = base_parser(__doc__, "results/fault_recovery", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--repeats", type=positive_int, default=None,
                        help="repeats (seeds) per optimiser and policy (default 50, quick 3)")
    parser.add_argument("--evaluations", type=positive_int, default=None,
                        help="episode evaluations per search, about the same for every optimiser "
                             "(default 3000, quick 160)")
    parser.add_argument("--optimisers", nargs="+", default=None, choices=OPTIMISERS,
                        help="run only these optimisers (default: all)")
    parser.add_argument("--engine", default="auto", choices=("auto", "matrix", "fleet", "fused"),
                        help="episode engine (vjax.policy.recovery_fleet); auto: fused on a GPU, else fleet")
    args = parse_args(parser, argv)
    progress = Progress("fault_recovery")
    parts = Parts(args, __file__, progress)
    options = compiler_options(args.quick)
    replay = episode_replay(options)
    repeats = args.repeats or (3 if args.quick else 50)
    evaluations = args.evaluations or (160 if args.quick else 3000)
    params = cola2_params()
    task = recovery.RecoveryTask()
    healthy = recovery.original_controller_episode(params, jnp.ones(5), task)
    broken = recovery.original_controller_episode(params, BROKEN, task)
    summary = {
        "task": {"target_xy_m": list(task.target_xy), "horizon_s": task.horizon_s, "stop_radius_m": task.stop_radius_m,
                 "broken_thruster": THRUSTER_NAMES[1], "repeats": repeats, "evaluations_budget": evaluations},
        "original_controller": {"final_error_healthy_m": float(healthy.final_distance),
                                "final_error_broken_m": float(broken.final_distance),
                                "path_length_healthy_m": float(path_length(np.asarray(healthy.positions)[:, :2])),
                                "path_length_broken_m": float(path_length(np.asarray(broken.positions)[:, :2]))},
        "policies": {},
    }
    progress(f"original controller: final error {summary['original_controller']['final_error_healthy_m']:.3f} m "
             f"healthy, {summary['original_controller']['final_error_broken_m']:.3f} m with the right surge thruster broken")
    selected = [n for n in OPTIMISERS if not args.optimisers or n in args.optimisers]
    progress(f"{len(POLICY_KINDS)} policies x {len(selected)} optimisers x {repeats} repeats, about {evaluations} "
             "episodes each; every search compiles once (a few to tens of seconds on a CPU), then runs")
    traces, notes, total_start = {}, [], time.perf_counter()
    for kind in POLICY_KINDS:
        dim = FourierPolicy(kind=kind, num_outputs=2).num_parameters
        for name, (optimiser, iterations) in make_optimisers(dim, evaluations).items():
            if name not in selected:
                continue

            def run_search(kind=kind, name=name, optimiser=optimiser, iterations=iterations):
                result, wall, compile_s, engine = search(
                    params, kind, name, optimiser, iterations, repeats, args.seed, task, args.engine, options)
                index = checkpoint_index(iterations)
                note = status_note(result, f"{kind} {name}")
                return {"best_x": np.asarray(result.best_x).tolist(),
                        "best_value": np.asarray(result.best_value).tolist(),
                        "checkpoint_x": np.asarray(result.history.best_x)[:, index].tolist(),
                        "checkpoint_evaluations": np.asarray(result.history.evaluations)[:, index].tolist(),
                        "evaluations": int(np.asarray(result.evaluations).max()), "iterations": iterations,
                        "wall_s": wall, "compile_s": compile_s, "engine": engine, "status": note}

            # each run is stored under OUT/parts as soon as it ends: an interrupted experiment resumes there
            part = parts.get(f"run_{kind}_{name}", run_search, kind=kind, optimiser=name, iterations=iterations,
                             repeats=repeats, engine=choose_engine(args.engine, name == "GD-BPTT"),
                             device=jax.devices()[0].device_kind, task=repr(task), optimiser_settings=repr(optimiser),
                             xla=options)
            record, episodes = describe(kind, part, task, dim, replay, gradient=name == "GD-BPTT")
            summary["policies"].setdefault(kind, {})[name] = record
            traces[(kind, name)] = episodes
            if record.get("status"):
                notes.append(record["status"])
            progress(f"{kind:8s} {name:8s} D={dim:2d}: success {record['success_rate']:.2f}, final distance "
                     f"{fmt(record['final_distance_mean'])} +- {fmt(record['final_distance_std'])} m, "
                     f"{record['evaluations']} evaluations, {record['wall_s']:.1f} s "
                     f"(+ {record['compile_s']:.1f} s compiling)")
    figure13 = [summary["policies"][k][n] for k in POLICY_KINDS for n in PAPER_OPTIMISERS
                if n in summary["policies"].get(k, {})]
    summary["figure13_wall_s"] = float(sum(r["wall_s"] for r in figure13))  # the searches themselves
    summary["figure13_compile_s"] = float(sum(r["compile_s"] for r in figure13))
    summary["comparison"] = comparison(summary["policies"])
    summary["total_wall_s"] = time.perf_counter() - total_start
    write_json(args.out / "summary.json", summary)
    plot(args.out, healthy, broken, traces, task)
    plot_comparison(args.out, summary["policies"], repeats, task.stop_radius_m)
    rows = [[k, n, r["parameters"], f"{r['success_rate']:.2f}", fmt(r["final_distance_median"]),
             fmt(r["cost_median"], "{:.2f}"), fmt(r["path_length_median_m"], "{:.2f}"),
             fmt(r["time_to_target_median_s"], "{:.1f}"), fmt(r["evaluations_to_first_success_median"], "{:.0f}"),
             r["evaluations"], f"{r['wall_s']:.1f}", f"{r['compile_s']:.1f}"]
            for k in POLICY_KINDS for n, r in summary["policies"].get(k, {}).items()]
    original = summary["original_controller"]
    print(f"Fault recovery, right surge thruster broken, 3 m surge target, {repeats} repeats, medians over repeats "
          f"(paper: policies reach the target where the original controller does not)\n"
          f"original controller final error: healthy {original['final_error_healthy_m']:.3f} m, "
          f"broken {original['final_error_broken_m']:.3f} m\n"
          + format_table(["policy", "optimiser", "D", "success", "final dist m", "cost", "path m", "reach s",
                          "evals to 1st success", "evals", "wall s", "compile s"], rows)
          + f"\nsuccess: final distance < {task.stop_radius_m:g} m; cost: eq. 8 of the best policy; path: length of "
            f"its (x, y) path; reach s: time to reach the target; evals to 1st success: when the best-so-far policy "
            f"first succeeds ({CHECKPOINTS} checkpoints per run)"
          + f"\nFig. 13 (3 policies x Price/SA/DE x {repeats} repeats): {summary['figure13_wall_s']:.1f} s searching "
            f"+ {summary['figure13_compile_s']:.1f} s compiling (goal for the whole experiment: < 60 s on one H100)"
          + "".join(f"\nnote: {n}" for n in notes), flush=True)
    print(comparison_table(summary["comparison"]), flush=True)
    return summary


COUNTING = ("evaluations: the optimiser's objective calls (GD-BPTT: value-and-gradient calls, its gradient "
            "evaluations); episodes simulated: passes through the episode's dynamics, one per derivative-free "
            "evaluation, two per gradient (the forward episode and the reverse adjoint sweep) plus GD's final "
            "value; GD-BPTT's budget charges a gradient 4 episodes (iterations = evaluations / 4)")


def _at(curve: dict, axis: str, limit: float, field: str):
    """The value of ``curve[field]`` at its last point with ``curve[axis] <= limit`` (None before the first)."""
    xs, ys = curve[axis], curve[field]
    inside = [y for x, y in zip(xs, ys) if x <= limit * (1 + 1e-9)]
    return inside[-1] if inside else None


def comparison(policies: dict) -> dict:
    """GD-BPTT beside the derivative-free methods, per policy kind: each method's success rate and median
    final distance at its end, at the wall time of the fastest method of the kind (``equal_wall_s``)
    and at the episodes simulated of the most frugal one (``equal_episodes``), read off the runs'
    progress curves (:func:`progress_curve`), with the counts of :data:`COUNTING` and the engine."""
    out = {"counting": COUNTING, "kinds": {}}
    for kind, records in policies.items():
        curves = {n: r["curve"] for n, r in records.items() if r.get("curve")}
        if not curves:
            continue
        equal_wall = min(c["wall_s"][-1] for c in curves.values())
        equal_episodes = min(c["episodes_simulated"][-1] for c in curves.values())
        methods = {}
        for name, curve in curves.items():
            r = records[name]
            methods[name] = {
                "engine": r.get("engine"), "evaluations": r["evaluations"],
                "gradient_evaluations": r.get("gradient_evaluations"), "episodes_simulated": r.get("episodes_simulated"),
                "wall_s": r["wall_s"], "ms_per_evaluation": 1e3 * r["wall_s"] / max(1, r["evaluations"]),
                "success_rate": r["success_rate"], "final_distance_median": r["final_distance_median"],
                "wall_s_to_first_success_median": r.get("wall_s_to_first_success_median"),
                "success_rate_at_equal_wall": _at(curve, "wall_s", equal_wall, "success_rate"),
                "final_distance_median_at_equal_wall": _at(curve, "wall_s", equal_wall, "final_distance_median"),
                "success_rate_at_equal_episodes": _at(curve, "episodes_simulated", equal_episodes, "success_rate"),
            }
        out["kinds"][kind] = {"equal_wall_s": equal_wall, "equal_episodes": equal_episodes, "methods": methods}
    return out


def comparison_table(result: dict) -> str:
    """The gradient-vs-derivative-free table (plain text) of :func:`comparison`'s result."""
    rows = []
    for kind, block in result["kinds"].items():
        for name, m in block["methods"].items():
            rows.append([kind, name, m["engine"], m["evaluations"], fmt(m["gradient_evaluations"], "{:.0f}"),
                         fmt(m["episodes_simulated"], "{:.0f}"), f"{m['wall_s']:.2f}", f"{m['ms_per_evaluation']:.2f}",
                         f"{m['success_rate']:.2f}", fmt(m["final_distance_median"]),
                         fmt(m["wall_s_to_first_success_median"], "{:.2f}"),
                         fmt(m["success_rate_at_equal_wall"], "{:.2f}"),
                         fmt(m["success_rate_at_equal_episodes"], "{:.2f}")])
    equal = ", ".join(f"{k} {b['equal_wall_s']:.2f} s / {b['equal_episodes']:.0f} episodes"
                      for k, b in result["kinds"].items())
    return ("GD-BPTT beside the derivative-free methods (one engine per run, named; success: final distance < "
            "0.2 m)\n"
            + format_table(["policy", "optimiser", "engine", "evals", "grad evals", "episodes sim.", "wall s",
                            "ms/eval", "success", "final dist m", "wall s to 1st success", "success @ equal wall",
                            "success @ equal episodes"], rows)
            + f"\nequal wall / equal episodes: the fastest / most frugal method of each kind ({equal}); "
            + result["counting"])


def fmt(value, pattern: str = "{:.3f}") -> str:
    return "-" if value is None else pattern.format(value)


def plot(out, healthy, broken, traces, task):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    t = np.arange(1, task.num_steps + 1) * task.dt
    fig, axes = plt.subplots(5, 2, figsize=(9, 9), sharex=True, sharey="row")
    for col, (label, episode) in enumerate((("healthy", healthy), ("right surge thruster broken", broken))):
        for i in range(5):
            axes[i, col].plot(t, np.asarray(episode.commands)[:, i], lw=1)
            axes[i, col].axhline(0.0, color="0.8", lw=0.5)
            if col == 0:
                axes[i, col].set_ylabel(f"{THRUSTER_NAMES[i]}\n[N]", fontsize=7)
        axes[0, col].set_title(f"original controller, {label}", fontsize=9)
        axes[-1, col].set_xlabel("time [s]")
    fig.suptitle(f"Fig. 12: thruster commands of the original controller (target {task.target_xy} m)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "fig12_thruster_commands.png", dpi=90)
    plt.close(fig)

    colors = {"Price": "tab:blue", "SA": "tab:orange", "DE": "tab:green", "CMA-ES": "tab:purple",
              "GD-BPTT": "tab:brown"}
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    for row, kind in enumerate(("time", "state")):
        names = [n for n in PAPER_OPTIMISERS if (kind, n) in traces]
        for name in names:
            ep = traces[(kind, name)]
            for r in range(ep.positions.shape[0]):
                axes[row, 0].plot(ep.positions[r, :, 0], ep.positions[r, :, 1], lw=0.7, color=colors[name])
                axes[row, 1].plot(ep.velocities[r, :, 0], ep.velocities[r, :, 1], lw=0.7, color=colors[name])
        axes[row, 0].plot(*broken.positions[:, :2].T, color="tab:red", lw=1, ls="--")
        axes[row, 0].plot(0, 0, "ko", ms=5)
        axes[row, 0].plot(*task.target_xy, "k*", ms=12)
        circle = plt.Circle(task.target_xy, task.stop_radius_m, fill=False, color="k", lw=0.6, ls=":")
        axes[row, 0].add_patch(circle)
        axes[row, 0].set_aspect("equal", adjustable="datalim")
        axes[row, 0].set_title(f"{kind}-dependent policy: trajectories", fontsize=9)
        axes[row, 0].set_xlabel("north x [m]")
        axes[row, 0].set_ylabel("east y [m]")
        axes[row, 1].set_title(f"{kind}-dependent policy: velocity profiles", fontsize=9)
        axes[row, 1].set_xlabel("north velocity [m/s]")
        axes[row, 1].set_ylabel("east velocity [m/s]")
        handles = [Line2D([], [], color=colors[n], label=f"{n} ({traces[(kind, n)].positions.shape[0]} repeats)")
                   for n in names]
        handles += [Line2D([], [], color="tab:red", ls="--", label="original controller, broken"),
                    Line2D([], [], color="k", marker="*", ls="", label=f"target (stop radius {task.stop_radius_m:g} m)")]
        axes[row, 0].legend(handles=handles, fontsize=7)
    fig.suptitle("Fig. 13: policies learned with the right surge thruster broken (Price, SA, DE)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "fig13_policies.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 5))
    ax.plot(healthy.positions[:, 0], healthy.positions[:, 1], color="tab:blue", label="healthy, original controller")
    ax.plot(broken.positions[:, 0], broken.positions[:, 1], color="tab:red", label="broken, original controller")
    kind, name = ("state", "DE") if ("state", "DE") in traces else next(iter(traces))
    best = traces[(kind, name)]
    i = int(np.argmin(np.asarray(best.cost)))
    ax.plot(best.positions[i, :, 0], best.positions[i, :, 1], color="tab:green",
            label=f"broken, learned {kind}-dependent policy ({name})")
    ax.plot(0, 0, "ko", ms=5, label="start")
    ax.plot(*task.target_xy, "k*", ms=12, label="target")
    ax.set_xlabel("north x [m]")
    ax.set_ylabel("east y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Fig. 14: reaching the target with the right surge thruster broken", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "fig14_trajectories.png", dpi=90)
    plt.close(fig)


def plot_comparison(out, policies: dict, repeats: int, radius: float):
    """``fig_gradient_vs_derivative_free.png``: success rate and median final distance of the best-so-far
    policies against wall time and against episodes simulated, one line per method, one column per
    policy kind (from the records' ``curve``, :func:`progress_curve`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in POLICY_KINDS if any(r.get("curve") for r in policies.get(k, {}).values())]
    if not kinds:
        return
    colors = {"Price": "tab:blue", "SA": "tab:orange", "DE": "tab:green", "CMA-ES": "tab:purple",
              "GD-BPTT": "tab:brown"}
    panels = (("wall_s", "success_rate", "wall time [s]", "success rate"),
              ("episodes_simulated", "success_rate", "episodes simulated", "success rate"),
              ("wall_s", "final_distance_median", "wall time [s]", "median final distance [m]"),
              ("episodes_simulated", "final_distance_median", "episodes simulated", "median final distance [m]"))
    from matplotlib.ticker import NullFormatter

    fig, axes = plt.subplots(len(panels), len(kinds), figsize=(max(7.0, 4.2 * len(kinds)), 12.5), squeeze=False)
    for col, kind in enumerate(kinds):
        for row, (x, y, xlabel, ylabel) in enumerate(panels):
            ax = axes[row, col]
            for name, record in policies[kind].items():
                curve = record.get("curve")
                if not curve:
                    continue
                ys = np.array([np.nan if v is None else v for v in curve[y]], float)
                ax.plot(curve[x], ys, marker=".", ms=3, lw=1.2, color=colors.get(name),
                        label=f"{name} ({record.get('engine')})")
            if y == "final_distance_median":
                ax.axhline(radius, color="k", lw=0.6, ls=":", label=f"stop radius {radius:g} m")
                ax.set_yscale("log")
                ax.yaxis.set_minor_formatter(NullFormatter())
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.set_title(f"{kind}-dependent policy" if kind != "constant" else "constant policy", fontsize=9)
            ax.grid(alpha=0.3)
        axes[0, col].legend(fontsize=7)
    fig.suptitle(f"GD through the dynamics (GD-BPTT) vs derivative-free search, {repeats} repeats,\n"
                 "best-so-far policies (episodes simulated: 2 per gradient, forward + adjoint sweep)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "fig_gradient_vs_derivative_free.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(cli(main))
