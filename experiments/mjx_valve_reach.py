"""Reaching a valve handle with the I-AUV's end-effector in the MJX world (vehicle and arm together,
the 8 DoF of Carrera et al., OCEANS 2014) under an ocean current and with one thruster at reduced
health: a feedback policy (:mod:`vjax.sim.reach`) searched as in the fault recovery of Kormushev et
al., "Robot Learning for Persistent Autonomy" §4, by CMA-ES and differential evolution (evosax,
:mod:`vjax.optim.evosax_backed`) and Modified Price's algorithm (:mod:`vjax.optim.price`), each
repeated over seeds in one vmapped call (one generation of a population method is one vmapped batch of
MJX episodes: population x training worlds x repeats).

Success (per test world): the end-effector touches the target valve's handle (contact normal force
>= 1 N) with the F/T force below 30 N over the whole episode, the hull never past the panel plane.
The best policy of every repeat is scored on test worlds it was not searched on (other start poses,
valves and detection errors). Writes, under ``--out``:

* ``summary.json``: ``success_rate`` (the best method's, on the test worlds), ``population``,
  ``parallel_worlds``, ``wall_s``, the conditions, the nominal (untuned) policy, and per method
  ``success_rate``, ``contact_rate``, medians of final tip distance, peak F/T and contact force,
  ``cost_median``, ``evaluations``, ``wall_s``, ``compile_s``;
* ``trajectory_3d.png``: vehicle and end-effector paths of the best and the nominal policy in 3-D;
* ``learning_curves.png``: best cost against episodes, per method (median and range over repeats);
* ``forces.png``: F/T force, handle contact force and gap against time for the best policy;
* a table against the 2014 paper's 80 % (its conditions differ: see the table's notes).

Each method's search is stored under ``--out``/parts when it ends (resumed by a rerun with the same
settings, ``--fresh`` recomputes).

    python -m experiments.mjx_valve_reach --quick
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
from vjax.auv.params import THRUSTER_NAMES
from vjax.io import save_figure, write_json
from vjax.optim import CMAES, DifferentialEvolution, ModifiedPrice
from vjax.parallel import sharded_vmap
from vjax.sim import World, WorldConfig, make_params_batch
from vjax.sim import reach

METHODS = ("CMA-ES", "DE", "Price")
PAPER_SUCCESS = 0.80  # Carrera et al. 2014 §IV-C: "In the 80% of the reproductions the valve has been turned"
QUICK_TIME = ("population 8, 3 generations, 2 repeats, 4 s episodes from 1.75 m; mostly compiling the MJX episode "
              "(see summary.json's wall_s and process_cpu_s)")
TIMESTEP = 0.01  # [s] MuJoCo step (contacts: MuJoCo's default solref time constant 0.02 s = 2 steps)
SUBSTEPS = 5  # MuJoCo steps per control step: the policy runs at 20 Hz


def make_methods(population: int, generations: int, price_iterations: int) -> dict:
    """name -> (optimiser, iterations). DE's first generation is its initial population; Price's initial set
    has ``max(population, D + 2)`` points, then one trial (and one quadratic point) per iteration."""
    return {
        "CMA-ES": (CMAES(initial_std=0.3, population_size=population), generations),
        "DE": (DifferentialEvolution(population_size=max(4, population)), max(1, generations - 1)),
        "Price": (ModifiedPrice(population_size=max(population, reach.NUM_PARAMETERS + 2)), price_iterations),
    }


def world_batch(world, n, current, health):
    return make_params_batch(world, n, current_ned=jnp.asarray(current), health=jnp.asarray(health))


def search(world, config, train_params, train_scenarios, optimiser, iterations, repeats, seed, options):
    """``repeats`` searches in one call from the nominal policy (theta = 0); returns (result, wall_s, compile_s)."""
    objective = reach.reach_objective(world, train_params, train_scenarios, config)
    dim = reach.NUM_PARAMETERS
    bounds = (jnp.full(dim, reach.BOUNDS[0]), jnp.full(dim, reach.BOUNDS[1]))
    keys = jax.random.split(jax.random.key(seed), repeats)
    starts = jnp.zeros((repeats, dim))
    one = lambda k, x: optimiser.run(k, objective, x, iterations, bounds)  # noqa: E731
    start = time.perf_counter()
    if options:
        # CPU quick mode: one compiled search run once per repeat (a vmap over repeats would trace the MJX
        # step's jaxpr once more, which is most of the compile time on a CPU)
        single = jax.jit(one).lower(keys[0], starts[0]).compile(compiler_options=options)
        compile_s = time.perf_counter() - start
        start = time.perf_counter()
        runs = [jax.block_until_ready(single(keys[i], starts[i])) for i in range(repeats)]
        result = jax.tree.map(lambda *x: jnp.stack(x), *runs)
    else:
        compiled = sharded_vmap(one).compile(keys, starts)
        compile_s = time.perf_counter() - start
        start = time.perf_counter()
        result = jax.block_until_ready(compiled(keys, starts))
    return result, time.perf_counter() - start, compile_s


def replay_function(world, config, options):
    """``replay(thetas (N, D), params, scenarios)``: recorded episodes of every policy in every world, jitted
    once (every method's best policies and the nominal one go through the same program)."""
    fn = jax.jit(lambda th, p, s: reach.batch_episodes(world, th, p, s, config, record=True))
    cache = {}

    def replay(thetas, params, scenarios):
        key = (thetas.shape, params.health.shape)
        if key not in cache:
            cache[key] = fn.lower(thetas, params, scenarios).compile(
                **({"compiler_options": options} if options else {}))
        return jax.device_get(cache[key](thetas, params, scenarios))

    return replay


def describe(episodes, best_value, force_limit_n: float) -> dict:
    """Summary of one method's test episodes ``(R, W)`` and the repeats' best training costs ``(R,)``."""
    finite = np.asarray(episodes.finite)

    def median(name):
        values = np.asarray(getattr(episodes, name), float)[finite]
        return float(np.median(values)) if values.size else None

    success = np.asarray(episodes.success)
    return {"success_rate": float(success.mean()),
            "success_rate_per_repeat": np.asarray(success.mean(axis=1), float).tolist(),
            "contact_rate": float(np.asarray(episodes.contact).mean()),
            "force_limited_rate": float((np.asarray(episodes.max_ft_force_n) < force_limit_n).mean()),
            "final_tip_distance_median_m": median("final_tip_distance_m"),
            "max_ft_force_median_n": median("max_ft_force_n"),
            "max_contact_force_median_n": median("max_contact_force_n"),
            "contact_time_median_s": (float(np.median(np.asarray(episodes.contact_time_s)[np.asarray(episodes.contact)]))
                                      if np.asarray(episodes.contact).any() else None),
            "min_clearance_median_m": median("min_clearance_m"),
            "test_cost_median": median("cost"),
            "cost_median": float(np.median(np.asarray(best_value, float))),
            "diverged_episodes": int((~finite).sum())}


def main(argv=None):
    parser = base_parser(__doc__, "results/mjx_valve_reach", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--population", type=bounded(int, 4), default=None,
                        help="population of CMA-ES and DE, Price's initial set (default 1024, quick 8)")
    parser.add_argument("--generations", type=positive_int, default=None,
                        help="generations of CMA-ES (DE: one fewer, its first is the initial population) "
                             "(default 10, quick 3)")
    parser.add_argument("--price-iterations", type=positive_int, default=None,
                        help="Modified Price trials after its initial set (sequential: 1-2 episodes each) "
                             "(default 16, quick 3)")
    parser.add_argument("--repeats", type=positive_int, default=None, help="repeats (seeds) per method "
                                                                           "(default 20, quick 2)")
    parser.add_argument("--train-worlds", type=positive_int, default=None,
                        help="worlds every policy is scored in during the search (1: valve 3, top middle, where the 2014 "
                             "demonstrations were made; more: all 4 valves cycled) (default 1)")
    parser.add_argument("--test-worlds", type=positive_int, default=None,
                        help="unseen worlds each repeat's best policy is tested in (default 16, quick 2)")
    parser.add_argument("--horizon", type=positive_float, default=None,
                        help="episode length [s] (a multiple of 0.05; default 8, quick 4)")
    parser.add_argument("--start-north", type=float, default=None,
                        help="start position north [m] of the panel's 2 m (default 0: 2.0 m from the panel; quick "
                             "0.25: 1.75 m, the 2014 paper's inspection distance range 1.75-2.0 m)")
    parser.add_argument("--current", type=float, nargs=3, default=(-0.05, 0.10, 0.0), metavar=("N", "E", "D"),
                        help="ocean current, NED [m/s]")
    parser.add_argument("--faulty-thruster", type=bounded(int, 0, 4), default=1,
                        help=f"index of the thruster at reduced health ({', '.join(f'{i}: {n}' for i, n in enumerate(THRUSTER_NAMES))})")
    parser.add_argument("--health", type=bounded(float, 0.0, 1.0), default=0.4,
                        help="health of that thruster in [0, 1] (its output is scaled by it)")
    parser.add_argument("--detection-noise", type=bounded(float, 0.0), default=0.01,
                        help="standard deviation [m] of the handle detection error per axis")
    parser.add_argument("--start-noise", type=bounded(float, 0.0), default=0.1,
                        help="standard deviation [m] of the start position per axis")
    parser.add_argument("--methods", nargs="+", default=None, choices=METHODS, help="run only these (default all)")
    args = parse_args(parser, argv)
    progress = Progress("mjx_valve_reach")
    parts = Parts(args, __file__, progress, ignore=("methods",))
    total_start = time.perf_counter()
    load_start = os.getloadavg()
    quick = args.quick
    population = args.population or (8 if quick else 1024)
    generations = args.generations or (3 if quick else 10)
    price_iterations = args.price_iterations or (3 if quick else 16)
    repeats = args.repeats or (2 if quick else 20)
    train_worlds = args.train_worlds or 1
    test_worlds = args.test_worlds or (2 if quick else 16)
    horizon = args.horizon or (4.0 if quick else 8.0)
    start_north = args.start_north if args.start_north is not None else (0.25 if quick else 0.0)
    options = compiler_options(quick)

    world = World(config=WorldConfig(arm="actuated", panel=True, timestep=TIMESTEP), substeps=SUBSTEPS)
    config = reach.ReachConfig(horizon_s=horizon)
    reach.num_control_steps(world, config)  # a horizon that is not a whole number of control periods fails here
    health = np.ones(5)
    health[args.faulty_thruster] = args.health
    current = np.asarray(args.current, float)
    train_key, test_key = jax.random.split(jax.random.PRNGKey(args.seed))
    valves_train = (2,) if train_worlds == 1 else tuple(range(world.n_valves))

    def scenarios(k, n, valves):
        s = reach.make_scenarios(world, k, n, valves=valves, start_noise_m=args.start_noise, yaw_noise_rad=0.05,
                                 detection_noise_m=args.detection_noise)
        return s.replace(start_eta=s.start_eta.at[:, 0].add(start_north))

    train_scen = scenarios(train_key, train_worlds, valves_train)
    test_scen = scenarios(test_key, test_worlds, tuple(range(world.n_valves)))
    train_params = world_batch(world, train_worlds, current, health)
    test_params = world_batch(world, test_worlds, current, health)
    calm_params = make_params_batch(world, test_worlds)

    summary = {
        "task": {"success": "end-effector-handle contact force >= 1 N, peak F/T force < 30 N over the episode, "
                            "hull never past the panel plane",
                 "horizon_s": horizon, "control_dt_s": world.dt, "timestep_s": TIMESTEP,
                 "start_distance_to_panel_m": float(world.config.panel_pos_ned[0] - start_north),
                 "current_ned_m_s": current.tolist(), "health": health.tolist(),
                 "faulty_thruster": THRUSTER_NAMES[args.faulty_thruster],
                 "detection_noise_m": args.detection_noise, "start_noise_m": args.start_noise,
                 "train_worlds": train_worlds, "train_valves": list(valves_train), "test_worlds": test_worlds,
                 "policy_parameters": list(reach.PARAMETER_NAMES)},
        "population": population, "generations": generations, "price_iterations": price_iterations,
        "repeats": repeats, "parallel_worlds": population * train_worlds * repeats,
        "device": jax.devices()[0].device_kind, "methods": {},
    }
    progress(f"MJX world: {world.mj_model.nv} dofs, dt {TIMESTEP} s x {SUBSTEPS}; {horizon:g} s episodes; "
             f"population {population} x {train_worlds} worlds x {repeats} repeats = {summary['parallel_worlds']} "
             f"parallel MJX worlds per generation; {THRUSTER_NAMES[args.faulty_thruster]} at health {args.health:g}, "
             f"current {current.tolist()} m/s")
    replay = replay_function(world, config, options)
    selected = [m for m in METHODS if not args.methods or m in args.methods]
    results, best_x = {}, {}
    for name, (optimiser, iterations) in make_methods(population, generations, price_iterations).items():
        if name not in selected:
            continue

        def run_search(optimiser=optimiser, iterations=iterations, name=name):
            progress(f"{name}: compiling and running {repeats} searches of {iterations} iterations")
            result, wall, compile_s = search(world, config, train_params, train_scen, optimiser, iterations,
                                             repeats, args.seed, options)
            return {"best_x": np.asarray(result.best_x).tolist(), "best_value": np.asarray(result.best_value).tolist(),
                    "curve_value": np.asarray(result.history.best_value).tolist(),
                    "curve_evaluations": np.asarray(result.history.evaluations).tolist(),
                    "evaluations": int(np.asarray(result.evaluations).max()), "iterations": iterations,
                    "wall_s": wall, "compile_s": compile_s, "status": status_note(result, name)}

        part = parts.get(f"search_{name}", run_search, method=name, iterations=iterations, repeats=repeats,
                         optimiser_settings=repr(optimiser), device=jax.devices()[0].device_kind, xla=options,
                         config=repr(config))
        results[name] = part
        best_x[name] = np.asarray(part["best_x"], np.float32)
        progress(f"{name}: best training cost median {np.median(part['best_value']):.4f}, {part['evaluations']} "
                 f"episodes per repeat, {part['wall_s']:.1f} s (+ {part['compile_s']:.1f} s compiling)")

    # Test: every repeat's best policy (and the nominal theta = 0) in the unseen worlds, one replay program.
    names = list(results)
    thetas = np.concatenate([np.zeros((1, reach.NUM_PARAMETERS), np.float32)] + [best_x[n] for n in names])
    start = time.perf_counter()
    tested = replay(jnp.asarray(thetas), test_params, test_scen)
    calm = replay(jnp.asarray(thetas), calm_params, test_scen)
    replay_s = time.perf_counter() - start
    progress(f"tested {thetas.shape[0]} policies in {test_worlds} worlds (and in calm water) in {replay_s:.1f} s")

    def rows(tree, lo, hi):
        return jax.tree.map(lambda a: np.asarray(a)[lo:hi], tree)

    nominal, nominal_calm = rows(tested, 0, 1), rows(calm, 0, 1)
    summary["nominal_policy"] = {"success_rate": float(nominal.success.mean()),
                                 "success_rate_calm_healthy": float(nominal_calm.success.mean()),
                                 "contact_rate": float(nominal.contact.mean()),
                                 "max_ft_force_median_n": float(np.median(nominal.max_ft_force_n)),
                                 "final_tip_distance_median_m": float(np.median(nominal.final_tip_distance_m))}
    notes = []
    for i, name in enumerate(names):
        episodes = rows(tested, 1 + i * repeats, 1 + (i + 1) * repeats)
        part = results[name]
        record = describe(episodes, part["best_value"], config.force_limit_n)
        record["success_rate_calm_healthy"] = float(rows(calm, 1 + i * repeats, 1 + (i + 1) * repeats).success.mean())
        record.update(evaluations=part["evaluations"], iterations=part["iterations"], wall_s=part["wall_s"],
                      compile_s=part["compile_s"])
        if part.get("status"):
            record["status"] = part["status"]
            notes.append(part["status"])
        summary["methods"][name] = record
        progress(f"{name}: test success {record['success_rate']:.2f}, contact {record['contact_rate']:.2f}, "
                 f"peak F/T median {fmt(record['max_ft_force_median_n'], '{:.1f}')} N")
    if names:
        best = max(names, key=lambda n: (summary["methods"][n]["success_rate"], -summary["methods"][n]["cost_median"]))
        summary["best_method"] = best
        summary["success_rate"] = summary["methods"][best]["success_rate"]
    else:
        summary["success_rate"] = None
    summary["replay_s"] = replay_s
    summary["wall_s"] = time.perf_counter() - total_start
    summary["search_wall_s"] = float(sum(r["wall_s"] for r in results.values()))
    summary["compile_s"] = float(sum(r["compile_s"] for r in results.values()))
    summary["cpu_load_average_1min"] = {"start": load_start[0], "end": os.getloadavg()[0], "cores": os.cpu_count()}
    usage = resource.getrusage(resource.RUSAGE_SELF)
    summary["process_cpu_s"] = usage.ru_utime + usage.ru_stime  # this process's CPU time (load-independent)
    write_json(args.out / "summary.json", summary)
    if names:
        plot(args.out, world, config, tested, np.asarray(test_scen.valve), names, repeats, results, summary)
    print(table(summary, names), flush=True)
    for n in notes:
        print(f"note: {n}")
    return summary


def fmt(value, pattern="{:.3f}") -> str:
    return "-" if value is None else pattern.format(value)


def table(summary, names) -> str:
    t = summary["task"]
    rows = [["2014 paper (tank, LbD/DMP)", "0.80", "-", "-", "-", "-", "-"],
            ["nominal policy (theta = 0)", f"{summary['nominal_policy']['success_rate']:.2f}",
             f"{summary['nominal_policy']['success_rate_calm_healthy']:.2f}",
             f"{summary['nominal_policy']['contact_rate']:.2f}",
             fmt(summary["nominal_policy"]["max_ft_force_median_n"], "{:.1f}"),
             fmt(summary["nominal_policy"]["final_tip_distance_median_m"]), "-"]]
    for n in names:
        r = summary["methods"][n]
        rows.append([n, f"{r['success_rate']:.2f}", f"{r['success_rate_calm_healthy']:.2f}", f"{r['contact_rate']:.2f}",
                     fmt(r["max_ft_force_median_n"], "{:.1f}"), fmt(r["final_tip_distance_median_m"]),
                     f"{r['evaluations']} / {r['wall_s']:.0f} s"])
    head = (f"Valve reaching in the MJX world: {t['faulty_thruster']} at health {t['health'][THRUSTER_NAMES.index(t['faulty_thruster'])]:g}, "
            f"current {t['current_ned_m_s']} m/s, detection error sd {t['detection_noise_m']} m, "
            f"{summary['repeats']} repeats x {t['test_worlds']} unseen test worlds, population {summary['population']}, "
            f"{summary['parallel_worlds']} parallel worlds")
    notes = ("\nsuccess: contact on the target handle (>= 1 N) with the F/T force < 30 N throughout and the hull clear of "
             "the panel; calm: the same policies in still water with healthy thrusters.\n"
             "The paper's 80 % is a different measure in different conditions: real tank, no imposed current or thruster "
             "fault, a skill learned from 3 teleoperated demonstrations, success = the valve turned (grasp + turn), "
             "failures mostly from visual detection error; here success is the reach-and-touch phase only, in "
             "simulation, with the handle's detection error drawn from a Gaussian, under a current and a weak thruster.")
    return head + "\n" + format_table(["policy", "success", "calm", "contact", "F/T peak N", "final dist m",
                                       "episodes / wall"], rows) + notes


def handle_positions_ned(world) -> np.ndarray:
    """``(n_valves, 3)`` handle centres in NED [m] (MuJoCo C kinematics of the world's model)."""
    import mujoco

    from vjax.sim import frames

    data = mujoco.MjData(world.mj_model)
    mujoco.mj_kinematics(world.mj_model, data)
    return np.array([frames.FLIP @ data.geom(f"handle{i + 1}").xpos for i in range(world.n_valves)])


def plot(out, world, config, tested, test_valves, names, repeats, results, summary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"CMA-ES": "tab:purple", "DE": "tab:green", "Price": "tab:blue"}
    # Learning curves.
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for n in names:
        value = np.asarray(results[n]["curve_value"], float)
        evals = np.asarray(results[n]["curve_evaluations"], float)
        x = np.median(evals, axis=0)
        ax.plot(x, np.median(value, axis=0), color=colors[n], label=f"{n} (median of {value.shape[0]} repeats)")
        ax.fill_between(x, value.min(axis=0), value.max(axis=0), color=colors[n], alpha=0.2)
    ax.set_xlabel("episodes evaluated per repeat")
    ax.set_ylabel("best training cost (gap [m] + penalties)")
    ax.set_yscale("log")
    ax.set_title("Valve reaching in the MJX world: learning curves (range over repeats shaded)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "learning_curves.png", dpi=90)
    plt.close(fig)

    # Best policy: method with the best success, its lowest-cost test episode.
    best = summary["best_method"]
    i = names.index(best)
    lo = 1 + i * repeats
    cost = np.asarray(tested.cost)[lo:lo + repeats]
    r, w = np.unravel_index(int(np.argmin(cost)), cost.shape)
    traj = jax.tree.map(lambda a: np.asarray(a)[lo + r, w], tested.trajectory)
    nominal = jax.tree.map(lambda a: np.asarray(a)[0, w], tested.trajectory)
    handles = handle_positions_ned(world)
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    for label, tr, style in ((f"{best} best policy", traj, "-"), ("nominal policy (theta = 0)", nominal, ":")):
        ax.plot(tr["eta"][:, 0], tr["eta"][:, 1], tr["eta"][:, 2], style, color="tab:orange", label=f"vehicle, {label}")
        ax.plot(tr["tip_ned"][:, 0], tr["tip_ned"][:, 1], tr["tip_ned"][:, 2], style, color="tab:red",
                label=f"end-effector, {label}")
    ax.scatter(handles[:, 0], handles[:, 1], handles[:, 2], color="k", marker="s", label="valve handles")
    n0 = world.config.panel_pos_ned[0]
    e = np.array([-0.5, 0.5, 0.5, -0.5, -0.5])
    dd = world.config.panel_pos_ned[2] + np.array([-0.3, -0.3, 0.3, 0.3, -0.3])
    ax.plot(np.full(5, n0), e, dd, color="0.5", label="panel face")
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("depth [m]")
    ax.invert_zaxis()
    ax.set_title(f"Vehicle (origin) and end-effector tip, test world {w}, target valve {int(test_valves[w]) + 1}",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    save_figure(fig, out / "trajectory_3d.png", dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for label, tr, style in ((f"{best} best", traj, "-"), ("nominal", nominal, ":")):
        axes[0].plot(tr["time"], np.linalg.norm(tr["ft"][:, :3], axis=1), style, label=label)
        axes[1].plot(tr["time"], tr["contact_force"], style, label=label)
        axes[2].plot(tr["time"], tr["gap"], style, label=label)
    axes[0].axhline(config.force_limit_n, color="k", lw=0.7, ls="--", label="limit 30 N")
    axes[1].axhline(config.contact_threshold_n, color="k", lw=0.7, ls="--", label="contact threshold 1 N")
    axes[2].axhline(0.0, color="k", lw=0.7)
    axes[0].set_ylabel("|F/T force| [N]")
    axes[1].set_ylabel("handle contact\nnormal force [N]")
    axes[2].set_ylabel("end-effector to\nhandle gap [m]")
    axes[2].set_xlabel("time [s]")
    for a in axes:
        a.legend(fontsize=7)
    axes[0].set_title("Forces and gap of the best and the nominal policy (same test world)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "forces.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(cli(main))
