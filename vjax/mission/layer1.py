"""Layer 1: the 8-DoF valve-turning skill learned from tele-operation demonstrations made in the MJX
world (Carrera et al. 2014 §III: vehicle x, y, z, yaw and end-effector x, y, z, roll in the valve frame,
eq. 8-10; udg_pandora's 3 demonstrations, 20 states).

The scripted tele-operator (documented, [EST]): from a start drawn around the NED origin (std
``start_std_m`` per axis, ``start_yaw_std`` in yaw) it moves the vehicle's set-point along a minimum-jerk
path to the pre-contact pose in front of the valve (the tip ``standoff_m`` short of the handle centre,
the arm in :data:`vjax.mission.plant.GRASP_ARM`, the gripper along the panel normal) and moves the arm's
joint targets from folded to that pose over the same time, with operator jitter: a smooth random offset
(two sinusoids with random phases, ``jitter_m`` [m] on the set-point, ``jitter_rad`` on the joints) and a
random duration (+-15 %). The world's actual vehicle pose and tip position are recorded every control
step and expressed in the valve frame (:mod:`vjax.dmp.frames`); the DMP is fitted to them.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from vjax import arm
from vjax.dmp.frames import TargetFrame, pose8_to_frame
from vjax.dmp.model import DMPConfig, fit_dmp, wrap_angle
from vjax.mission import execution, plant
from vjax.validation import check_int, check_key, check_range, check_real, check_shape


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Static settings of the tele-operation demonstrations (module docstring)."""

    num_demos: int = 3
    duration_s: float = 14.0
    settle_s: float = 2.0
    standoff_m: float = 0.05
    start_std_m: float = 0.08
    start_yaw_std: float = 0.05
    jitter_m: float = 0.02
    jitter_rad: float = 0.03
    valve: int = 1
    timestep: float = 0.01
    substeps: int = 5

    def __post_init__(self):
        check_int("num_demos", self.num_demos, 1)
        for name in ("duration_s", "timestep"):
            check_real(name, getattr(self, name), 0.0, None, lo_open=True)
        check_int("substeps", self.substeps, 1)


def grasp_pose_offset():
    """The tip in the body frame (FRD) [m] with the arm at GRASP_ARM (2014 eq. 11's kinematics)."""
    with jax.ensure_compile_time_eval():
        p = arm._kinematics(jnp.asarray(plant.GRASP_ARM, jnp.float32), float(arm.GRIPPER_LENGTH))[:3, 3]
    return np.asarray(p, float)


def final_pose_valve_frame(standoff_m: float) -> np.ndarray:
    """``(8,)`` the demonstrations' end pose in the valve frame: vehicle (x, y, z, yaw), tip (x, y, z), roll."""
    tip = np.array([-standoff_m, 0.0, 0.0])
    return np.concatenate([tip - grasp_pose_offset(), [0.0], tip, [0.0]])


def yaw_lever_m() -> float:
    """[m/rad] the tip's horizontal distance from the vehicle's origin with the arm at GRASP_ARM: a yaw error
    of e rad moves the tip sideways by about this times e (the length scale of :func:`tracking_error`)."""
    return float(np.linalg.norm(grasp_pose_offset()[:2]))


def tracking_error(reference, pose, lever_m):
    """``(7,)`` [m] the executed 8-DoF ``pose`` minus the DMP's ``reference`` (both ``(8,)``, valve frame,
    :func:`final_pose_valve_frame`'s layout): vehicle x, y, z [m], the wrapped yaw error times ``lever_m``
    [m/rad] (:func:`yaw_lever_m`: the tip's sideways displacement it causes), tip x, y, z [m]. The wrist roll is
    left out (the roll servo tracks its reference; it is not a motion of the vehicle). The error of Ijspeert et
    al. 2013's phase stopping (§3.2; :func:`vjax.mission.layer2.phase_stop`)."""
    check_shape("reference", reference, (8,), "the DMP's 8-DoF pose")
    check_shape("pose", pose, (8,), "the executed 8-DoF pose")
    check_range("lever_m", lever_m, 0.0, None, lo_open=True)
    d = pose - reference
    return jnp.concatenate([d[:3], lever_m * wrap_angle(d[3:4]), d[4:7]])


def _min_jerk(u):
    u = jnp.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u ** 2)


def observe_pose8(ix: plant.Indices, world, state, frame: TargetFrame):
    """``(8,)`` the world's vehicle pose and tip position + wrist roll in the valve ``frame``."""
    eta = state.observation[:6]
    q = state.observation[12:16]
    tip = plant.tip_ned(ix, state.data)
    pose = jnp.concatenate([eta[:3], eta[5:6], tip, q[3:4]])
    return pose8_to_frame(pose, frame)


