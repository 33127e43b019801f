"""Reaching a valve handle with the I-AUV's end-effector in the MJX world (vehicle and arm together,
the 8 DoF of Carrera et al., OCEANS 2014) under an ocean current and with one thruster at reduced
health: the feedback policy of :mod:`vjax.sim.reach` searched by CMA-ES and OpenAI-ES (evosax), as
the population policy search of Kormushev et al., "Robot Learning for Persistent Autonomy" §4.

**One program.** Every MJX episode of the run goes through one compiled program of N paired episodes
(:func:`vjax.sim.reach.paired_episodes`: policy i in world i, recorded): N = methods x repeats x
population x training worlds, so one generation of every search (both methods, every repeat) is one
call, one vmapped batch of N MJX episodes (``parallel_worlds`` = N). The searches' ask / tell steps
(evosax, vmapped over repeats) are small jitted programs run between the calls; the evaluation of the
final policies and the nominal one reuses the same compiled program (the pairing of policies and
worlds is data, not shape), so the MJX episode is traced and compiled once per run (and loaded from
JAX's persistent compilation cache on a rerun). The boundary treatment is vjax.optim's: candidates
clipped into the box [-1, 1], the strategy told the clipped point's cost plus 1e3 times the squared
distance clipped away (:mod:`vjax.optim.evosax_backed`).

**Success** (per episode): the end-effector touches the target valve's handle (contact normal force
>= 1 N, the PANDORA reproducer's contact jump) with the low-passed F/T force (first-order filter, time
constant 0.2 s) below 30 N throughout (F_max of the chapter's eq. 3; why filtered: the raw reading of
the rigid MuJoCo contact jumps to 100-190 N within one or two 10 ms steps at impact, a height set by the
contact solver, not by a real gripper, while a push held longer than the filter's time constant is read
in full; :mod:`vjax.sim.reach` says more), the hull never past the panel plane. The raw peak is
reported beside it.

**The final policy** is the lowest training cost over every method and repeat (chosen on training
cost, never on the test); ``success_rate`` is its success over the evaluation episodes: ``--eval-calls``
calls, each with its own seed, of unseen worlds (all 4 valves, random start poses, detection errors and
a random current: the nominal speed times U(0.5, 1.5) in a uniformly random horizontal direction),
with a Wilson 95 % interval. Every repeat's best policy and the nominal one (theta = 0) see the same
worlds.

Writes, under ``--out``: ``summary.json`` (``success_rate`` with ``success_rate_interval95``,
``population``, ``parallel_worlds``, ``wall_s``, ``learning_curve``, per method and for the nominal
policy the success, contact rate, low-passed and raw F/T peaks, timings, load), ``trajectory_3d.png``,
``learning_curves.png``, ``forces.png``, ``table.csv`` (the table against the 2014 paper's 80 %, also
printed). The search is stored under ``--out``/parts (resumed by a rerun with the same settings;
``--fresh`` recomputes).

    python -m experiments.mjx_valve_reach --quick      # CPU smoke run, under 3 minutes on an idle 2-core CPU
    python -m experiments.mjx_valve_reach              # population 4096 per method (GPU)
"""

from __future__ import annotations

import os
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from evosax.algorithms import CMA_ES, Open_ES

from experiments.common import (Parts, Progress, base_parser, bounded, cli, compiler_options, format_table,
                                parse_args, positive_float, positive_int, success_rate)
from vjax.auv.params import THRUSTER_NAMES
from vjax.io import save_figure, write_csv, write_json
from vjax.sim import World, WorldConfig, make_params_batch
from vjax.sim import reach

METHODS = ("CMA-ES", "OpenES")
PAPER_SUCCESS = 0.80  # Carrera et al. 2014 §IV-C: "In the 80% of the reproductions the valve has been turned"
QUICK_TIME = ("population 8 per method, 2 repeats, 5 generations, 4 s episodes from 1.75 m, one program of 32 MJX "
              "episodes; mostly compiling it once (see summary.json's compile_s and wall_s)")
TIMESTEP = 0.01  # [s] MuJoCo step (contacts: MuJoCo's default solref time constant 0.02 s = 2 steps)
SUBSTEPS = 5  # MuJoCo steps per control step: the policy runs at 20 Hz
BOUNDARY_PENALTY = 1e3  # vjax.optim.evosax_backed's boundary_penalty default
CMA_STD = 0.3  # CMA-ES sigma_0 in the box [-1, 1]
OPENES_STD = (0.3, 0.03)  # OpenES perturbation spread, initial and final (geometric decay, as vjax.optim.OpenES)
OPENES_LEARNING_RATE = 0.1  # Adam on the mean (experiments/mjx_fault_recovery.py's setting)


