"""Is the MJX I-AUV world right? The checks of tests/test_sim.py as numbers a user can read.

The world (vjax.sim: Girona 500 with its ECA 5E Micro arm folded and locked, Fossen hydrodynamics in
the MJX step, added mass in MuJoCo's mass matrix; Kormushev et al., "Robot Learning for Persistent
Autonomy" §4) against the pure-JAX Fossen model (vjax.auv, eq. 6; Fossen 2011, §10.3):

* ``added_mass_static_error``: a vehicle at rest under a body wrench accelerates at
  (M_RB + M_A)^-1 tau; the largest difference [m/s^2, rad/s^2] over both parameter sets (COLA2 and the
  geometric estimate) and a tilted pose.
* ``fossen_agreement``: random thruster command sequences (held 2 s, +-60 N) with an ocean current and
  reduced thruster health, simulated by MJX and by vjax.auv (semi-implicit Euler at the same dt, and
  RK4 at dt / 4 as the converged reference), at several dt: the largest position [m] and attitude
  [rad] differences over the run (``max_position_error_m`` at the smallest dt; per dt under
  ``by_dt``). Both integrators are first order, so the differences halve with dt.
* ``restoring``: the small-angle roll frequency of a tilted, neutrally buoyant, undamped vehicle vs
  sqrt(W BG / (I + A)) (geometric set), and the rise speed of the buoyant vehicle (COLA2 set) vs the
  analytic terminal speed of d_l w + d_q w^2 = B - W.

Writes OUT/summary.json. ``--render`` also draws the first command sequence's episode at the smallest dt
(10 frames per simulated second, a camera tracking the vehicle; vjax.sim.render) to OUT/frames/*.png, to
OUT/episode.mp4 when imageio with its ffmpeg plugin is installed (else PNG frames only, said in the summary
and the progress lines), and the whole world (arm, panel) at its start pose to OUT/world.png. Rendering
needs OpenGL: MUJOCO_GL=egl is set here when MUJOCO_GL is unset and there is no display; without a GL
context the summary's ``render.error`` says why and the rest of the run is unaffected. ``--quick`` (under 3 minutes on a 2-core CPU): the vehicle without its arm
(the same physics; the arm's bodies only make MJX compile longer), 10 s, 3 sequences, dt 2e-3 and
1e-3 s. The full run: the locked arm, 20 s, 10 sequences, dt 2e-3, 1e-3 and 5e-4 s.

    python -m experiments.mjx_world --quick [--render]
    python -m vjax.sim --out /tmp/iauv.xml && python -m mujoco.viewer --mjcf=/tmp/iauv.xml
"""

from __future__ import annotations

import os
import sys
import time

if "--render" in sys.argv[1:] and not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # MuJoCo reads it when first imported (below): headless OpenGL

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from experiments.common import Progress, base_parser, cli, float64, format_table, parse_args
from vjax.auv import fossen, integrators
from vjax.auv.params import GRAVITY, cola2_params, geometric_added_mass_params, rigid_body_mass_matrix
from vjax.io import write_json
from vjax.sim import frames, hydro, mjcf
from vjax.sim.env import World

CURRENT = (0.2, -0.1, 0.05)  # [m/s] NED
HEALTH = (1.0, 0.7, 1.0, 1.0, 0.5)
HOLD_S = 2.0


def static_error(world: World) -> float:
    """Largest |nu' - (M_RB + M_A)^-1 tau| of a tilted vehicle at rest (neutral, CB = CG), both sets."""
    tau = jnp.array([10.0, -20.0, 30.0, 5.0, -7.0, 9.0])
    forward = jax.jit(lambda d, p, q: hydro.forward(world.model, d, world.layout,
                                                     hydro.vehicle_params(world.vehicle, p), p, jnp.zeros(5), q))
    worst = 0.0
    for make in (cola2_params, geometric_added_mass_params):
        added = make(jnp.float64).added_mass
        p = world.default_params(added_mass=added, buoyancy_n=world.vehicle.mass_kg * GRAVITY,
                                 cob_m=world.vehicle.cog_m)
        d = world.initial_data(eta=jnp.array([1.0, 2.0, 3.0, 0.3, -0.2, 0.7]))
        j = frames.velocity_jacobian(d.qpos[3:7])
        d = forward(d, p, jnp.zeros(world.mj_model.nv).at[:6].set(j.T @ tau))
        expected = jnp.linalg.solve(rigid_body_mass_matrix(world.vehicle) + added, tau)
        worst = max(worst, float(jnp.max(jnp.abs(j @ d.qacc[:6] - expected))))
    return worst


