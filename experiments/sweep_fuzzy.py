"""Vectorised hyperparameter sweeps of the RFDM-2 tuning (Ahmadzadeh et al., ICRA 2013, §VI).

Three sweeps on the noise-free hidden-TSK tutor, each grid point run over many initial guesses or
seeds inside one jitted, vmapped call:

* GD: learning rate (alpha = step / N) x random initial guess  -- the paper's "depends drastically on
  the initial guess", measured; one call for the whole grid;
* CMA-ES: population size x seeds -- one call per population size (it fixes evosax's array shapes);
* CEM: sample size x elite fraction x seeds -- one call per sample size, vmapped over elite fractions.

Success = surface RMSE vs the hidden TSK <= ``--target`` (default 0.0044, the paper's best). Writes
``sweep.csv`` (block, setting, value, success rate, median evaluations to reach the target, median
final RMSE) and ``sweep_heatmaps.png``. Each block is stored under ``parts/`` as it finishes, so an
interrupted sweep resumes without recomputing.

    python -m experiments.sweep_fuzzy --quick
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import (Parts, Progress, base_parser, cli, compiler_options, format_table, parse_args,
                                positive_float, status_note)
from vjax import apprenticeship, tutor
from vjax.fuzzy import RFDM2_RULES, from_vector, rfdm2_hidden_reference, rfdm2_untuned, to_vector
from vjax.io import save_figure, write_csv, write_json
from vjax.optim import CMAES, CrossEntropyMethod, GradientDescent

QUICK_TIME = "about a minute on 2 CPU cores"
SUCCESS = "success_rate"


def setup(seed: int, session_s: float):
    rules = RFDM2_RULES
    session = tutor.simulate_session(jax.random.key(seed), tutor.SessionConfig(duration_s=session_s), "tsk")
    objective = apprenticeship.tuning_objective(rules, session.inputs, session.command)
    grid = apprenticeship.comparison_grid(rules)
    reference = rfdm2_hidden_reference()

    def rmse(theta):
        return apprenticeship.surface_rmse(from_vector(theta, rules), reference, rules, grid)

    return dict(rules=rules, objective=objective, rmse=jax.jit(jax.vmap(rmse)),
                bounds=apprenticeship.parameter_bounds(rules), untuned=rfdm2_untuned(),
                samples=session.inputs.shape[0])


RMSE_CHUNK = 256  # parameter vectors per call of the RMSE: one compilation for every block of the sweep


def batched_rmse(rmse, thetas: np.ndarray) -> np.ndarray:
    """``rmse`` (jitted, ``(RMSE_CHUNK, D) -> (RMSE_CHUNK,)``) over ``thetas (..., D)`` in chunks of one size."""
    flat = np.asarray(thetas).reshape(-1, thetas.shape[-1])
    padded = -(-flat.shape[0] // RMSE_CHUNK) * RMSE_CHUNK
    flat = np.concatenate([flat, np.repeat(flat[-1:], padded - flat.shape[0], axis=0)])
    values = np.concatenate([np.asarray(rmse(jnp.asarray(chunk))) for chunk in np.split(flat, padded // RMSE_CHUNK)])
    return values[:np.prod(thetas.shape[:-1], dtype=int)].reshape(thetas.shape[:-1])


def path_statistics(result, rmse, target: float, checkpoints: int):
    """RMSE along the best-so-far path at ``checkpoints`` iterations -> success and evaluations to target.
    ``rmse``: the batched surface RMSE of :func:`setup`.

    ``result`` is batched over runs (leading axes). Returns arrays over runs: final RMSE, success,
    evaluations at the first checkpoint whose RMSE <= target (NaN if never).
    """
    best_x = result.history.best_x  # (..., I, D)
    iterations = best_x.shape[-2]
    index = np.unique(np.linspace(0, iterations - 1, checkpoints).round().astype(int))
    path = batched_rmse(rmse, np.asarray(best_x)[..., index, :])
    path = np.where(np.isfinite(path), path, np.inf)
    reached = path <= target
    first = np.argmax(reached, axis=-1)
    evaluations = np.take_along_axis(np.asarray(result.history.evaluations)[..., index], first[..., None], -1)[..., 0]
    success = reached[..., -1] | reached.any(-1)
    return path[..., -1], success, np.where(reached.any(-1), evaluations, np.nan)


def summarise(final, success, evaluations):
    return {
        "success_rate": float(np.mean(success)),
        "median_evaluations_to_target": float(np.nanmedian(evaluations)) if np.isfinite(evaluations).any() else None,
        "median_final_rmse": float(np.median(final)),
    }


def sweep_gd(problem, steps, num_guesses, iterations, target, key, options=None):
    guesses = apprenticeship.random_initial_guesses(key, problem["untuned"], num_guesses)
    rates = jnp.asarray(steps) / problem["samples"]
    objective = problem["objective"]

    def one(rate, x0):
        return GradientDescent(rate, "sgd").run(None, objective, x0, iterations, None)

    result = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, None)), compiler_options=options)(
        rates, guesses)
    final, success, evaluations = path_statistics(result, problem["rmse"], target, 60)
    return [dict(setting="step = learning rate x N", value=float(s), **summarise(final[i], success[i], evaluations[i]),
                 status=status_note(jax.tree.map(lambda a: a[i], result), f"GD step {s:g}"))
            for i, s in enumerate(steps)]


def sweep_cma(problem, population, num_seeds, iterations, target, key, options=None):
    x0 = to_vector(problem["untuned"])
    optimiser = CMAES(initial_std=0.1, population_size=population)
    objective, bounds = problem["objective"], problem["bounds"]
    result = jax.jit(jax.vmap(lambda k: optimiser.run(k, objective, x0, iterations, bounds)), compiler_options=options)(
        jax.random.split(key, num_seeds))
    final, success, evaluations = path_statistics(result, problem["rmse"], target, 60)
    return [dict(setting="population size", value=population, **summarise(final, success, evaluations),
                 status=status_note(result, f"CMA-ES population {population}"))]


def sweep_cem(problem, samples, fractions, num_seeds, iterations, target, key, options=None):
    x0 = to_vector(problem["untuned"])
    objective, bounds = problem["objective"], problem["bounds"]

    def one(fraction, k):
        return CrossEntropyMethod(initial_std=0.2, elite_fraction=fraction, num_samples=samples).run(
            k, objective, x0, iterations, bounds)

    result = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, None)), compiler_options=options)(
        jnp.asarray(fractions), jax.random.split(key, num_seeds))
    final, success, evaluations = path_statistics(result, problem["rmse"], target, 40)
    return [dict(setting=f"samples {samples}, elite fraction", value=float(f),
                 **summarise(final[i], success[i], evaluations[i]),
                 status=status_note(jax.tree.map(lambda a: a[i], result), f"CEM {samples} samples, elite {f:g}"))
            for i, f in enumerate(fractions)]


def main(argv=None):
    parser = base_parser(__doc__, "results/sweep_fuzzy", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--target", type=positive_float, default=0.0044,
                        help="surface RMSE vs the hidden TSK that counts as success (> 0)")
    args = parse_args(parser, argv)
    progress = Progress("sweep_fuzzy")
    parts = Parts(args, __file__, progress)
    options = compiler_options(args.quick)
    if args.quick:
        session_s, guesses, seeds = 45.0, 6, 4
        gd_steps, gd_iterations = [0.3, 1.0, 3.0], 2000
        populations, cma_iterations = [4, 8, 24], 600
        cem_samples, cem_fractions, cem_iterations = [50, 100], [0.05, 0.1, 0.3], 80
    else:
        session_s, guesses, seeds = 240.0, 64, 16
        gd_steps, gd_iterations = [0.03, 0.1, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0], 15000
        populations, cma_iterations = [4, 8, 16, 24, 48, 96], 10000
        cem_samples, cem_fractions, cem_iterations = [50, 100, 200, 400], [0.05, 0.1, 0.2, 0.3], 500
    problem = setup(args.seed, session_s)
    keys = jax.random.split(jax.random.key(args.seed + 1), 3)
    base = dict(session_s=session_s)
    rows = []
    progress(f"GD: {len(gd_steps)} learning rates x {guesses} initial guesses x {gd_iterations} iterations, one call")
    # GD is bound by its run time (2000 steps of a 15-D gradient): compiled with XLA's defaults
    gd = parts.get("gd", lambda: sweep_gd(problem, gd_steps, guesses, gd_iterations, args.target, keys[0]),
                   **base, steps=gd_steps, guesses=guesses, iterations=gd_iterations)
    rows += [dict(block="GD", **r) for r in gd]
    progress("GD done: success " + ", ".join(f"step {r['value']:g}: {r[SUCCESS]:.2f}" for r in gd))
    for population in populations:
        part = parts.get(f"cma_pop{population}",
                         lambda: sweep_cma(problem, population, seeds, cma_iterations, args.target, keys[1], options),
                         **base, population=population, seeds=seeds, iterations=cma_iterations, xla=options)
        rows += [dict(block="CMA-ES", **r) for r in part]
        progress(f"CMA-ES population {population}: {seeds} seeds done, success {part[0][SUCCESS]:.2f}")
    for samples in cem_samples:
        part = parts.get(f"cem_samples{samples}",
                         lambda: sweep_cem(problem, samples, cem_fractions, seeds, cem_iterations, args.target, keys[2],
                                           options),
                         **base, samples=samples, fractions=cem_fractions, seeds=seeds, iterations=cem_iterations,
                         xla=options)
        rows += [dict(block="CEM", **r) for r in part]
        progress(f"CEM {samples} samples: {len(cem_fractions)} elite fractions x {seeds} seeds done")

    fields = ["block", "setting", "value", "success_rate", "median_evaluations_to_target", "median_final_rmse"]
    write_csv(args.out / "sweep.csv", fields, [[r[f] for f in fields] for r in rows])
    write_json(args.out / "summary.json", {"target_rmse": args.target, "rows": rows})
    budgets = {"GD": f"{gd_iterations} iterations, {guesses} initial guesses",
               "CMA-ES": f"{cma_iterations} iterations, {seeds} seeds",
               "CEM": f"{cem_iterations} iterations, {seeds} seeds"}
    plot(args.out, rows, cem_samples, cem_fractions, args.target, budgets)
    body = [[r["block"], r["setting"], r["value"], r["success_rate"],
             "-" if r["median_evaluations_to_target"] is None else int(r["median_evaluations_to_target"]),
             r["median_final_rmse"]] for r in rows]
    text = (f"RFDM-2 tuning sweeps (hidden-TSK tutor), success = surface RMSE <= {args.target}\n"
            + format_table(["block", "setting", "value", "success", "evals to target", "median RMSE"], body)
            + "".join(f"\nnote: {r['status']}" for r in rows if r.get("status")))
    print(text, flush=True)
    return rows


def plot(out, rows, cem_samples, cem_fractions, target, budgets):
    """Three rows of heatmaps (success rate, median evaluations to the target, median final RMSE) for
    GD, CMA-ES and CEM; every cell carries its value, a cell that never reached the target says so."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    fields = (("success_rate", f"success rate (RMSE <= {target:g})", "viridis", None),
              ("median_evaluations_to_target", "median evaluations to target", "magma_r", "log"),
              ("median_final_rmse", "median final surface RMSE", "magma_r", "log"))

    def grid(block):
        sel = [r for r in rows if r["block"] == block]
        if block == "CEM":
            cem = {(int(r["setting"].split()[1].rstrip(",")), r["value"]): r for r in sel}
            cells = [[cem[(s, f)] for f in cem_fractions] for s in cem_samples]
            return cells, [f"{f:g}" for f in cem_fractions], [str(s) for s in cem_samples], "elite fraction", "sample size"
        label = "step = learning rate x N" if block == "GD" else "population size"
        return [sel], [f"{r['value']:g}" for r in sel], None, label, None

    fig, axes = plt.subplots(3, 3, figsize=(14, 9.5))
    for col, block in enumerate(("GD", "CMA-ES", "CEM")):
        cells, xlabels, ylabels, xname, yname = grid(block)
        for row, (field, title, cmap, scale) in enumerate(fields):
            values = np.array([[np.nan if c[field] is None else float(c[field]) for c in line] for line in cells])
            ax = axes[row, col]
            finite = values[np.isfinite(values)]
            norm = None
            if scale == "log" and finite.size and finite.min() > 0:
                low, high = finite.min(), finite.max()
                norm = LogNorm(low / 1.5 if high <= low * 1.5 else low, high * 1.5 if high <= low * 1.5 else high)
            kwargs = dict(vmin=0.0, vmax=1.0) if field == "success_rate" else {}
            ax.set_facecolor("0.85")  # cells that never reached the target
            im = ax.imshow(np.ma.masked_invalid(values), aspect="auto", cmap=cmap, norm=norm, **kwargs)
            for (i, j), v in np.ndenumerate(values):
                text = ("never" if field != "median_final_rmse" else "n/a") if not np.isfinite(v) else (
                    f"{v:.2f}" if field == "success_rate" else f"{v:.0f}" if field.startswith("median_eval")
                    else f"{v:.2g}")
                ax.text(j, i, text, ha="center", va="center", fontsize=8,
                        color="black" if not np.isfinite(v) else "white" if (field == "success_rate" and v < 0.6)
                        or (field != "success_rate" and norm is not None and norm(v) > 0.6) else "black")
            ax.set_xticks(range(len(xlabels)), xlabels)
            ax.set_xlabel(xname)
            if ylabels:
                ax.set_yticks(range(len(ylabels)), ylabels)
                ax.set_ylabel(yname)
            else:
                ax.set_yticks([])
            ax.set_title(f"{block}: {title}", fontsize=9)
            if finite.size:
                bar = fig.colorbar(im, ax=ax)
                bar.set_label({"success_rate": "fraction of runs", "median_evaluations_to_target": "evaluations",
                               "median_final_rmse": "RMSE (normalised command)"}[field], fontsize=8)
        axes[0, col].annotate(budgets[block], (0.5, 1.16), xycoords="axes fraction", ha="center", fontsize=8,
                              color="0.3")
    fig.suptitle("RFDM-2 apprenticeship tuning sweeps, hidden-TSK tutor (noise-free): success = surface RMSE "
                 f"<= {target:g} vs the hidden TSK", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "sweep_heatmaps.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(cli(main))
