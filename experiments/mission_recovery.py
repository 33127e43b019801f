"""The mission's learned fault-recovery policy, searched in the world itself: issue 12's ablation "one thruster
broken, with the learned recovery policy" (Kormushev et al., "Robot Learning for Persistent Autonomy" §4: direct
policy search over a parameterised state-feedback policy of the working thrusters).

The right surge thruster (1) is dead in every trial. The policy is the linear state feedback of
:mod:`vjax.mission.recovery` (``MissionConfig.recovery`` 1) in the family :func:`vjax.mission.recovery.
structured_weights`: ``theta (11,)``, 7 log-scales of the tip-point controller's terms (the tip point's PD free-
floating, the hybrid push, the yaw PD about the held tip) and 4 heading terms (the heading error and the valve's
bearing into the surge / sway forces); ``theta = 0`` is tip-point control. CMA-ES (evosax, ask / tell, one
generation per step) searches ``theta`` on the complete MJX missions (:func:`vjax.mission.mission.missions`, the
main conditions of ``experiments/valve_mission.py``): every candidate runs the same ``--trials`` training trials
(common random numbers, drawn from ``seed + 1000``, so disjoint from valve_mission's trials of seed 0), its cost the
mean of ``1 - success + 0.25 (1 - success)(1 - exp(-closest / 0.1 m))`` (a failure that came closer to the
handle costs less). The chapter's own method, CMA-ES in the on-board model (:func:`vjax.mission.recovery.train`,
the pure-JAX Fossen vehicle with a simple contact), runs from the same start for comparison.

Every policy is then evaluated on ``--eval-trials`` trials of ``--seed`` (valve_mission's trials and conditions,
the thruster broken): no recovery, the health-aware re-allocation, tip-point control, the in-world learned policy
and the on-board learned policy, in one compiled program (the recovery switch and the gains are traced).

Writes, under ``--out``: ``summary.json`` (``evaluation``: per policy ``success_rate`` with its 95 % interval and
``failure_causes``; ``search``: the best ``theta``, its training cost and success, the cost per generation; the
on-board search's cost), ``learning_curve.png``, ``policy.npz`` (the in-world policy's ``weights``, ``theta`` and
settings) and a table on stdout. ``--install`` also stores the policy as ``vjax/mission/recovery_policy.npz``
(what ``MissionConfig.recovery`` 1 loads by default). Each generation and the evaluation are resumable parts.

    python -m experiments.mission_recovery --quick        # CPU smoke run (2 candidates x 2 trials, 1 generation)
    python -m experiments.mission_recovery --install      # 8 candidates x 12 trials x 8 generations (~35 min CPU)
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments import valve_mission as V
from experiments.common import (Parts, Progress, base_parser, bounded, cli, format_table, parse_args,
                                positive_float, positive_int, success_rate)
from experiments.mission_figures import pyplot
from vjax.auv.params import cola2_params
from vjax.io import save_figure, write_json
from vjax.mission import mission as M
from vjax.mission import recovery as R

TRAIN_SEED_OFFSET = 1000  # the training trials' seed is --seed + this (disjoint from the evaluation's)
CLOSE_M = 0.1  # [m] the closest-approach scale of the cost
CLOSE_WEIGHT = 0.25
POLICIES = ("none", "re-allocation", "tip-point", "learned (in world)", "learned (on-board model)")
QUICK_TIME = ("2 candidates x 2 training trials, 1 generation, 2 evaluation trials: 2 min 27 s measured on the "
              "2-core CPU beside two other runs (two mission compilations)")


def trial_cost(success, closest_m):
    """``(N,)`` the search's cost of each mission: 0 for a success, else ``1 + CLOSE_WEIGHT (1 - exp(-closest /
    CLOSE_M))`` (in [1, 1.25]: a failure that came closer to the handle costs less; a NaN / inf distance counts
    as the farthest). ValueError for empty or mismatched ``(N,)`` inputs or a negative distance."""
    success = np.asarray(success)
    closest = np.asarray(closest_m, float)
    if success.ndim != 1 or success.size == 0 or closest.shape != success.shape:
        raise ValueError(f"trial_cost: expected success and closest_m of one shape (N,), N >= 1; got "
                         f"{success.shape} and {closest.shape}")
    if success.dtype != bool:
        raise ValueError(f"trial_cost: success must be booleans, got dtype {success.dtype}")
    if np.any(closest < 0):
        raise ValueError(f"trial_cost: closest_m must be >= 0 [m], got min {np.nanmin(closest)}")
    near = 1.0 - np.exp(-np.nan_to_num(closest, nan=np.inf) / CLOSE_M)  # NaN / inf: the farthest (near 1)
    return np.where(success, 0.0, 1.0 + CLOSE_WEIGHT * near)


def plot_learning_curve(path, history: list, trials: int) -> None:
    """The search's cost per generation (best candidate, population mean) as a PNG at ``path``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    gens = [h["generation"] + 1 for h in history]
    ax.plot(gens, [h["best"] for h in history], "o-", label="best candidate")
    ax.plot(gens, [h["mean"] for h in history], "s--", label="population mean")
    ax.set_xlabel("CMA-ES generation")
    ax.set_ylabel(f"mean mission cost ({trials} trials)")
    ax.set_title("recovery policy searched in the MJX missions\n(right surge thruster dead)", fontsize=10)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = base_parser(__doc__, "results/mission_recovery", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--population", type=bounded(int, 2), default=None, help="CMA-ES candidates (default 8)")
    parser.add_argument("--trials", type=positive_int, default=None, help="training trials per candidate (default 12)")
    parser.add_argument("--generations", type=positive_int, default=None, help="CMA-ES generations (default 8)")
    parser.add_argument("--initial-std", type=positive_float, default=0.3, help="CMA-ES sigma_0 on theta")
    parser.add_argument("--eval-trials", type=positive_int, default=None, help="evaluation trials (default 32)")
    parser.add_argument("--onboard-generations", type=positive_int, default=None,
                        help="generations of the on-board model search (default 60; quick 2)")
    parser.add_argument("--install", action="store_true",
                        help=f"store the in-world policy as {R.POLICY_FILE} (MissionConfig.recovery 1's default)")
    args = parse_args(parser, argv)
    progress = Progress("mission_recovery")
    # the installed policy is this experiment's output (every policy it runs is passed explicitly): installing one
    # must not make the stored parts stale
    parts = Parts(args, __file__, progress, ignore=("install",), exclude_files=(R.POLICY_FILE,))
    pop = args.population or (2 if args.quick else 8)
    trials = args.trials or (2 if args.quick else 12)
    generations = args.generations or (1 if args.quick else 8)
    eval_trials = args.eval_trials or (2 if args.quick else 32)
    onboard_generations = args.onboard_generations or (2 if args.quick else 60)
    configuration = np.asarray(cola2_params().configuration, float)
    model, rfdm2, rfdm3 = V.skill_and_rfdms()
    config = V.mission_config(recovery=1)

    # -- the in-world search: one compiled program for population x trials missions
    keys, cond = V.trial_inputs(args.seed + TRAIN_SEED_OFFSET, trials, V.mission_config())
    cond = V.break_thruster(cond)

    def tile(a):  # candidate i runs the rows i * trials ... (i + 1) * trials - 1
        return jnp.concatenate([a] * pop)

    keys_all, cond_all = tile(keys), jax.tree.map(tile, cond)
    weights_of = jax.jit(jax.vmap(lambda th: R.structured_weights(th, configuration)))
    compiled = None

    def evaluate(thetas):
        nonlocal compiled
        w = jnp.repeat(weights_of(jnp.asarray(thetas, jnp.float32)), trials, axis=0)
        if compiled is None:
            progress(f"compiling {pop} x {trials} missions")
            lowered, _ = M.lower_missions(keys_all, config, model, rfdm2, rfdm3, cond_all, w,
                                          V.batch_size_for(len(keys_all)))
            compiled = lowered.compile()
        out = jax.block_until_ready(M.call_compiled(compiled, keys_all, config, model, rfdm2, rfdm3, cond_all, w))
        cost = trial_cost(out.success, out.closest_m).reshape(pop, trials)
        return {"cost": cost.mean(1).tolist(), "success": np.asarray(out.success).reshape(pop, trials).sum(1).tolist(),
                "non_finite": int(np.sum(~np.isfinite(np.asarray(out.closest_m))))}

    from evosax.algorithms import CMA_ES
    x0 = jnp.zeros(R.NUM_THETA, jnp.float32)
    es = CMA_ES(population_size=pop, solution=x0)
    params = es.default_params.replace(std_init=jnp.asarray(args.initial_std, jnp.float32))
    key, init_key = jax.random.split(jax.random.PRNGKey(args.seed))
    state = es.init(init_key, x0, params)
    ask, tell = jax.jit(es.ask), jax.jit(es.tell)
    history, best = [], {"cost": np.inf}
    start = time.perf_counter()
    for g in range(generations):
        key, ask_key, tell_key = jax.random.split(key, 3)
        population, state = ask(ask_key, state, params)
        result = parts.get(f"generation_{g}", lambda: evaluate(population) | {"population": np.asarray(
            population).tolist()}, generation=g, population=pop, trials=trials)
        if not np.allclose(np.asarray(result["population"]), np.asarray(population), atol=1e-5):
            raise RuntimeError(f"generation {g}: the stored candidates differ from the replayed CMA-ES; rerun "
                               f"with --fresh")
        state, _ = tell(tell_key, population, jnp.asarray(result["cost"], jnp.float32), state, params)
        i = int(np.argmin(result["cost"]))
        if result["cost"][i] < best["cost"]:
            best = {"cost": result["cost"][i], "success": result["success"][i], "theta": result["population"][i],
                    "generation": g}
        history.append({"generation": g, "best": min(result["cost"]), "mean": float(np.mean(result["cost"])),
                        "best_success": max(result["success"]), "non_finite": result.get("non_finite", 0)})
        progress(f"generation {g + 1}/{generations}: best cost {history[-1]['best']:.3f} "
                 f"(successes {history[-1]['best_success']}/{trials}), mean {history[-1]['mean']:.3f}; "
                 f"{time.perf_counter() - start:.0f} s")
    search_s = time.perf_counter() - start
    # the search's status, as vjax.optim reports it: non-finite evaluations, and stalled (the best candidate of the
    # first generation never beaten)
    non_finite = sum(h["non_finite"] for h in history)
    stalled = best["generation"] == 0 and generations > 1
    if non_finite or stalled:
        progress(f"search status: {non_finite} missions with a non-finite distance (costed as the farthest)"
                 + ("; stalled: no generation beat the first" if stalled else ""))
    theta = np.asarray(best["theta"], np.float32)
    w_world = np.asarray(R.structured_weights(jnp.asarray(theta), configuration), np.float32)

    # -- the chapter's method: CMA-ES in the on-board model, from the same start
    def onboard():
        t0 = time.perf_counter()
        w, res = R.train(jax.random.PRNGKey(args.seed), model, generations=onboard_generations,
                         population=16, initial_std=0.3)
        return {"weights": np.asarray(w).tolist(), "cost": float(res.best_value), "wall_s": time.perf_counter() - t0}
    progress(f"the on-board model search ({onboard_generations} generations)")
    board = parts.get("onboard", onboard, generations=onboard_generations)
    w_board = np.asarray(board["weights"], np.float32)

    # -- evaluation on valve_mission's trials, the thruster broken
    def evaluation():
        k, c = V.trial_inputs(args.seed, eval_trials, V.mission_config())
        c = V.break_thruster(c)
        runs = {"none": (0, w_world), "re-allocation": (2, w_world), "tip-point": (3, w_world),
                "learned (in world)": (1, w_world), "learned (on-board model)": (1, w_board)}
        lowered, _ = M.lower_missions(k, config, model, rfdm2, rfdm3, c, w_world, V.batch_size_for(len(k)))
        program = lowered.compile()
        rows = {}
        for name in POLICIES:
            mode, w = runs[name]
            out = jax.block_until_ready(M.call_compiled(program, k, V.mission_config(recovery=mode), model, rfdm2,
                                                        rfdm3, c, jnp.asarray(w)))
            rows[name] = success_rate(out.success) | {"failure_causes": V.cause_counts(out.cause),
                                                      "success": np.asarray(out.success).tolist()}
            progress(f"evaluated {name}: {rows[name]['successes']}/{eval_trials}")
        return rows
    progress(f"evaluating {len(POLICIES)} policies on {eval_trials} trials (seed {args.seed})")
    rows = parts.get("evaluation", evaluation, eval_trials=eval_trials, theta=theta.tolist(),
                     onboard=board["weights"])

    summary = {"evaluation": rows, "eval_trials": eval_trials, "seed": args.seed,
               "search": {"population": pop, "trials": trials, "generations": generations,
                          "train_seed": args.seed + TRAIN_SEED_OFFSET, "best": best, "history": history,
                          "status": {"non_finite": non_finite, "stalled": stalled},
                          "wall_s": search_s, "theta_names": list(R.TIP_COLUMNS) + [
                              f"{f} -> {c}" for f in ("X", "Y") for c in R.TRADE_COLUMNS]},
               "onboard": {"generations": onboard_generations, "cost": board["cost"]}}
    write_json(args.out / "summary.json", summary)
    settings = dict(seed=args.seed, population=pop, trials=trials, generations=generations,
                    initial_std=args.initial_std, train_cost=best["cost"])
    R.save_policy(args.out / "policy.npz", w_world, theta=theta, **settings)
    if args.install:
        R.save_policy(R.POLICY_FILE, w_world, theta=theta, **settings)
        progress(f"installed the policy as {R.POLICY_FILE}")
    plot_learning_curve(args.out / "learning_curve.png", history, trials)
    table = [[name, f"{r['successes']}/{r['n']}", f"[{r['interval'][0]:.2f}, {r['interval'][1]:.2f}]",
              ", ".join(f"{k} {v}" for k, v in r["failure_causes"].items() if k != "none" and v)]
             for name, r in rows.items()]
    print(format_table(["right surge thruster dead", "success", "95 % interval", "failures"], table))
    return 0


if __name__ == "__main__":
    raise SystemExit(cli(main))