# ------------------------------------------------------------------------------------ statistics
# ------------------------------------------------------------------------------------ strategies
class Search:
    """One method's ``repeats`` searches, vmapped over repeats: evosax's ask / tell as jitted programs,
    with vjax.optim's settings (CMA-ES: sigma_0, a tiny std_min; OpenES: antithetic sampling, Adam, the
    spread decaying geometrically over ``generations``) and boundary treatment (class docstring of the
    module). Host side: the best point and value of every repeat and the learning curve."""

    def __init__(self, name: str, population: int, repeats: int, dim: int, generations: int, key, options):
        self.name, self.population, self.repeats = name, population, repeats
        x0 = jnp.zeros(dim, jnp.float32)
        if name == "CMA-ES":
            es = CMA_ES(population_size=population, solution=x0)
            params = es.default_params.replace(std_init=jnp.asarray(CMA_STD, jnp.float32),
                                               std_min=jnp.finfo(jnp.float32).tiny)
        elif name == "OpenES":
            initial, final = OPENES_STD

            def schedule(generation):
                return initial * (final / initial) ** (generation / generations)

            es = Open_ES(population_size=population, solution=x0, optimizer=optax.adam(OPENES_LEARNING_RATE),
                         std_schedule=schedule)
            params = es.default_params
        else:
            raise ValueError(f"method: expected one of {METHODS}, got {name!r}")
        keys = jax.random.split(key, repeats)
        starts = jnp.zeros((repeats, dim), jnp.float32)  # the nominal policy (theta = 0)
        extra = {"compiler_options": options} if options else {}
        with jax.default_matmul_precision("highest"):
            init = jax.jit(jax.vmap(lambda k, x: es.init(k, x, params))).lower(keys, starts).compile(**extra)
            self.state = init(keys, starts)
            self._ask = jax.jit(jax.vmap(lambda k, s: es.ask(k, s, params))).lower(keys, self.state).compile(**extra)
            population_shape = jax.ShapeDtypeStruct((repeats, population, dim), jnp.float32)
            fitness_shape = jax.ShapeDtypeStruct((repeats, population), jnp.float32)
            self._tell = jax.jit(jax.vmap(lambda k, x, f, s: es.tell(k, x, f, s, params)[0])).lower(
                keys, population_shape, fitness_shape, self.state).compile(**extra)
        self.key = key
        self.best_x = np.zeros((repeats, dim), np.float32)
        self.best_value = np.full(repeats, np.inf)
        self.curve = {"best": [], "mean": [], "success": []}
        self.evaluations = 0
        self.non_finite = 0

    def ask(self):
        self.key, k = jax.random.split(self.key)
        self._candidates, self.state = self._ask(jax.random.split(k, self.repeats), self.state)
        self._candidates = np.asarray(self._candidates)
        self._feasible = np.clip(self._candidates, *reach.BOUNDS).astype(np.float32)
        return self._feasible  # (R, P, D)

    def tell(self, cost, success):
        """``cost (R, P)`` of the last ``ask``'s clipped points (mean over training worlds), ``success (R, P)``
        the fraction of their training episodes that succeeded."""
        cost = np.asarray(cost, np.float64)
        self.non_finite += int((~np.isfinite(cost)).sum())
        safe = np.where(np.isnan(cost), np.inf, cost)
        penalised = safe + BOUNDARY_PENALTY * np.sum((self._candidates - self._feasible) ** 2, axis=-1)
        self.key, k = jax.random.split(self.key)
        with jax.default_matmul_precision("highest"):
            self.state = self._tell(jax.random.split(k, self.repeats), jnp.asarray(self._candidates),
                                    jnp.asarray(penalised, jnp.float32), self.state)
        i = np.argmin(safe, axis=1)
        rows = np.arange(self.repeats)
        better = safe[rows, i] < self.best_value
        self.best_x[better] = self._feasible[rows, i][better]
        self.best_value[better] = safe[rows, i][better]
        self.evaluations += self.population
        self.curve["best"].append(self.best_value.tolist())
        self.curve["mean"].append(np.where(np.isfinite(safe), safe, np.nan).mean(axis=1).tolist())
        self.curve["success"].append(np.asarray(success, float).mean(axis=1).tolist())

    def finite_state(self) -> bool:
        parts = [getattr(self.state, n) for n in ("mean", "std") if hasattr(self.state, n)]
        return bool(all(np.all(np.isfinite(np.asarray(p))) for p in parts))


# ------------------------------------------------------------------------------------ worlds
def world_batch(world, n, current, health):
    return make_params_batch(world, n, current_ned=jnp.asarray(current, jnp.float32),
                             health=jnp.asarray(health, jnp.float32))


def tile(tree, times: int):
    """Every leaf's leading axis repeated ``times`` times as a whole (``[a, b] -> [a, b, a, b]``)."""
    return jax.tree.map(lambda x: jnp.tile(x, (times,) + (1,) * (x.ndim - 1)), tree)


