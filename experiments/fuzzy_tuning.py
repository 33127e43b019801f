"""Apprenticeship tuning of the RFDM: Fig. 3-7 and Table II of Ahmadzadeh et al. (ICRA 2013), §VI.

From the same untuned RFDM-2, tune its 15 parameters on a simulated tutor session with GD (eq. 3,
plain, and Adam as the optax variant), the Cross-Entropy Method, CMA-ES and Modified Price's algorithm;
then do the same for the 3-input RFDM-3 of the book chapter (§3.7). Writes, under ``--out``:

* ``convergence.csv``: optimiser, restart, iteration, evaluations, objective (RFDM-2; RFDM-3 in ``rfdm3/``);
* ``table2.csv``: pairwise RMSE between the tuned systems laid out like Table II; Ref is the hidden
  TSK's surface (``--tutor tsk``) or, for ``--tutor human``, the recorded commands on the recorded inputs;
* ``summary.json``: per optimiser ``rmse_vs_ref``, ``iterations``, ``evaluations``, ``wall_s``
  (plus the spread over restarts, compile time, objective);
* ``fig3-6_parameter_convergence.png``, ``objective_convergence.png``, ``fig7_surfaces.png``;
* ``session.npz``: the recorded tutor session.

With ``--restarts N`` every optimiser runs from N random initial guesses in one vmapped call and the
tables report the median and the interquartile range; Table II then uses each optimiser's best run.

    python -m experiments.fuzzy_tuning --quick --tutor tsk --out results/fuzzy_tuning
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import (Progress, base_parser, cli, ensure_dir, format_table, parse_args, positive_int,
                                status_note)
from vjax import apprenticeship, tutor
from vjax.fuzzy import (
    RFDM2_RULES,
    RFDM3_RULES,
    from_vector,
    memberships,
    rfdm2_hidden_reference,
    rfdm2_untuned,
    rfdm3_hidden_reference,
    rfdm3_untuned,
    to_vector,
    tsk_output,
)
from vjax.io import save_figure, write_csv, write_json
from vjax.optim import CMAES, CrossEntropyMethod, GradientDescent, ModifiedPrice

QUICK_TIME = "about 1 to 2 minutes on 2 CPU cores"
TABLE2_NAMES = ("Ref", "GD", "CEM", "CMA-ES", "Price")
PAPER_TABLE2 = {
    ("Ref", "GD"): 0.0263, ("Ref", "CEM"): 0.1015, ("Ref", "CMA-ES"): 0.0044, ("Ref", "Price"): 0.1665,
    ("GD", "CEM"): 0.1067, ("GD", "CMA-ES"): 0.0285, ("GD", "Price"): 0.1558,
    ("CEM", "CMA-ES"): 0.0994, ("CEM", "Price"): 0.1955, ("CMA-ES", "Price"): 0.1699,
}
PAPER_ITERATIONS = {"GD": "200-300 (good guess) to 10000-15000", "CEM": "50-500", "CMA-ES": "~10000 (pop 8)",
                    "Price": "~15000 (pop 300)", "GD-Adam": "-"}


@dataclasses.dataclass(frozen=True)
class Budget:
    """Iteration budgets and settings of one mode (quick or full)."""

    session_s: float
    gd_iterations: int
    cem_iterations: int
    cem_samples: int
    cma_iterations: int
    price_iterations: int
    gd_step: float = 1.0  # plain GD learning rate times the number of samples (lr = gd_step / N)
    adam_learning_rate: float = 0.01
    cma_population: int = 8
    price_population: int = 300


QUICK = Budget(session_s=60.0, gd_iterations=4000, cem_iterations=150, cem_samples=200, cma_iterations=1500,
               price_iterations=6000)
FULL = Budget(session_s=240.0, gd_iterations=15000, cem_iterations=500, cem_samples=400, cma_iterations=10000,
              price_iterations=15000)


def make_optimisers(budget: Budget, num_samples: int) -> dict:
    """name -> (optimiser, iterations). Plain GD's rate is scaled by 1/N because J sums over N samples."""
    return {
        "GD": (GradientDescent(budget.gd_step / num_samples, "sgd"), budget.gd_iterations),
        "GD-Adam": (GradientDescent(budget.adam_learning_rate, "adam", name="GD-Adam"), budget.gd_iterations),
        "CEM": (CrossEntropyMethod(initial_std=0.2, num_samples=budget.cem_samples), budget.cem_iterations),
        "CMA-ES": (CMAES(initial_std=0.1, population_size=budget.cma_population), budget.cma_iterations),
        "Price": (ModifiedPrice(population_size=budget.price_population), budget.price_iterations),
    }