def _record(world, config: DemoConfig, key):
    ix = plant.Indices(world)
    gains = execution.Gains()
    dt = world.dt
    steps = int(round((config.duration_s + config.settle_s) / dt))
    handle = jnp.asarray(plant.valve_handles_ned(world)[config.valve], jnp.float32)
    frame = TargetFrame(position=handle, yaw=jnp.zeros((), jnp.float32))
    k = jax.random.split(key, 5)
    start = jnp.concatenate([config.start_std_m * jax.random.normal(k[0], (3,)), jnp.zeros(2),
                             config.start_yaw_std * jax.random.normal(k[1], (1,))])
    duration = config.duration_s * (1.0 + 0.15 * (2 * jax.random.uniform(k[2], ()) - 1))
    phases = 2 * np.pi * jax.random.uniform(k[3], (2, 7))
    final = jnp.asarray(final_pose_valve_frame(config.standoff_m), jnp.float32)
    vehicle_goal = final[:3] + handle
    folded = jnp.asarray(world.config.folded_arm, jnp.float32)
    grasp = jnp.asarray(plant.GRASP_ARM, jnp.float32)
    state = world.reset(key)
    state = state.replace(data=jax.tree.map(lambda a, b: b.astype(a.dtype) if hasattr(b, "astype") else b,
                                            state.data, world.initial_data(eta=start)))
    state = world.step(state, jnp.concatenate([jnp.zeros(5), folded]))

    def body(carry, i):
        state, integral = carry
        t = i * dt
        u = _min_jerk(t / duration)
        fade = jnp.sin(np.pi * jnp.clip(t / duration, 0.0, 1.0))
        jit = fade * (jnp.sin(2 * np.pi * 0.15 * t + phases[0]) + jnp.sin(2 * np.pi * 0.4 * t + phases[1])) / 2
        target = start[:3] + u * (vehicle_goal - start[:3]) + config.jitter_m * jit[:3]
        yaw = start[5] * (1 - u) + config.jitter_rad * jit[3]
        eta, nu = state.observation[:6], state.observation[6:12]
        integral, wrench = execution.vehicle_wrench(gains, integral, eta, nu, jnp.concatenate([target, yaw[None]]),
                                                    dt=dt)
        thrust = execution.allocate(world.vehicle.configuration, wrench, state.params.health, False)
        joints = folded + u * (grasp - folded) + config.jitter_rad * jnp.concatenate([jit[4:7], jnp.zeros(1)])
        joints = jnp.clip(joints, jnp.asarray(arm.LOWER, jnp.float32), jnp.asarray(arm.UPPER, jnp.float32))
        state = world.step(state, jnp.concatenate([thrust, joints]))
        return (state, integral), observe_pose8(ix, world, state, frame)

    _, poses = jax.lax.scan(body, (state, jnp.zeros(4)), jnp.arange(steps))
    return poses


def record_demonstrations(key, config: DemoConfig = DemoConfig()):
    """``(times (T,), poses (M, T, 8))``: M tele-operated demonstrations recorded in the MJX world (one
    vmapped, jitted call). Raises ``ValueError`` for a bad key or config."""
    check_key("key", key)
    world = plant.make_world(config.timestep, config.substeps)
    keys = jax.random.split(key, config.num_demos)
    poses = jax.jit(jax.vmap(lambda k: _record(world, config, k)))(keys)
    poses = np.asarray(poses)
    if not np.all(np.isfinite(poses)):
        raise ValueError("record_demonstrations: a demonstration diverged (non-finite poses)")
    times = np.arange(poses.shape[1]) * world.dt
    return times, poses


def learn_skill(key, config: DemoConfig = DemoConfig(), dmp: DMPConfig | None = None):
    """Record ``config.num_demos`` demonstrations and fit the 8-DoF DMP (angles: vehicle yaw, wrist roll).
    Returns ``(model, times, poses)``."""
    if config.num_demos < 3:
        raise ValueError(f"config.num_demos: expected >= 3 demonstrations (issue 12), got {config.num_demos}")
    times, poses = record_demonstrations(key, config)
    dmp = DMPConfig(num_gaussians=20, angle_dims=(3, 7)) if dmp is None else dmp
    model = fit_dmp([times] * len(poses), [p for p in poses], dmp)
    return model, times, poses


DEMONSTRATIONS_FILE = __file__.rsplit("/", 1)[0] + "/demonstrations.npz"


def recorded_skill(path: str = DEMONSTRATIONS_FILE, dmp: DMPConfig | None = None):
    """The 8-DoF DMP fitted to the demonstrations stored by :func:`record_demonstrations` (``DemoConfig()``,
    key 0; written by ``python -m vjax.mission.layer1``), so tests and quick runs need not re-record them.
    Returns ``(model, times, poses)``."""
    data = np.load(path)
    times, poses = data["times"], data["poses"]
    dmp = DMPConfig(num_gaussians=20, angle_dims=(3, 7)) if dmp is None else dmp
    return fit_dmp([times] * len(poses), [p for p in poses], dmp), times, poses


if __name__ == "__main__":
    _times, _poses = record_demonstrations(jax.random.PRNGKey(0), DemoConfig())
    np.savez_compressed(DEMONSTRATIONS_FILE, times=_times, poses=_poses.astype(np.float32))