def random_currents(key, n: int, nominal) -> np.ndarray:
    """``(n, 3)`` currents [m/s]: the nominal's speed times U(0.5, 1.5), in a uniformly random horizontal
    direction (the vertical component kept)."""
    nominal = np.asarray(nominal, float)
    speed = float(np.hypot(nominal[0], nominal[1]))
    k1, k2 = jax.random.split(key)
    heading = np.asarray(jax.random.uniform(k1, (n,), minval=-np.pi, maxval=np.pi))
    scale = np.asarray(jax.random.uniform(k2, (n,), minval=0.5, maxval=1.5))
    return np.stack([speed * scale * np.cos(heading), speed * scale * np.sin(heading), np.full(n, nominal[2])], 1)


def fetch(result, fields):
    return {f: np.asarray(getattr(result, f)) for f in fields}


SCALARS = ("final_tip_distance_m", "final_gap_m", "min_gap_m", "contact", "contact_time_s", "max_contact_force_n",
           "max_ft_force_n", "max_ft_filtered_n", "panel_contact", "min_clearance_m", "finite", "success", "cost")


def describe(episodes: dict) -> dict:
    """Statistics of a set of test episodes (arrays of any shape, flattened)."""
    e = {k: np.asarray(v).ravel() for k, v in episodes.items()}
    finite = e["finite"].astype(bool)

    def median(name):
        values = e[name][finite].astype(float)
        return float(np.median(values)) if values.size else None

    contact = e["contact"].astype(bool)
    return {**success_rate(e["success"]),
            "contact_rate": float(contact.mean()),
            "force_limited_rate": None,  # filled by the caller (needs the limit)
            "ft_filtered_peak_median_n": median("max_ft_filtered_n"),
            "ft_filtered_peak_max_n": float(e["max_ft_filtered_n"][finite].max()) if finite.any() else None,
            "ft_raw_peak_median_n": median("max_ft_force_n"),
            "ft_raw_peak_max_n": float(e["max_ft_force_n"][finite].max()) if finite.any() else None,
            "contact_force_peak_median_n": median("max_contact_force_n"),
            "final_tip_distance_median_m": median("final_tip_distance_m"),
            "contact_time_median_s": float(np.median(e["contact_time_s"][contact])) if contact.any() else None,
            "min_clearance_median_m": median("min_clearance_m"),
            "test_cost_median": median("cost"),
            "diverged_episodes": int((~finite).sum())}


def loadavg():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