def run_optimiser(optimiser, iterations, objective, keys, initial_guesses, bounds):
    """One vmapped, jitted call over restarts; returns (result, compile seconds, run seconds)."""
    fn = jax.jit(jax.vmap(lambda k, x: optimiser.run(k, objective, x, iterations, bounds)))
    t0 = time.perf_counter()
    compiled = fn.lower(keys, initial_guesses).compile()
    t1 = time.perf_counter()
    result = jax.block_until_ready(compiled(keys, initial_guesses))
    t2 = time.perf_counter()
    return result, t1 - t0, t2 - t1


def tune_rfdm(num_inputs: int, tutor_kind: str, seed: int, budget: Budget, restarts: int, progress: Progress):
    """Simulate a session and tune the RFDM with every optimiser. Returns a dict of everything computed."""
    rules = RFDM2_RULES if num_inputs == 2 else RFDM3_RULES
    untuned = rfdm2_untuned() if num_inputs == 2 else rfdm3_untuned()
    reference = rfdm2_hidden_reference() if num_inputs == 2 else rfdm3_hidden_reference()
    key_session, key_guess, key_opt = jax.random.split(jax.random.key(seed), 3)
    session = tutor.simulate_session(key_session, tutor.SessionConfig(duration_s=budget.session_s), tutor_kind,
                                     num_inputs=num_inputs)
    objective = apprenticeship.tuning_objective(rules, session.inputs, session.command)
    bounds = apprenticeship.parameter_bounds(rules)
    grid = apprenticeship.comparison_grid(rules)
    if restarts == 1:
        initial = to_vector(untuned)[None]
    else:
        initial = apprenticeship.random_initial_guesses(key_guess, untuned, restarts)
    keys = jax.random.split(key_opt, restarts)
    progress(f"RFDM-{num_inputs}, tutor {tutor_kind}: {session.inputs.shape[0]} samples, "
             f"{rules.num_parameters} parameters, {restarts} restart(s)")

    def rmse_vs_ref(params):
        if tutor_kind == "tsk":
            return float(apprenticeship.surface_rmse(params, reference, rules, grid))
        return float(apprenticeship.data_rmse(params, rules, session.inputs, session.command))

    runs = {}
    for name, (optimiser, iterations) in make_optimisers(budget, session.inputs.shape[0]).items():
        result, compile_s, wall_s = run_optimiser(optimiser, iterations, objective, keys, initial, bounds)
        values = np.asarray(result.best_value)
        finite = np.isfinite(values)
        rmses = np.array([rmse_vs_ref(from_vector(result.best_x[i], rules)) if finite[i] else np.nan
                          for i in range(restarts)])
        best = int(np.nanargmin(np.where(finite, values, np.nan))) if finite.any() else 0
        runs[name] = dict(result=result, rmses=rmses, best=best, compile_s=compile_s, wall_s=wall_s,
                          iterations=iterations, finite=finite,
                          status=status_note(result, f"RFDM-{num_inputs} {name}"))
        progress(f"  {name:8s} {iterations:6d} iterations  J = {values[best]:.3e}  RMSE vs Ref (median) "
                 f"{np.nanmedian(rmses) if finite.any() else float('nan'):.4f}  run {wall_s:.2f} s, compile {compile_s:.1f} s")
    return dict(rules=rules, untuned=untuned, reference=reference, session=session, grid=grid, runs=runs,
                objective_untuned=float(objective(to_vector(untuned)[None])[0]))


def best_params(run, rules):
    return from_vector(run["result"].best_x[run["best"]], rules)


def pairwise_table(outcome, tutor_kind: str, names) -> dict:
    """Table II: RMSE between every pair of systems (Ref first)."""
    rules, grid, session, runs = outcome["rules"], outcome["grid"], outcome["session"], outcome["runs"]
    params = {n: best_params(runs[n], rules) for n in names if n != "Ref"}
    table = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if a == "Ref":
                table[(a, b)] = (float(apprenticeship.surface_rmse(outcome["reference"], params[b], rules, grid))
                                 if tutor_kind == "tsk" else
                                 float(apprenticeship.data_rmse(params[b], rules, session.inputs, session.command)))
            else:
                table[(a, b)] = float(apprenticeship.surface_rmse(params[a], params[b], rules, grid))
    return table


