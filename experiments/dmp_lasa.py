"""The extended DMP on real human demonstrations: the 26 single-pattern LASA handwriting shapes.

For every shape, learn one skill from its 7 demonstrations and reproduce it from each demonstration's
start; compare with that demonstration by RMSE after time alignment, DTW distance (both paths
subsampled to 200 points), swept error area (SEA) and final-point error. Methods, fitted on the same
data in the same run:

* ``vjax-consistent`` (default): full stiffness, attractors re-estimated given the stiffness;
* ``vjax-literal``: the papers' recipe (attractors from the nominal-stiffness regression);
* ``vjax-constant``: constant scalar stiffness (kp_min = kp_max = the nominal stiffness);
* ``movement_primitives-mean``: the standard DMP of the ``movement_primitives`` library (Fabisch),
  which learns from one demonstration, fitted on the time-aligned mean of the 7 and started at each
  demonstration's start with the mean's goal (the comparable use: one model for all 7);
* ``movement_primitives-own``: the same library fitted on each demonstration itself and reproducing
  it (a model per demonstration: an optimistic bound for a single-demonstration method, not a
  generalisation result).

Settings: K = 50 Gaussians, [kp_min, kp_max] = [20, 500] 1/s^2 (chosen on 4 shapes, Angle, GShape,
Sshape, Worm; docs/benchmarks.md), the data set's own velocities and accelerations, 50 weights per
dimension for the peer DMP. Writes ``lasa.csv``, ``summary.json`` (``mean_rmse`` per method) and
``lasa_shapes.png``.

    python -m experiments.dmp_lasa --quick
"""

from __future__ import annotations

import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import Parts, Progress, base_parser, cli, float64, format_table, parse_args
from vjax.data import lasa
from vjax.data.demonstrations import mean_demonstration
from vjax.dmp import (
    DMPConfig,
    RolloutConfig,
    dtw_distance,
    final_point_error,
    fit_dmp,
    initial_state,
    rollout,
    swept_error_area,
    time_aligned_rmse,
)
from vjax.dmp.metrics import resample
from vjax.io import save_figure, write_csv, write_json

NUM_GAUSSIANS, KP_MIN, KP_MAX = 50, 20.0, 500.0
VJAX_METHODS = {
    "vjax-consistent": DMPConfig(num_gaussians=NUM_GAUSSIANS, kp_min=KP_MIN, kp_max=KP_MAX, method="consistent"),
    "vjax-literal": DMPConfig(num_gaussians=NUM_GAUSSIANS, kp_min=KP_MIN, kp_max=KP_MAX, method="literal"),
    "vjax-constant": DMPConfig(num_gaussians=NUM_GAUSSIANS, kp_min=0.5 * (KP_MIN + KP_MAX),
                               kp_max=0.5 * (KP_MIN + KP_MAX)),
}
PEER_METHODS = ("movement_primitives-mean", "movement_primitives-own")
QUICK_SHAPES = ("Angle", "CShape", "GShape", "Sshape", "Worm", "Leaf_1")
QUICK_TIME = "6 shapes, about 20 s on 2 CPU cores"


@jax.jit
def _metrics(reproduction, demonstration):
    a, b = resample(reproduction, 200), resample(demonstration, 200)
    return jnp.stack([time_aligned_rmse(reproduction, demonstration), dtw_distance(a, b),
                      swept_error_area(reproduction, demonstration), final_point_error(reproduction, demonstration)])


@functools.partial(jax.jit, static_argnames="config")
def _reproduce_all(model, starts, config: RolloutConfig):
    """Reproductions ``(S, T, 2)`` from ``starts (S, 2)``: the model is an argument (not a closed-over
    constant), so the three vjax methods of a shape share one compilation."""
    return jax.vmap(lambda s: rollout(model, initial_state(model, s), config).position)(starts)


def vjax_reproductions(times, positions, velocities, accelerations, config: DMPConfig):
    model = fit_dmp(times, positions, config, velocities=velocities, accelerations=accelerations)
    dt = float(np.mean([np.mean(np.diff(t)) for t in times]))
    rollout_config = RolloutConfig(num_steps=int(round(float(model.duration) / dt)), dt=dt)
    starts = jnp.asarray(np.stack([p[0] for p in positions]))
    return list(np.asarray(_reproduce_all(model, starts, rollout_config)))


def peer_reproductions(times, positions, own: bool):
    from movement_primitives.dmp import DMP

    duration = float(np.mean([t[-1] for t in times]))
    out = []
    if not own:
        mean = mean_demonstration(positions, positions[0].shape[0])
        dmp = DMP(n_dims=2, execution_time=duration, dt=duration / (mean.shape[0] - 1), n_weights_per_dim=50)
        dmp.imitate(np.linspace(0, duration, mean.shape[0]), mean)
    for t, p in zip(times, positions):
        if own:
            dmp = DMP(n_dims=2, execution_time=float(t[-1]), dt=float(np.mean(np.diff(t))), n_weights_per_dim=50)
            dmp.imitate(t, p)
            dmp.configure(start_y=p[0], goal_y=p[-1])
        else:
            dmp.configure(start_y=p[0], goal_y=mean[-1])
        _, y = dmp.open_loop()
        out.append(np.asarray(y))
    return out