# ------------------------------------------------------------------------------------ main
def main(argv=None):
    parser = base_parser(__doc__, "results/mjx_valve_reach", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--population", type=bounded(int, 4), default=None,
                        help="population of each method, even (OpenES: antithetic pairs) (default 4096, quick 8)")
    parser.add_argument("--generations", type=positive_int, default=None, help="generations (default 20, quick 5)")
    parser.add_argument("--repeats", type=positive_int, default=None,
                        help="repeats (seeds) per method, all in the same batch (default 4, quick 2)")
    parser.add_argument("--train-worlds", type=positive_int, default=None,
                        help="worlds every policy is scored in during the search (1: valve 3, top middle, where the "
                             "2014 demonstrations were made; more: all 4 valves cycled) (default 1)")
    parser.add_argument("--eval-calls", type=positive_int, default=None,
                        help="evaluation calls of the one program, each a new seed of unseen worlds shared by all "
                             "tested policies (default 2, quick 4)")
    parser.add_argument("--horizon", type=positive_float, default=None,
                        help="episode length [s] (a multiple of 0.05; default 8, quick 4)")
    parser.add_argument("--start-north", type=float, default=None,
                        help="start position north [m] of the panel's 2 m (default 0: 2.0 m from the panel; quick "
                             "0.25: 1.75 m, the 2014 paper's inspection distance range 1.75-2.0 m)")
    parser.add_argument("--current", type=float, nargs=3, default=(-0.05, 0.10, 0.0), metavar=("N", "E", "D"),
                        help="ocean current of the training world, NED [m/s] (test worlds: its speed x U(0.5, 1.5), "
                             "random horizontal direction)")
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
    total_start = time.perf_counter()
    load_start = loadavg()
    quick = args.quick
    population = args.population or (8 if quick else 4096)
    if population % 2:
        parser.error(f"--population: expected an even number (OpenES samples antithetic pairs), got {population}")
    generations = args.generations or (5 if quick else 20)
    repeats = args.repeats or (2 if quick else 4)
    train_worlds = args.train_worlds or 1
    eval_calls = args.eval_calls or (4 if quick else 2)
    horizon = args.horizon or (4.0 if quick else 8.0)
    start_north = args.start_north if args.start_north is not None else (0.25 if quick else 0.0)
    methods = [m for m in METHODS if not args.methods or m in args.methods]
    parts = Parts(args, __file__, progress)
    options = compiler_options(quick)  # XLA level 0 for the small evosax programs only: the MJX episode runs
    # ~600x slower at level 0 on a CPU (0.13 s -> 84 s for 8 episodes of 0.5 s), so it keeps XLA's defaults

    world = World(config=WorldConfig(arm="actuated", panel=True, timestep=TIMESTEP), substeps=SUBSTEPS)
    config = reach.ReachConfig(horizon_s=horizon)
    steps = reach.num_control_steps(world, config)  # a horizon that is not a whole number of control periods fails
    health = np.ones(5)
    health[args.faulty_thruster] = args.health
    current = np.asarray(args.current, float)
    dim = reach.NUM_PARAMETERS
    valves_train = (2,) if train_worlds == 1 else tuple(range(world.n_valves))
    root = jax.random.PRNGKey(args.seed)
    train_key, eval_key, search_key = jax.random.split(root, 3)

    def scenarios(k, n, valves):
        s = reach.make_scenarios(world, k, n, valves=valves, start_noise_m=args.start_noise, yaw_noise_rad=0.05,
                                 detection_noise_m=args.detection_noise)
        return s.replace(start_eta=s.start_eta.at[:, 0].add(start_north))

    # The one program: N paired, recorded episodes.
    per_method = repeats * population * train_worlds
    n_program = len(methods) * per_method
    train_scen = scenarios(train_key, train_worlds, valves_train)
    train_params = world_batch(world, train_worlds, current, health)
    flat_train_params = tile(train_params, len(methods) * repeats * population)
    flat_train_scen = tile(train_scen, len(methods) * repeats * population)
    progress(f"MJX world: {world.mj_model.nv} dofs, dt {TIMESTEP} s x {SUBSTEPS}; {horizon:g} s episodes "
             f"({steps} control steps); {', '.join(methods)}, population {population} x {repeats} repeats x "
             f"{train_worlds} worlds = {n_program} parallel MJX episodes per generation; "
             f"{THRUSTER_NAMES[args.faulty_thruster]} at health {args.health:g}, current {current.tolist()} m/s; "
             f"load {load_start}")
    start = time.perf_counter()
    thetas_spec = jnp.zeros((n_program, dim), jnp.float32)
    program = jax.jit(lambda th, p, s: reach.paired_episodes(world, th, p, s, config, record=True))
    lowered = program.lower(thetas_spec, flat_train_params, flat_train_scen)
    trace_s = time.perf_counter() - start
    compiled = lowered.compile()
    compile_s = time.perf_counter() - start
    progress(f"compiled the episode program once ({trace_s:.1f} s tracing and lowering, {compile_s:.1f} s in all)")
    calls = []

    def run(thetas, params, scen):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(jnp.asarray(thetas, jnp.float32), params, scen))
        calls.append(time.perf_counter() - t)
        return out

    # ---- the searches, in lock step: one call per generation
    def run_search():
        t0 = time.perf_counter()
        searches = {m: Search(m, population, repeats, dim, generations, jax.random.fold_in(search_key, i), options)
                    for i, m in enumerate(methods)}
        strategy_compile_s = time.perf_counter() - t0
        progress(f"compiled the {', '.join(methods)} ask/tell programs in {strategy_compile_s:.1f} s")
        generation_s = []
        for g in range(generations):
            t = time.perf_counter()
            candidates = [searches[m].ask() for m in methods]  # (R, P, D) each
            flat = np.concatenate([np.repeat(c.reshape(-1, dim), train_worlds, axis=0) for c in candidates])
            result = run(flat, flat_train_params, flat_train_scen)
            cost = np.asarray(result.cost).reshape(len(methods), repeats, population, train_worlds)
            success = np.asarray(result.success).reshape(cost.shape)
            for i, m in enumerate(methods):
                searches[m].tell(cost[i].mean(-1), success[i].mean(-1))
            generation_s.append(time.perf_counter() - t)
            progress(f"generation {g + 1}/{generations} ({generation_s[-1]:.1f} s): best cost "
                     + ", ".join(f"{m} {np.median(searches[m].best_value):.4f}" for m in methods)
                     + "; training success " + ", ".join(f"{m} {np.mean(searches[m].curve['success'][-1]):.2f}"
                                                         for m in methods))
        return {"strategy_compile_s": strategy_compile_s, "generation_s": generation_s,
                "methods": {m: {"best_x": s.best_x.tolist(), "best_value": s.best_value.tolist(),
                                "curve": s.curve, "evaluations": s.evaluations, "non_finite": s.non_finite,
                                "finite_state": s.finite_state()} for m, s in searches.items()}}

    searched = parts.get("search", run_search, methods=methods, population=population, generations=generations,
                         repeats=repeats, train_worlds=train_worlds, horizon=horizon, config=repr(config),
                         settings=[CMA_STD, OPENES_STD, OPENES_LEARNING_RATE, BOUNDARY_PENALTY],
                         device=jax.devices()[0].device_kind)
    search_wall_s = float(sum(searched["generation_s"]))

    # ---- evaluation: nominal + every repeat's best, same unseen worlds, the same program
    best = {m: np.asarray(searched["methods"][m]["best_x"], np.float32) for m in methods}
    policies = np.concatenate([np.zeros((1, dim), np.float32)] + [best[m] for m in methods])  # (K, D)
    k = policies.shape[0]
    if k > n_program:
        raise ValueError(f"the program's {n_program} episodes cannot hold {k} test policies")
    worlds_per_call = n_program // k
    t_eval = time.perf_counter()
    tested, calm = [], None
    test_valves = []
    for c in range(eval_calls):
        kc = jax.random.fold_in(eval_key, c)
        k1, k2 = jax.random.split(kc)
        scen = scenarios(k1, worlds_per_call, tuple(range(world.n_valves)))
        currents = random_currents(k2, worlds_per_call, current)
        params = world_batch(world, worlds_per_call, currents, health)
        pad = n_program - k * worlds_per_call
        thetas = np.concatenate([np.repeat(policies, worlds_per_call, axis=0), np.repeat(policies[:1], pad, axis=0)])
        p_all = jax.tree.map(lambda x: jnp.concatenate([x, x[:pad]]) if pad else x, tile(params, k))
        s_all = jax.tree.map(lambda x: jnp.concatenate([x, x[:pad]]) if pad else x, tile(scen, k))
        # row j * W + w: policy j (np.repeat) in world w (tile); the padding repeats the first rows
        result = jax.device_get(run(thetas, p_all, s_all))
        keep = jax.tree.map(lambda a: np.asarray(a)[:k * worlds_per_call].reshape(k, worlds_per_call, *np.shape(a)[1:]),
                            result)
        tested.append(keep)
        test_valves.append(np.asarray(scen.valve))
        if c == 0:  # the same policies and starts in still water with healthy thrusters
            calm_params = world_batch(world, worlds_per_call, np.zeros((worlds_per_call, 3)), np.ones(5))
            p_calm = jax.tree.map(lambda x: jnp.concatenate([x, x[:pad]]) if pad else x, tile(calm_params, k))
            calm_result = jax.device_get(run(thetas, p_calm, s_all))
            calm = jax.tree.map(lambda a: np.asarray(a)[:k * worlds_per_call].reshape(k, worlds_per_call,
                                                                                       *np.shape(a)[1:]), calm_result)
    eval_wall_s = time.perf_counter() - t_eval
    progress(f"evaluated {k} policies in {eval_calls} x {worlds_per_call} unseen worlds (+ calm) in {eval_wall_s:.1f} s")

    # scalars (K, C * W) and trajectories of the first call
    scal = {f: np.concatenate([np.asarray(getattr(t, f)) for t in tested], axis=1) for f in SCALARS}
    calm_scal = {f: np.asarray(getattr(calm, f)) for f in SCALARS}

    def rows_of(index):
        return {f: v[index] for f, v in scal.items()}

    limit = config.force_limit_n
    summary = {
        "task": {"success": (f"end-effector-handle contact normal force >= {config.contact_threshold_n:g} N, the F/T force "
                             f"low-passed (first order, tau {config.ft_filter_tau_s:g} s) below {limit:g} N over the "
                             "whole episode, hull never past the panel plane"),
                 "force_measure": {"filter": "first-order low-pass of each F/T force channel at every MuJoCo step, "
                                             "its magnitude's peak over the episode", "tau_s": config.ft_filter_tau_s,
                                   "limit_n": limit,
                                   "limit_source": "F_max = 30 N of Kormushev et al., Robot Learning for Persistent "
                                                   "Autonomy, eq. 3 (the RFDM's F/T normalisation); 30 N is also the "
                                                   "surge push of the PANDORA reproducer after contact",
                                   "raw_peak": "reported beside it (max_ft_force_n): the rigid contact's impact spike"},
                 "horizon_s": horizon, "control_dt_s": world.dt, "timestep_s": TIMESTEP,
                 "start_distance_to_panel_m": float(world.config.panel_pos_ned[0] - start_north),
                 "current_ned_m_s": current.tolist(), "test_current": "nominal speed x U(0.5, 1.5), random heading",
                 "health": health.tolist(), "faulty_thruster": THRUSTER_NAMES[args.faulty_thruster],
                 "detection_noise_m": args.detection_noise, "start_noise_m": args.start_noise,
                 "train_worlds": train_worlds, "train_valves": list(valves_train),
                 "test_worlds_per_policy": eval_calls * worlds_per_call, "eval_calls": eval_calls,
                 "policy_parameters": list(reach.PARAMETER_NAMES)},
        "methods_run": methods, "population": population, "generations": generations, "repeats": repeats,
        "parallel_worlds": n_program, "episodes_per_generation": n_program,
        "device": jax.devices()[0].device_kind, "quick": bool(quick), "methods": {},
    }
    nominal = describe(rows_of(0))
    nominal["success_rate_calm_healthy"] = float(calm_scal["success"][0].mean())
    nominal["force_limited_rate"] = float((scal["max_ft_filtered_n"][0] < limit).mean())
    summary["nominal_policy"] = nominal
    curves = {}
    for i, m in enumerate(methods):
        rows = slice(1 + i * repeats, 1 + (i + 1) * repeats)
        record = describe(rows_of(rows))
        record["force_limited_rate"] = float((scal["max_ft_filtered_n"][rows] < limit).mean())
        record["success_rate_per_repeat"] = scal["success"][rows].mean(axis=1).tolist()
        record["success_rate_per_call"] = [float(np.asarray(t.success)[rows].mean()) for t in tested]
        record["success_rate_calm_healthy"] = float(calm_scal["success"][rows].mean())
        s = searched["methods"][m]
        record.update(train_cost_median=float(np.median(s["best_value"])), train_cost=s["best_value"],
                      evaluations_per_repeat=s["evaluations"], non_finite_costs=s["non_finite"],
                      strategy_finite=s["finite_state"])
        summary["methods"][m] = record
        best_curve = np.asarray(s["curve"]["best"], float)  # (G, R)
        curves[m] = {"episodes_per_repeat": [(g + 1) * population * train_worlds for g in range(generations)],
                     "best_cost_median": np.median(best_curve, axis=1).tolist(),
                     "best_cost_min": best_curve.min(axis=1).tolist(), "best_cost_max": best_curve.max(axis=1).tolist(),
                     "population_cost_mean_median": np.nanmedian(np.asarray(s["curve"]["mean"], float), axis=1).tolist(),
                     "population_training_success": np.mean(np.asarray(s["curve"]["success"], float), axis=1).tolist()}
        progress(f"{m}: test success {record['success_rate']:.2f} (n {record['n']}), contact {record['contact_rate']:.2f}, "
                 f"low-passed F/T peak median {fmt(record['ft_filtered_peak_median_n'], '{:.1f}')} N "
                 f"(raw {fmt(record['ft_raw_peak_median_n'], '{:.1f}')} N)")
    summary["learning_curve"] = curves
    # the final policy: the lowest training cost over every method and repeat
    choice = min(((searched["methods"][m]["best_value"][r], i, r) for i, m in enumerate(methods) for r in range(repeats)))
    _, fi, fr = choice
    final_row = 1 + fi * repeats + fr
    final = describe(rows_of(final_row))
    final["force_limited_rate"] = float((scal["max_ft_filtered_n"][final_row] < limit).mean())
    final["success_rate_per_call"] = [float(np.asarray(t.success)[final_row].mean()) for t in tested]
    final["success_rate_calm_healthy"] = float(calm_scal["success"][final_row].mean())
    summary["final_policy"] = {"method": methods[fi], "repeat": int(fr), "train_cost": float(choice[0]),
                               "theta": policies[final_row].tolist(),
                               "decoded": {n: np.asarray(v).tolist() for n, v in
                                           reach.decode(jnp.asarray(policies[final_row]), config).items()},
                               **final}
    summary["success_rate"] = final["success_rate"]
    summary["success_rate_interval95"] = final["interval"]
    summary["success_rate_episodes"] = final["n"]
    summary["ft_raw_peak_median_n"] = final["ft_raw_peak_median_n"]
    summary["ft_filtered_peak_median_n"] = final["ft_filtered_peak_median_n"]
    summary["compile_s"] = compile_s
    summary["trace_s"] = trace_s
    summary["strategy_compile_s"] = searched["strategy_compile_s"]
    summary["search_wall_s"] = search_wall_s
    summary["generation_wall_s_median"] = float(np.median(searched["generation_s"]))
    summary["eval_wall_s"] = eval_wall_s
    summary["program_call_s_median"] = float(np.median(calls)) if calls else None
    summary["world_steps_per_s"] = (n_program * steps * SUBSTEPS / summary["program_call_s_median"]
                                    if calls else None)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    summary["process_cpu_s"] = usage.ru_utime + usage.ru_stime  # this process's CPU time (load-independent)
    summary["load_average"] = {"start": load_start, "end": loadavg(), "cores": os.cpu_count()}
    figures = plot(args.out, world, config, tested[0], test_valves[0], methods, repeats, curves, summary, final_row)
    summary["figures"] = figures
    text, header, rows = table(summary, methods)
    write_csv(args.out / "table.csv", header, rows)
    summary["wall_s"] = time.perf_counter() - total_start
    write_json(args.out / "summary.json", summary)
    print(text, flush=True)
    print(f"wall {summary['wall_s']:.1f} s (compile {compile_s:.1f} s, search {search_wall_s:.1f} s, evaluation "
          f"{eval_wall_s:.1f} s), process CPU {summary['process_cpu_s']:.0f} s, load average {load_start} -> "
          f"{summary['load_average']['end']} on {os.cpu_count()} cores", flush=True)
    return summary