def write_outputs(out: Path, outcome, tutor_kind: str, restarts: int, progress: Progress, paper: bool):
    ensure_dir(out)
    rules, runs = outcome["rules"], outcome["runs"]
    tutor.save_session(out / "session.npz", outcome["session"])
    rows = []
    for name, run in runs.items():
        evaluations = np.asarray(run["result"].history.evaluations)
        values = np.asarray(run["result"].history.best_value)
        n_iter = run["iterations"]
        stride = max(1, n_iter // 400)
        for r in range(restarts):
            for it in range(stride - 1, n_iter, stride):
                rows.append([name, r, it + 1, int(evaluations[r, it]), float(values[r, it])])
    write_csv(out / "convergence.csv", ["optimiser", "restart", "iteration", "evaluations", "objective"], rows)

    names = TABLE2_NAMES + ("GD-Adam",)
    table = pairwise_table(outcome, tutor_kind, names)
    grid_rows = [[a] + [("" if names.index(b) <= names.index(a) else f"{table[(a, b)]:.6f}") for b in names[1:]]
                 for a in names[:-1]]
    write_csv(out / "table2.csv", ["", *names[1:]], grid_rows)

    summary = {
        "rfdm_inputs": rules.num_inputs, "tutor": tutor_kind, "restarts": restarts,
        "ref": "hidden TSK surface on the grid" if tutor_kind == "tsk" else "tutor commands on the recorded inputs",
        "samples": int(outcome["session"].inputs.shape[0]), "objective_untuned": outcome["objective_untuned"],
        "optimisers": {},
    }
    for name, run in runs.items():
        rmses = run["rmses"]
        result = run["result"]
        summary["optimisers"][name] = {
            "rmse_vs_ref": float(rmses[run["best"]]),
            "rmse_vs_ref_median": float(np.nanmedian(rmses)) if np.isfinite(rmses).any() else None,
            "rmse_vs_ref_q25": float(np.nanpercentile(rmses, 25)) if np.isfinite(rmses).any() else None,
            "rmse_vs_ref_q75": float(np.nanpercentile(rmses, 75)) if np.isfinite(rmses).any() else None,
            "rmse_vs_ref_all": [None if not np.isfinite(v) else float(v) for v in rmses],
            "diverged_runs": int((~run["finite"]).sum()),
            "objective": float(result.best_value[run["best"]]),
            "iterations": run["iterations"],
            "evaluations": int(result.evaluations[run["best"]]),
            "wall_s": run["wall_s"],
            "compile_s": run["compile_s"],
            "best_parameters": [float(v) for v in result.best_x[run["best"]]],
        }
    summary["parameter_names"] = rules.parameter_names()
    summary["table2"] = {f"{a} vs {b}": v for (a, b), v in table.items()}
    write_json(out / "summary.json", summary)
    plot_figures(out, outcome, tutor_kind)

    header = ["optimiser", "RMSE vs Ref", "median [IQR] over restarts", "iterations", "evaluations", "run s",
              "paper iterations"]
    body = []
    for name, s in summary["optimisers"].items():
        spread = (f"{s['rmse_vs_ref_median']:.4f} [{s['rmse_vs_ref_q25']:.4f}, {s['rmse_vs_ref_q75']:.4f}]"
                  if s["rmse_vs_ref_median"] is not None else "diverged")
        body.append([name, s["rmse_vs_ref"], spread, s["iterations"], s["evaluations"], f"{s['wall_s']:.2f}",
                     PAPER_ITERATIONS[name]])
    lines = [f"RFDM-{rules.num_inputs}, tutor = {tutor_kind}, Ref = {summary['ref']}", format_table(header, body)]
    if paper:
        pair_rows = [[f"{a} vs {b}", table[(a, b)], PAPER_TABLE2[(a, b)]] for (a, b) in PAPER_TABLE2]
        lines += ["", "Table II (RMSE between solutions): vjax vs the paper",
                  format_table(["pair", "vjax", "paper"], pair_rows)]
    lines += [f"note: {run['status']}" for run in runs.values() if run.get("status")]
    text = "\n".join(lines)
    progress(f"wrote {out}")
    return summary, text


def plot_figures(out: Path, outcome, tutor_kind: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rules, runs = outcome["rules"], outcome["runs"]
    names = list(runs)
    n_sets = sum(rules.num_sets)
    # Fig. 3-6: convergence of the parameters (natural units: widths = exp(log width))
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names):
        run = runs[name]
        path = np.asarray(run["result"].history.best_x[run["best"]])
        path = np.concatenate([path[:, :n_sets], np.exp(path[:, n_sets:2 * n_sets]), path[:, 2 * n_sets:]], axis=1)
        iterations = np.arange(1, path.shape[0] + 1)
        for j in range(path.shape[1]):
            style = "-" if j < n_sets else ("--" if j < 2 * n_sets else ":")
            ax.plot(iterations, path[:, j], style, lw=1)
        ax.set_xscale("log")
        ax.set_title(f"{name}")
        ax.set_xlabel("iteration")
    axes[0][0].set_ylabel("parameter value\n(- centre, -- width, : output)")
    tutor_label = {"tsk": "hidden-TSK tutor", "human": "simulated human tutor"}.get(tutor_kind, f"{tutor_kind} tutor")
    fig.suptitle(f"Fig. 3-6: parameter convergence, RFDM-{rules.num_inputs} on the {tutor_label} (best run of each "
                 "optimiser; centres and widths in normalised input units)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig3-6_parameter_convergence.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for name in names:
        run = runs[name]
        hist = run["result"].history
        ax.loglog(np.asarray(hist.evaluations[run["best"]]), np.asarray(hist.best_value[run["best"]]), label=name)
    ax.set_xlabel("objective evaluations")
    ax.set_ylabel("best J (eq. 4)")
    ax.set_title(f"RFDM-{rules.num_inputs} tuning on the {tutor_label}: objective", fontsize=9)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out / "objective_convergence.png", dpi=110)
    plt.close(fig)

    # Fig. 7: surfaces on top, tuned membership functions below
    systems = ([("Ref (hidden TSK)", outcome["reference"])] if tutor_kind == "tsk" else []) + [
        (n, best_params(runs[n], rules)) for n in names]
    k = 41
    axis = np.linspace(0, 1, k)
    uu, vv = np.meshgrid(axis, axis, indexing="ij")
    if rules.num_inputs == 2:
        points = np.stack([uu.ravel(), vv.ravel()], -1)
        labels = rules.input_names
    else:  # Fig. 8 style: movement x force at a fixed middle distance
        points = np.stack([np.full(uu.size, 0.5), uu.ravel(), vv.ravel()], -1)
        labels = (rules.input_names[1], rules.input_names[2] + " (distance 0.5)")
    fig = plt.figure(figsize=(3.2 * len(systems), 6.4))
    xs = np.linspace(0, 1, 201)
    for i, (label, params) in enumerate(systems):
        ax = fig.add_subplot(2, len(systems), i + 1, projection="3d")
        z = np.asarray(tsk_output(params, rules, jnp.asarray(points))).reshape(k, k)
        ax.plot_surface(uu, vv, z, cmap="viridis", linewidth=0)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel(labels[0], fontsize=7)
        ax.set_ylabel(labels[1], fontsize=7)
        ax.set_zlim(-1, 1)
        ax.set_zlabel("decision", fontsize=7)
        ax2 = fig.add_subplot(2, len(systems), len(systems) + i + 1)
        for j in range(rules.num_inputs):
            x = np.zeros((xs.size, rules.num_inputs))
            x[:, j] = xs
            mu = np.asarray(memberships(params, jnp.asarray(x))[j])
            ax2.plot(xs, mu + 1.1 * j, lw=1)
        ax2.set_yticks([0.5 + 1.1 * j for j in range(rules.num_inputs)], [n[:10] for n in rules.input_names],
                       fontsize=7)
        ax2.set_xlabel("normalised input")
        if i == 0:
            ax2.set_ylabel("membership (one row per input)", fontsize=7)
    fig.suptitle(f"Fig. 7: RFDM-{rules.num_inputs} decision surfaces (top) and membership functions (bottom), "
                 f"tuned on the {tutor_label}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig7_surfaces.png", dpi=100)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = base_parser(__doc__, "results/fuzzy_tuning", quick=QUICK_TIME)
    parser.add_argument("--tutor", choices=tutor.TUTORS, default="tsk",
                        help="tsk: a hidden TSK surface; human: the simulated human tutor")
    parser.add_argument("--restarts", type=positive_int, default=1,
                        help="random initial guesses per optimiser (vmapped)")
    parser.add_argument("--rfdm", choices=("2", "3", "both"), default="both",
                        help="the 2-input RFDM (ICRA 2013), the 3-input one (chapter), or both")
    args = parse_args(parser, argv)
    progress = Progress("fuzzy_tuning")
    budget = QUICK if args.quick else FULL
    summaries, texts = {}, []
    for inputs in ((2, 3) if args.rfdm == "both" else (int(args.rfdm),)):
        outcome = tune_rfdm(inputs, args.tutor, args.seed, budget, args.restarts, progress)
        out = args.out if inputs == 2 else args.out / "rfdm3"
        summary, text = write_outputs(out, outcome, args.tutor, args.restarts, progress, paper=inputs == 2)
        summaries[f"rfdm{inputs}"] = summary
        texts.append(text)
    print("\n\n".join(texts))
    return summaries


if __name__ == "__main__":
    sys.exit(cli(main))