def evaluate_shape(name: str) -> dict:
    times, positions, velocities, accelerations = lasa.load_shape(name)
    result = {}
    paths = {}
    for method, config in VJAX_METHODS.items():
        paths[method] = vjax_reproductions(times, positions, velocities, accelerations, config)
    for method in PEER_METHODS:
        paths[method] = peer_reproductions(times, positions, own=method.endswith("own"))
    for method, reproductions in paths.items():
        values = np.array([np.asarray(_metrics(jnp.asarray(r), jnp.asarray(p))) for r, p in zip(reproductions, positions)])
        if not np.all(np.isfinite(values)):
            raise FloatingPointError(f"{name}/{method}: a reproduction diverged (non-finite metrics)")
        result[method] = dict(zip(("rmse", "dtw", "sea", "final_error"), map(float, values.mean(axis=0))))
    result["_paths"] = {m: [r[:: max(1, len(r) // 100)].tolist() for r in rs[:2]] for m, rs in paths.items()}
    return result


@float64()  # tight least-squares fits and long rollouts
def main(argv=None):
    parser = base_parser(__doc__, "results/dmp_lasa", quick=QUICK_TIME, resumable=True)
    args = parse_args(parser, argv)
    progress = Progress("dmp_lasa")
    parts = Parts(args, __file__, progress, ignore=("quick", "seed"))  # a shape's result depends on neither
    names = list(QUICK_SHAPES) if args.quick else lasa.shape_names()
    per_shape = {}
    progress(f"{len(names)} LASA shapes x {len(VJAX_METHODS) + len(PEER_METHODS)} methods")
    for i, name in enumerate(names):
        per_shape[name] = parts.get(f"shape_{name}", lambda: evaluate_shape(name), shape=name,
                                    methods={m: repr(c) for m, c in VJAX_METHODS.items()}, peers=list(PEER_METHODS))
        progress(f"{i + 1}/{len(names)} {name}: RMSE " + ", ".join(
            f"{m} {per_shape[name][m]['rmse']:.2f}" for m in (*VJAX_METHODS, *PEER_METHODS)))
    methods = (*VJAX_METHODS, *PEER_METHODS)
    rows = [[name, m, *(per_shape[name][m][k] for k in ("rmse", "dtw", "sea", "final_error"))]
            for name in names for m in methods]
    write_csv(args.out / "lasa.csv", ["shape", "method", "rmse_mm", "dtw_mm", "sea_mm2", "final_error_mm"], rows)
    summary = {
        "shapes": names,
        "num_gaussians": NUM_GAUSSIANS, "kp_range": [KP_MIN, KP_MAX],
        "mean_rmse": {m: float(np.mean([per_shape[n][m]["rmse"] for n in names])) for m in methods},
        "mean_dtw": {m: float(np.mean([per_shape[n][m]["dtw"] for n in names])) for m in methods},
        "mean_sea": {m: float(np.mean([per_shape[n][m]["sea"] for n in names])) for m in methods},
        "mean_final_error": {m: float(np.mean([per_shape[n][m]["final_error"] for n in names])) for m in methods},
    }
    write_json(args.out / "summary.json", summary)
    plot(args.out, names, per_shape)
    body = [[m, summary["mean_rmse"][m], summary["mean_dtw"][m], summary["mean_sea"][m], summary["mean_final_error"][m]]
            for m in methods]
    text = (f"LASA handwriting, {len(names)} shapes x 7 reproductions (mm): mean over shapes\n"
            + format_table(["method", "RMSE", "DTW", "SEA", "final error"], body, "{:.3f}"))
    print(text, flush=True)
    return summary


def plot(out, names, per_shape):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times_positions = {n: lasa.load_shape(n)[1] for n in names}
    cols = min(6, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        for p in times_positions[name]:
            ax.plot(p[:, 0], p[:, 1], color="0.7", lw=0.8)
        for method, color in (("vjax-consistent", "tab:red"), ("movement_primitives-mean", "tab:blue")):
            for path in per_shape[name]["_paths"][method]:
                path = np.asarray(path)
                ax.plot(path[:, 0], path[:, 1], color=color, lw=1)
        ax.plot(0, 0, "k*", ms=6)  # every LASA shape ends at the origin
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=6)
        ax.set_aspect("equal", adjustable="datalim")
    for ax in axes[-1]:
        ax.set_xlabel("x [mm]", fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("y [mm]", fontsize=7)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="0.7", label="human demonstrations (7)"),
               Line2D([], [], color="tab:red", label="vjax extended DMP (consistent), from 2 demo starts"),
               Line2D([], [], color="tab:blue", label="movement_primitives DMP (mean demo), same starts"),
               Line2D([], [], color="k", marker="*", ls="", label="goal")]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.suptitle(f"LASA handwriting: reproductions from the demonstrations' starts ({len(names)} shapes)", fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, out / "lasa_shapes.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(cli(main))