def fmt(value, pattern="{:.3f}") -> str:
    return "-" if value is None else pattern.format(value)


def table(summary, methods):
    """(text, header, rows): the table against the 2014 paper."""
    t = summary["task"]

    def ci(r):
        lo, hi = r["interval"]
        return f"{r['success_rate']:.2f} [{lo:.2f}, {hi:.2f}]"

    header = ["policy", "success [95% CI]", "n", "calm", "contact", "F/T low-passed peak N", "F/T raw peak N",
              "final dist m"]
    rows = [["2014 paper (tank, LbD/DMP, valve turned)", f"{PAPER_SUCCESS:.2f}", "-", "-", "-", "-", "-", "-"]]

    def row(name, r):
        return [name, ci(r), r["n"], f"{r.get('success_rate_calm_healthy', float('nan')):.2f}",
                f"{r['contact_rate']:.2f}", fmt(r["ft_filtered_peak_median_n"], "{:.1f}"),
                fmt(r["ft_raw_peak_median_n"], "{:.1f}"), fmt(r["final_tip_distance_median_m"])]

    rows.append(row("nominal policy (theta = 0)", summary["nominal_policy"]))
    for m in methods:
        rows.append(row(f"{m}, best of each repeat", summary["methods"][m]))
    f = summary["final_policy"]
    rows.append(row(f"final policy ({f['method']}, repeat {f['repeat']})", f))
    head = (f"Valve reaching in the MJX world: {t['faulty_thruster']} at health "
            f"{t['health'][THRUSTER_NAMES.index(t['faulty_thruster'])]:g}, current {t['current_ned_m_s']} m/s (tests: "
            f"random heading, speed x U(0.5, 1.5)), detection error sd {t['detection_noise_m']} m, "
            f"{t['test_worlds_per_policy']} unseen test worlds per policy, population {summary['population']}, "
            f"{summary['parallel_worlds']} parallel worlds per generation")
    notes = (f"\nsuccess: contact on the target handle (>= 1 N) with the low-passed F/T force (tau "
             f"{t['force_measure']['tau_s']:g} s) < {t['force_measure']['limit_n']:g} N throughout and the hull clear of "
             "the panel (medians of the peaks shown); calm: the same policies in still water with healthy thrusters.\n"
             "The paper's 80 % is a different measure in different conditions: real tank, no imposed current or thruster "
             "fault, a skill learned from 3 teleoperated demonstrations, success = the valve turned (grasp + turn), "
             "failures mostly from visual detection error; here success is the reach-and-touch phase only, in "
             "simulation, with the handle's detection error drawn from a Gaussian, under a current and a weak thruster.")
    return head + "\n" + format_table(header, rows) + notes, header, rows


