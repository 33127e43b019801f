"""The extended DMP on the valve-reaching task: Fig. 2 and 5 of the 2013 / chapter papers and the
8-DoF AUV + end-effector reproduction of Carrera et al. (2014, Fig. 7-8, 10-11).

* Fig. 2 (ICRA 2013): 6 synthetic demonstrations from different starts, the learned attractors drawn
  as ellipses of their stiffness (x-y block of K_i^P), one reproduction from a new start.
* Fig. 5 (chapter §3.5): a reproduction told to retract mid-way (a scripted decision: 1, then -1 from
  40 % of the way): it returns along the learned path to the first attractor. And the same figure in
  closed loop (:mod:`vjax.closed_loop`): the RFDM-2 of Table I, on the robot's perceived inputs, drives
  the phase while the valve oscillates mid-way; it reverses, and resumes once the valve calms down
  (``fig5_closed_loop.png``; the RFDM tuned on a tutor's session does the same in
  ``experiments/fuzzy_tuning.py``).
* 8 DoF (2014 paper): 3 demonstrations in the valve frame (AUV x, y, z, yaw and end-effector x, y, z,
  roll); reproduced for four valves at different positions of a panel (the model is learned once in
  the valve frame and each reproduction is mapped to the world through that valve's frame).
* Gradient refinement: the attractors are refined through the differentiable rollout so that the
  3-D reproduction passes a via point, which no DMP library offers.

Writes ``summary.json`` (final position errors, path errors to the demonstrations' mean, via-point
miss before and after refinement, the closed-loop reversal) and ``fig2_reaching.png``,
``fig5_retract.png``, ``fig5_closed_loop.png``, ``auv8dof.png``.

    python -m experiments.dmp_reaching --quick
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import Progress, base_parser, cli, float64, format_table, parse_args
from vjax import closed_loop
from vjax.data.demonstrations import mean_demonstration, valve_reaching_demonstrations
from vjax.dmp import DMPConfig, RolloutConfig, TargetFrame, fit_dmp, pose8_from_frame, pose8_to_frame, reproduce
from vjax.dmp.frames import POSE8_ANGLE_DIMS, POSE8_NAMES
from vjax.dmp.metrics import time_aligned_rmse
from vjax.dmp.model import equilibrium
from vjax.dmp.refine import refine_attractors, via_point_error
from vjax.fuzzy import rfdm2_untuned
from vjax.io import save_figure, write_json

QUICK_TIME = "about 30 s on 2 CPU cores"
# chapter Fig. 5 in closed loop: one big oscillation (start [s], duration [s], amplitude [m], frequency [Hz],
# axis y) while the arm is 40 % of the way to the valve; a decision below -REVERSAL counts as reversing
FIG5_EPISODE = (4.0, 6.0, 0.12, 1.0, 1)
FIG5_DURATION_S = 30.0
REVERSAL = 0.2
VALVES = [  # four valves on a vertical panel (world NED): position [m], yaw of the panel normal [rad]
    TargetFrame(position=jnp.array([3.0, 0.0, 2.0]), yaw=jnp.array(0.0)),
    TargetFrame(position=jnp.array([3.0, 0.5, 2.0]), yaw=jnp.array(0.0)),
    TargetFrame(position=jnp.array([3.0, 0.0, 2.5]), yaw=jnp.array(0.0)),
    TargetFrame(position=jnp.array([3.0, 0.5, 2.5]), yaw=jnp.array(0.0)),
]


@float64()  # tight least-squares fits and long rollouts
def main(argv=None):
    parser = base_parser(__doc__, "results/dmp_reaching", quick=QUICK_TIME)
    args = parse_args(parser, argv)
    progress = Progress("dmp_reaching")
    key3, key8, key_start = jax.random.split(jax.random.key(args.seed), 3)
    dt = 0.01
    # --- 3-D reaching, Fig. 2 -------------------------------------------------------------
    times, positions = valve_reaching_demonstrations(key3, num_demos=6, num_dofs=3)
    config = DMPConfig(num_gaussians=20, kp_min=20.0, kp_max=200.0)
    model = fit_dmp(times, positions, config)
    steps = int(round(1.3 * float(model.duration) / dt))
    rollout_config = RolloutConfig(num_steps=steps, dt=dt)
    new_start = np.array([-0.75, 0.3, -0.15])
    reproduction = reproduce(model, new_start, rollout_config)
    mean = mean_demonstration(positions)
    aligned = int(round(float(model.duration) / dt))
    summary = {
        "reaching_3d": {
            "final_position_error_m": float(jnp.linalg.norm(reproduction.position[-1])),
            "path_error_to_mean_m": float(time_aligned_rmse(reproduction.position[:aligned], jnp.asarray(mean))),
            "demonstration_starts_reproduced": [
                float(time_aligned_rmse(reproduce(model, p[0], rollout_config).position[:aligned], jnp.asarray(p)))
                for p in positions],
        }
    }
    progress(f"3-D skill learned from 6 demonstrations; final error {summary['reaching_3d']['final_position_error_m']:.4f} m")
    # --- Fig. 5: retract mid-way -------------------------------------------------------------
    switch = int(0.4 * aligned)
    decision = np.concatenate([np.ones(switch), -np.ones(steps - switch)])
    retract = reproduce(model, new_start, rollout_config, decision=decision)
    first_attractor = np.asarray(equilibrium(model, 0.0))  # the mixture's first attractor
    summary["retract"] = {
        "switch_step": switch,
        "distance_at_switch_to_valve_m": float(jnp.linalg.norm(retract.position[switch])),
        "final_distance_to_first_attractor_m": float(np.linalg.norm(np.asarray(retract.position[-1]) - first_attractor)),
        "final_phase": float(retract.phase[-1]),
    }
    # --- Fig. 5 in closed loop: the RFDM reverses mid-way, then resumes ------------------------
    loop_config = closed_loop.WorldConfig(duration_s=FIG5_DURATION_S)
    loop = closed_loop.run_in_world(closed_loop.scripted_world(loop_config, [FIG5_EPISODE], new_start), model,
                                    rfdm2_untuned(), loop_config)
    summary["closed_loop_fig5"] = closed_loop_reversal(loop, loop_config)
    progress(f"closed-loop Fig. 5: reversed at t = {summary['closed_loop_fig5']['reversal_time_s']} s, reached at "
             f"t = {summary['closed_loop_fig5']['time_to_reach_s']} s")
    # --- gradient-based refinement through the rollout: pass a via point --------------------
    via_step = aligned // 2
    via_point = jnp.asarray(reproduction.position[via_step]) + jnp.array([0.0, 0.0, 0.05])
    loss = lambda m: via_point_error(m, jnp.asarray(new_start), via_step, via_point, rollout_config)  # noqa: E731
    refined, losses = jax.jit(lambda m: refine_attractors(m, loss, 60 if args.quick else 200, 5e-3))(model)
    refined_path = reproduce(refined, new_start, rollout_config)
    summary["via_point_refinement"] = {
        "via_point_miss_before_m": float(jnp.linalg.norm(reproduction.position[via_step] - via_point)),
        "via_point_miss_after_m": float(jnp.linalg.norm(refined_path.position[via_step] - via_point)),
        "final_error_after_m": float(jnp.linalg.norm(refined_path.position[-1])),
        "loss_first": float(losses[0]), "loss_last": float(losses[-1]),
    }
    progress(f"via point refined: miss {summary['via_point_refinement']['via_point_miss_before_m']:.4f} -> "
             f"{summary['via_point_refinement']['via_point_miss_after_m']:.4f} m")
    # --- 8 DoF, four valves --------------------------------------------------------------------
    times8, local8 = valve_reaching_demonstrations(key8, num_demos=3, num_dofs=8)
    config8 = DMPConfig(num_gaussians=20, kp_min=20.0, kp_max=200.0, angle_dims=POSE8_ANGLE_DIMS)
    model8 = fit_dmp(times8, local8, config8)
    steps8 = int(round(1.3 * float(model8.duration) / dt))
    config8_rollout = RolloutConfig(num_steps=steps8, dt=dt)
    world_paths, cases = [], []
    rng = np.random.default_rng(args.seed)
    for v, valve in enumerate(VALVES):
        start_world = np.array(pose8_from_frame(jnp.asarray(local8[v % 3][0]), valve))
        start_world[:3] += rng.uniform(-0.2, 0.2, 3)
        start_local = np.asarray(pose8_to_frame(jnp.asarray(start_world), valve))
        path_local = reproduce(model8, start_local, config8_rollout).position
        path_world = pose8_from_frame(path_local, valve)
        world_paths.append(np.asarray(path_world))
        end_error = np.array(path_local[-1] - model8.goal)
        end_error[list(POSE8_ANGLE_DIMS)] = np.angle(np.exp(1j * end_error[list(POSE8_ANGLE_DIMS)]))
        cases.append({
            "valve_position_m": [float(x) for x in valve.position],
            "end_effector_final_error_m": float(np.linalg.norm(np.asarray(path_world[-1, 4:7]) - np.asarray(valve.position))),
            "final_roll_error_rad": float(abs(end_error[7])),
            "final_state_error": float(np.linalg.norm(end_error)),
        })
    summary["auv_8dof"] = {"dofs": list(POSE8_NAMES), "valves": cases}
    write_json(args.out / "summary.json", summary)
    plot(args, positions, model, reproduction, retract, switch, refined_path, via_point, local8, world_paths)
    plot_closed_loop_fig5(args, positions, loop, loop_config)
    rows = [["3-D final error (m)", summary["reaching_3d"]["final_position_error_m"]],
            ["3-D path error to demo mean (m)", summary["reaching_3d"]["path_error_to_mean_m"]],
            ["retract: final distance to 1st attractor (m)", summary["retract"]["final_distance_to_first_attractor_m"]],
            ["closed loop (RFDM-2): reversed at / reached at (s)",
             f"{summary['closed_loop_fig5']['reversal_time_s']} / {summary['closed_loop_fig5']['time_to_reach_s']}"],
            ["via point miss before -> after (m)",
             f"{summary['via_point_refinement']['via_point_miss_before_m']:.4f} -> "
             f"{summary['via_point_refinement']['via_point_miss_after_m']:.4f}"]]
    rows += [[f"8-DoF valve {i + 1}: end-effector final error (m)", c["end_effector_final_error_m"]]
             for i, c in enumerate(cases)]
    print("DMP reaching (the papers report qualitative figures; 2014 paper: 80 % grasp success in the tank)\n"
          + format_table(["quantity", "vjax"], rows))
    return summary


def closed_loop_reversal(loop, config) -> dict:
    """When the RFDM reversed the reproduction (decision below -REVERSAL), how far back the phase went,
    and whether (and when) the arm resumed and reached the valve."""
    decision, phase = np.asarray(loop.decision), np.asarray(loop.trajectory.phase)
    metrics = jax.tree.map(np.asarray, closed_loop.loop_metrics(loop, config))
    back = decision < -REVERSAL
    first = int(np.argmax(back)) if back.any() else None
    return {
        "rfdm": "RFDM-2 of Table I (untuned), on the perceived inputs",
        "episode": dict(zip(("start_s", "duration_s", "amplitude_m", "frequency_hz", "axis"), FIG5_EPISODE)),
        "reversed": bool(back.any()),
        "reversal_time_s": None if first is None else round(float(loop.time_s[first]), 3),
        "phase_at_reversal": None if first is None else float(phase[first]),
        "largest_phase_after_reversal": None if first is None else float(phase[first:].max()),
        "reached": bool(metrics.reached),
        "time_to_reach_s": round(float(metrics.time_to_reach_s), 3) if bool(metrics.reached) else None,
        "collision_time_s": float(metrics.collision_time_s),
    }


def plot_closed_loop_fig5(args, positions, loop, config):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    for i, p in enumerate(positions):
        ax.plot(p[:, 0], p[:, 2], color="0.6", lw=1, label="demonstrations" if i == 0 else None)
    position, decision = np.asarray(loop.end_effector_m), np.asarray(loop.decision)
    for sign, color, label in ((1, "tab:red", "forward (r > 0)"), (-1, "tab:orange", "backward (r < 0)")):
        ax.plot(*np.where((decision * sign > 0)[:, None], position, np.nan)[:, [0, 2]].T, color=color, lw=2,
                label=label)
    ax.plot(0.0, 0.0, "y*", ms=14, label="valve (nominal)")
    ax.set_xlabel("x (valve frame, approach axis) [m]")
    ax.set_ylabel("z [m]")
    ax.legend(fontsize=8)
    t = np.asarray(loop.time_s)
    top, bottom = fig.add_subplot(2, 2, 2), fig.add_subplot(2, 2, 4)
    top.plot(t, decision, lw=1.5, label="decision r (RFDM output)")
    top.plot(t, np.asarray(loop.trajectory.phase), "--", lw=1, label="phase s")
    top.set_ylabel("r [-1, 1], s [0, 1]")
    top.legend(fontsize=8)
    bottom.plot(t, np.asarray(loop.distance_m), lw=1.5, label="end-effector to valve [m]")
    bottom.plot(t, np.asarray(loop.inputs)[:, 0], lw=1, label="perceived movement (input) [-]")
    bottom.plot(t, np.asarray(loop.valve_position_m)[:, FIG5_EPISODE[4]], lw=0.6, color="0.5",
                label="valve displacement [m]")
    bottom.set_xlabel("time [s]")
    bottom.set_ylabel("distance [m] / input [-]")
    bottom.legend(fontsize=7)
    fig.suptitle(f"Chapter Fig. 5 in closed loop: the untuned RFDM-2 (Table I; no tutor) reverses the reproduction "
                 f"when the valve oscillates ({FIG5_EPISODE[2]} m, {FIG5_EPISODE[3]} Hz from t = {FIG5_EPISODE[0]} s), "
                 "then resumes", fontsize=9)
    fig.tight_layout()
    save_figure(fig, args.out / "fig5_closed_loop.png", dpi=100)
    plt.close(fig)


def plot(args, positions, model, reproduction, retract, switch, refined_path, via_point, local8, world_paths):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    fig, ax = plt.subplots(figsize=(6, 5))
    for p in positions:
        ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1)
        ax.plot(p[0, 0], p[0, 1], "s", color="tab:green")
    for mu, k in zip(np.asarray(model.attractors), np.asarray(model.stiffness)):
        values, vectors = np.linalg.eigh(k[:2, :2])
        angle = np.degrees(np.arctan2(vectors[1, -1], vectors[0, -1]))
        scale = 0.002
        ax.add_patch(Ellipse(mu[:2], scale * np.sqrt(values[-1]), scale * np.sqrt(values[0]), angle=angle,
                             fill=False, color="0.3"))
    ax.plot(reproduction.position[:, 0], reproduction.position[:, 1], color="tab:red", lw=2, label="reproduction")
    ax.plot(refined_path.position[:, 0], refined_path.position[:, 1], "--", color="tab:purple", label="refined (via point)")
    ax.set_xlabel("x (valve frame) [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    ax.set_title("Fig. 2: demonstrations (blue), attractors (stiffness ellipses), reproduction", fontsize=8)
    save_figure(fig, args.out / "fig2_reaching.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 5))
    for p in positions:
        ax.plot(p[:, 0], p[:, 2], color="0.6", lw=1)
    ax.plot(retract.position[:switch, 0], retract.position[:switch, 2], color="tab:red", lw=2, label="approach")
    ax.plot(retract.position[switch:, 0], retract.position[switch:, 2], color="tab:orange", lw=2, label="retract")
    ax.plot(*np.asarray(equilibrium(model, 0.0))[[0, 2]], "k*", ms=12, label="first attractor")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.legend(fontsize=8)
    ax.set_title("Fig. 5: retracting mid-way on a scripted decision (1, then -1 from 40 % of the way)", fontsize=9)
    save_figure(fig, args.out / "fig5_retract.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4))
    dt = 0.01  # the rollout step of main()
    for v, (path, valve) in enumerate(zip(world_paths, VALVES)):
        color = f"C{v}"
        label = f"valve {v + 1} at ({', '.join(f'{float(x):g}' for x in valve.position)}) m"
        axes[0].plot(path[:, 0], path[:, 1], lw=1.5, color=color, label=label)
        axes[0].plot(path[:, 4], path[:, 5], "--", lw=1, color=color)
        axes[1].plot(path[:, 1], path[:, 2], lw=1.5, color=color)
        axes[1].plot(path[:, 5], path[:, 6], "--", lw=1, color=color)
        axes[1].plot(float(valve.position[1]), float(valve.position[2]), "x", color=color, ms=8)
        axes[2].plot(np.arange(path.shape[0]) * dt, path[:, 7], lw=1, color=color)
    axes[0].set_title("top view: AUV (solid), end-effector (dashed)", fontsize=9)
    axes[0].set_xlabel("north x [m]")
    axes[0].set_ylabel("east y [m]")
    axes[0].legend(fontsize=7)
    axes[1].set_title("panel view: AUV (solid), end-effector (dashed), valves (x)", fontsize=9)
    axes[1].set_xlabel("east y [m]")
    axes[1].set_ylabel("depth z [m] (down)")
    axes[1].invert_yaxis()
    axes[2].set_title("end-effector roll", fontsize=9)
    axes[2].set_xlabel("time [s]")
    axes[2].set_ylabel("roll [rad]")
    fig.suptitle("8-DoF reproduction (AUV x, y, z, yaw + end-effector x, y, z, roll) for four valves, one DMP "
                 "learned in the valve frame (Carrera et al. 2014)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, args.out / "auv8dof.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(cli(main))