def commands(seed: int, sequences: int, steps: int, dt: float) -> jnp.ndarray:
    rng = np.random.default_rng(seed)
    hold = max(1, int(round(HOLD_S / dt)))
    values = rng.uniform(-60.0, 60.0, size=(sequences, steps // hold + 1, 5))
    return jnp.asarray(np.repeat(values, hold, axis=1)[:, :steps])


def reference(vehicle, command, dt: float, steps: int, integrator: str, substeps: int = 1):
    config = integrators.SimulationConfig(dt=dt / substeps, num_steps=steps * substeps, integrator=integrator)
    controller = lambda k, v, t: (k + 1, command[k // substeps])  # noqa: E731
    states, _ = integrators.simulate(vehicle, integrators.initial_state(dtype=jnp.float64), controller,
                                     jnp.asarray(0), jnp.asarray(HEALTH), config, jnp.asarray(CURRENT))
    return states.eta[substeps - 1::substeps]


_reference = jax.jit(reference, static_argnums=(2, 3, 4, 5))


def errors(qpos, eta) -> tuple[float, float]:
    position = frames.vec_mj_to_ned(qpos[..., :3])
    rotation = jax.vmap(jax.vmap(frames.qpos_rotation_ned))(qpos)
    expected = jax.vmap(jax.vmap(lambda e: fossen.rotation_matrix(e[3], e[4], e[5])))(eta)
    rel = jnp.einsum("...ji,...jk->...ik", rotation, expected)
    angle = jnp.arccos(jnp.clip((jnp.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0))
    return float(jnp.max(jnp.abs(position - eta[..., :3]))), float(jnp.max(angle))


def agreement(arm: str, dt: float, duration: float, sequences: int, seed: int, progress) -> dict:
    world = World(cola2_params(jnp.float64), mjcf.WorldConfig(arm=arm, panel=False, timestep=dt))
    steps = int(round(duration / dt))
    table = commands(seed, sequences, steps, dt)
    sets = [(geometric_added_mass_params if i % 2 == 0 else cola2_params)(jnp.float64) for i in range(sequences)]
    states = [world.reset(jax.random.PRNGKey(0), world.default_params(
        added_mass=v.added_mass, current_ned=jnp.asarray(CURRENT), health=jnp.asarray(HEALTH),
        arm_drag=jnp.zeros(world.layout.arm_bodies.size))) for v in sets]
    states = jax.tree.map(lambda *x: jnp.stack(x), *states)
    start = time.perf_counter()
    qpos = jax.jit(jax.vmap(lambda s, a: world.rollout(s, a)[1]["qpos"]))(states, table)
    qpos.block_until_ready()
    mjx_s = time.perf_counter() - start
    euler = jnp.stack([_reference(v, c, dt, steps, "semi_implicit_euler", 1) for v, c in zip(sets, table)])
    rk4 = jnp.stack([_reference(v, c, dt, steps, "rk4", 4) for v, c in zip(sets, table)])
    pos_e, ang_e = errors(qpos, euler)
    pos_r, ang_r = errors(qpos, rk4)
    progress(f"dt {dt:g} s: vs vjax.auv semi-implicit Euler {pos_e:.2e} m / {ang_e:.2e} rad, vs RK4 "
             f"{pos_r:.2e} m / {ang_r:.2e} rad ({mjx_s:.1f} s for MJX, compile included)")
    return {"dt_s": dt, "max_position_error_m": pos_e, "max_angle_error_rad": ang_e,
            "max_position_error_vs_rk4_m": pos_r, "max_angle_error_vs_rk4_rad": ang_r,
            "distance_travelled_max_m": float(jnp.max(jnp.linalg.norm(euler[:, -1, :3], axis=-1))),
            "attitude_max_rad": float(jnp.max(jnp.abs(euler[..., 3:5]))), "mjx_wall_s": mjx_s,
            "_episode": (world.mj_model, np.asarray(qpos[0]))}


def restoring(arm: str, dt: float, duration: float) -> dict:
    world = World(cola2_params(jnp.float64), mjcf.WorldConfig(arm=arm, panel=False, timestep=dt))
    steps = int(round(duration / dt))
    weight = float(world.vehicle.mass_kg) * GRAVITY
    added = geometric_added_mass_params(jnp.float64).added_mass
    neutral = world.default_params(added_mass=added, buoyancy_n=weight, linear_damping=jnp.zeros(6),
                                   quadratic_damping=jnp.zeros(6), arm_drag=jnp.zeros(world.layout.arm_bodies.size))
    tilted = world.reset(jax.random.PRNGKey(0), neutral)
    tilted = tilted.replace(data=world.initial_data(eta=jnp.array([0.0, 0, 0, 0.05, 0, 0])))
    # The rise with COLA2's heave added mass (time constant (m + A)/(d_l + 2 d_q w) = 1.2 s: settled in 10 s).
    rising = world.reset(jax.random.PRNGKey(0), world.default_params(added_mass=cola2_params(jnp.float64).added_mass))
    states = jax.tree.map(lambda *x: jnp.stack(x), tilted, rising)
    qpos = jax.jit(jax.vmap(lambda s, a: world.rollout(s, a)[1]["qpos"]))(states, jnp.zeros((2, steps, 5)))
    t = dt * np.arange(1, steps + 1)
    roll = np.asarray(jax.vmap(frames.qpos_to_eta)(qpos[0]))[:, 3]
    i = np.nonzero(np.sign(roll[:-1]) != np.sign(roll[1:]))[0]
    crossings = t[i] - roll[i] * (t[i + 1] - t[i]) / (roll[i + 1] - roll[i])
    omega = np.pi * (len(crossings) - 1) / (crossings[-1] - crossings[0])
    bg = -float(world.vehicle.cob_m[2])
    analytic = np.sqrt(weight * bg / (float(world.vehicle.inertia_kgm2[0, 0]) + float(added[3, 3])))
    excess = float(world.vehicle.buoyancy_n) - weight
    d_l, d_q = float(world.vehicle.linear_damping[2]), float(world.vehicle.quadratic_damping[2])
    terminal = (-d_l + np.sqrt(d_l ** 2 + 4 * d_q * excess)) / (2 * d_q)
    z = np.asarray(qpos[1, :, 2])
    speed = (z[-1] - z[-11]) / (10 * dt)
    return {"roll_frequency_rad_s": float(omega), "roll_frequency_analytic_rad_s": float(analytic),
            "roll_frequency_relative_error": float(abs(omega / analytic - 1)),
            "rise_speed_m_s": float(speed), "rise_speed_analytic_m_s": float(terminal),
            "rise_speed_relative_error": float(abs(speed / terminal - 1))}


def render_outputs(out, model, qpos, dt: float, progress) -> dict:
    """PNG frames (and an MP4 where imageio can write one) of an episode ``qpos (T, nq)`` at 10 frames per
    simulated second, and a still of the whole world; ``{"error": ...}`` where no GL context exists."""
    import matplotlib.image

    from vjax.sim import render

    stride = max(1, int(round(0.1 / dt)))
    try:
        frames = render.render_episode(model, qpos[stride - 1::stride])
        whole = mujoco.MjModel.from_xml_string(mjcf.build_mjcf())
        pose = whole.qpos0.copy()
        for name, angle in zip(mjcf.JOINT_NAMES, mjcf.WorldConfig().folded_arm):
            pose[whole.jnt_qposadr[whole.joint(name).id]] = angle
        camera = render.tracking_camera(whole, distance=4.5, azimuth=150.0, elevation=-15.0)
        camera.type, camera.lookat[:] = mujoco.mjtCamera.mjCAMERA_FREE, (1.0, 0.0, -0.3)  # vehicle and panel
        still = render.render_episode(whole, pose[None], height=480, width=640, camera=camera)[0]
    except render.RenderUnavailable as error:
        progress(f"render: skipped ({error})")
        return {"error": str(error)}
    folder = out / "frames"
    folder.mkdir(parents=True, exist_ok=True)
    for k, frame in enumerate(frames):
        matplotlib.image.imsave(folder / f"frame_{k:04d}.png", frame)
    matplotlib.image.imsave(out / "world.png", still)
    result = {"frames": len(frames), "frame_folder": "frames", "frames_per_simulated_s": 1 / (stride * dt),
              "world_still": "world.png", "mp4": None}
    try:
        import imageio.v2 as imageio

        imageio.mimwrite(out / "episode.mp4", list(frames), fps=10)
        result["mp4"] = "episode.mp4"
    except Exception as error:  # noqa: BLE001 (no imageio, or no ffmpeg plugin: PNG frames only)
        result["mp4_note"] = f"no MP4 (PNG frames only): {type(error).__name__}: {error}"
    progress(f"render: {len(frames)} frames under {folder}" + ("" if result["mp4"] else f"; {result['mp4_note']}"))
    return result


def main(argv=None):
    parser = base_parser(__doc__, "results/mjx_world", quick="under 3 minutes on a 2-core CPU")
    parser.add_argument("--render", action="store_true",
                        help="also write PNG frames (and an MP4 with imageio) of one episode and a still of the world")
    args = parse_args(parser, argv)
    progress = Progress("mjx_world")
    arm, duration, sequences = ("none", 10.0, 3) if args.quick else ("locked", 20.0, 10)
    steps_dt = (2e-3, 1e-3) if args.quick else (2e-3, 1e-3, 5e-4)
    total = time.perf_counter()
    with float64():
        progress("static check: a vehicle at rest under a wrench (compiles the world's forward)")
        static = static_error(World(cola2_params(jnp.float64), mjcf.WorldConfig(arm=arm, panel=False)))
        progress(f"added_mass_static_error {static:.2e}")
        by_dt = [agreement(arm, dt, duration, sequences, args.seed, progress) for dt in steps_dt]
        progress("restoring: roll oscillation and free rise")
        hydrostatics = restoring(arm, steps_dt[-1], duration)
    model, episode = by_dt[-1]["_episode"]
    for row in by_dt:
        del row["_episode"]
    rendering = render_outputs(args.out, model, episode, steps_dt[-1], progress) if args.render else None
    finest = by_dt[-1]
    summary = {
        "world": {"arm": arm, "panel": False, "duration_s": duration, "sequences": sequences,
                  "current_ned_m_s": list(CURRENT), "health": list(HEALTH), "command_hold_s": HOLD_S,
                  "command_range_n": [-60.0, 60.0]},
        "added_mass_static_error": static,
        "fossen_agreement": {"dt_s": finest["dt_s"], "max_position_error_m": finest["max_position_error_m"],
                             "max_angle_error_rad": finest["max_angle_error_rad"],
                             "max_position_error_vs_rk4_m": finest["max_position_error_vs_rk4_m"],
                             "order_estimate": float(np.log2(by_dt[-2]["max_position_error_m"]
                                                             / by_dt[-1]["max_position_error_m"])),
                             "by_dt": by_dt},
        "restoring": hydrostatics,
        "wall_s": time.perf_counter() - total,
    }
    if rendering is not None:
        summary["render"] = rendering
    write_json(args.out / "summary.json", summary)
    rows = [[f"{r['dt_s']:g}", r["max_position_error_m"], r["max_angle_error_rad"], r["max_position_error_vs_rk4_m"],
             r["max_angle_error_vs_rk4_rad"]] for r in by_dt]
    print(f"MJX world (arm: {arm}) vs vjax.auv over {duration:g} s, {sequences} command sequences, with current\n"
          + format_table(["dt [s]", "pos err [m]", "angle err [rad]", "pos vs RK4 [m]", "angle vs RK4 [rad]"], rows,
                         "{:.2e}")
          + f"\nadded_mass_static_error {static:.2e}; roll frequency error "
            f"{hydrostatics['roll_frequency_relative_error']:.1e}, rise speed error "
            f"{hydrostatics['rise_speed_relative_error']:.1e}; summary: {args.out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(cli(main))