def handle_positions_ned(world) -> np.ndarray:
    """``(n_valves, 3)`` handle centres in NED [m] (MuJoCo C kinematics of the world's model)."""
    import mujoco

    from vjax.sim import frames

    data = mujoco.MjData(world.mj_model)
    mujoco.mj_kinematics(world.mj_model, data)
    return np.array([frames.FLIP @ data.geom(f"handle{i + 1}").xpos for i in range(world.n_valves)])


def plot(out, world, config, tested, test_valves, methods, repeats, curves, summary, final_row) -> list:
    """The three figures; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"CMA-ES": "tab:purple", "OpenES": "tab:orange"}
    # Learning curves.
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for m in methods:
        c = curves[m]
        x = c["episodes_per_repeat"]
        axes[0].plot(x, c["best_cost_median"], "o-", color=colors[m], label=f"{m}: best so far (median of {repeats})")
        axes[0].fill_between(x, c["best_cost_min"], c["best_cost_max"], color=colors[m], alpha=0.2)
        axes[0].plot(x, c["population_cost_mean_median"], ":", color=colors[m], label=f"{m}: population mean")
        axes[1].plot(x, c["population_training_success"], "o-", color=colors[m], label=m)
    axes[0].set_xlabel("episodes evaluated per repeat")
    axes[0].set_ylabel("training cost (gap [m] + penalties)")
    axes[0].set_yscale("log")
    axes[0].set_title("cost (range over repeats shaded)", fontsize=9)
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("episodes evaluated per repeat")
    axes[1].set_ylabel("fraction of the generation's\ntraining episodes that succeed")
    axes[1].set_ylim(-0.03, 1.03)
    axes[1].set_title("training success per generation", fontsize=9)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"Valve reaching in the MJX world: learning curves (population {summary['population']}, "
                 f"{summary['parallel_worlds']} episodes per generation)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "learning_curves.png", dpi=90)
    plt.close(fig)

    # 3-D: the final policy in the first evaluation call's worlds (up to 4), the nominal in the first.
    traj = tested.trajectory
    handles = handle_positions_ned(world)
    fig = plt.figure(figsize=(8.5, 7))
    ax = fig.add_subplot(projection="3d")
    shown = min(4, np.asarray(traj["eta"]).shape[1])
    for w in range(shown):
        eta = np.asarray(traj["eta"])[final_row, w]
        tip = np.asarray(traj["tip_ned"])[final_row, w]
        ok = bool(np.asarray(tested.success)[final_row, w])
        label = "final policy" if w == 0 else None
        ax.plot(eta[:, 0], eta[:, 1], eta[:, 2], "-", color="tab:orange", lw=1.2,
                label=f"vehicle origin, {label}" if label else None)
        ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], "-", color="tab:green" if ok else "tab:red", lw=1.2,
                label=f"end-effector tip, {label} (green: success, red: failure)" if label else None)
        ax.scatter(*eta[0, :3], color="tab:orange", marker="o", s=12)
    eta = np.asarray(traj["eta"])[0, 0]
    tip = np.asarray(traj["tip_ned"])[0, 0]
    ax.plot(eta[:, 0], eta[:, 1], eta[:, 2], ":", color="0.3", label="vehicle origin, nominal policy (world 1)")
    ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], "--", color="0.3", label="end-effector tip, nominal policy (world 1)")
    ax.scatter(handles[:, 0], handles[:, 1], handles[:, 2], color="k", marker="s", label="valve handles")
    n0 = world.config.panel_pos_ned[0]
    e = np.array([-0.5, 0.5, 0.5, -0.5, -0.5])
    dd = world.config.panel_pos_ned[2] + np.array([-0.3, -0.3, 0.3, 0.3, -0.3])
    ax.plot(np.full(5, n0), e, dd, color="0.5", label="panel face")
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("depth [m]")
    ax.invert_zaxis()
    ax.set_title(f"Final policy ({summary['final_policy']['method']}) in {shown} unseen test worlds (target valves "
                 f"{', '.join(str(int(v) + 1) for v in test_valves[:shown])}), current and weak thruster", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    save_figure(fig, out / "trajectory_3d.png", dpi=90)
    plt.close(fig)

    # Forces and gap of the final policy and the nominal in test world 1.
    limit = config.force_limit_n
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    time_s = np.asarray(traj["time"])[0, 0]
    for label, row, style in (("final policy", final_row, "-"), ("nominal", 0, ":")):
        axes[0].plot(time_s, np.asarray(traj["ft_peak"])[row, 0], style, color="0.6", lw=0.8,
                     label=f"raw |F/T force|, peak per control step, {label}")
        axes[0].plot(time_s, np.asarray(traj["ft_filtered"])[row, 0], style, color="tab:blue",
                     label=f"low-passed |F/T force| (tau {config.ft_filter_tau_s:g} s), {label}")
        axes[1].plot(time_s, np.asarray(traj["contact_force"])[row, 0], style, color="tab:red", label=label)
        axes[2].plot(time_s, np.asarray(traj["gap"])[row, 0], style, color="tab:green", label=label)
    axes[0].axhline(limit, color="k", lw=0.7, ls="--", label=f"limit {limit:g} N (on the low-passed force)")
    axes[1].axhline(config.contact_threshold_n, color="k", lw=0.7, ls="--",
                    label=f"contact threshold {config.contact_threshold_n:g} N")
    axes[2].axhline(0.0, color="k", lw=0.7)
    axes[0].set_ylabel("F/T force [N]")
    axes[0].set_yscale("symlog", linthresh=1.0)
    top = max(limit, float(np.max(np.asarray(traj["ft_peak"])[[final_row, 0], 0]))) * 1.5
    axes[0].set_ylim(0.0, top)
    axes[1].set_ylabel("handle contact\nnormal force [N]")
    axes[2].set_ylabel("end-effector to\nhandle gap [m]")
    axes[2].set_xlabel("time [s]")
    axes[0].legend(fontsize=6, loc="upper left", ncol=2)
    for a in axes[1:]:
        a.legend(fontsize=6.5)
    axes[0].set_title(f"Forces and gap, test world 1 (valve {int(test_valves[0]) + 1})", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "forces.png", dpi=90)
    plt.close(fig)
    return ["learning_curves.png", "trajectory_3d.png", "forces.png"]


if __name__ == "__main__":
    sys.exit(cli(main))
