"""Reaching a valve handle with the end-effector of the MJX I-AUV (vehicle and arm together): a
parametrised feedback policy, one episode as a ``lax.scan`` (jit/vmap over policies and worlds), and
an objective for :mod:`vjax.optim`.

The task is the reaching phase of Carrera et al., "An Intervention-AUV learns how to perform an
underwater valve turning" (OCEANS 2014): the 8 DoF of §III-F (vehicle x, y, z, yaw and end-effector
x, y, z, roll, all referred to the valve), the manipulator commanded by the pseudo-inverse Jacobian of
eq. 11 (:func:`vjax.arm.joint_velocity`, end-effector velocity minus vehicle velocity), and the F/T
sensor deciding that the end-effector touches the handle (§III-C, "the F/T sensor is used to verify
that the end-effector is touching the valve handle"). Here it runs in the MJX world of
:mod:`vjax.sim.env` under an ocean current and with a thruster at reduced health, and the policy's
parameters are searched as in the fault recovery of Kormushev et al., "Robot Learning for Persistent
Autonomy" §4 (model-based direct policy search: a population of parameter vectors, each scored by an
episode).

**The policy** (:func:`policy_action`; parameters ``theta (NUM_PARAMETERS,)`` in the box [-1, 1],
mapped to physical values by :func:`decode`). A 2014-style reaching skill written as feedback, so that
every parameter has a meaning a researcher can read and the search starts from a working controller
rather than from noise (a time-Fourier open-loop policy, as in fault recovery, would have to rediscover
station keeping against the current from scratch, and would not transfer between valves):

* *vehicle (4 DoF, x y z yaw)*: a PD station keeper towards a stand-off pose (the vehicle origin at
  the seen handle position plus a learned offset in the valve frame, and a learned yaw), with learned
  gains, plus a model-based feed-forward (the nominal vehicle's net buoyancy B - W, as COLA2's velocity
  controller adds an open-loop model term to its PID, 2014 §III-E) and a learned constant force (it can
  absorb the current's drag). The body wrench (X, Y, Z, N, with zero pitch moment) is allocated to the
  5 thrusters by the inverse of the configuration matrix's X, Y, Z, M, N rows. The allocation does not
  know the thruster's reduced health: the search has to find gains and offsets that work with it.
* *arm (4 DoF)*: the end-effector is driven towards the seen handle plus a learned aim offset, at the
  Cartesian velocity ``k_arm (p_aim - p_tip)`` (norm capped at ``arm_speed_max``), through eq. 11 with
  the vehicle's measured velocity subtracted and the ECA's joint limits (:func:`vjax.arm.joint_velocity`);
  the wrist roll goes to ``roll_target``. The arm waits folded until a learned start time (the 2014
  demonstrations first keep the vehicle at the inspection pose, then move arm and vehicle together).
  The joint rates are realised through the MJCF's position servos as targets ``q + qdot kv/kp`` (the
  servo's velocity under a position error: kp (ctrl - q) = kv qdot), so a push against the handle is
  bounded by the aim offset and the gain instead of growing with an integrated set point.

The handle position the policy sees is the true one plus a per-world detection error
(:attr:`ReachScenario.handle_error_m`): the 2014 paper names "errors in the alignment between the
valve and the end-effector, due to detection error in the visual systems" as its main cause of failure.

**The episode** (:func:`reach_episode`): ``horizon_s`` of control steps of ``world.substeps`` MuJoCo
steps each (:meth:`vjax.sim.env.World.physics_step`, the env's own step); every MuJoCo step the
end-effector-handle contact force (MJX's constraint force of that contact pair, the normal component,
``mujoco.mjx`` ``contact_force``), the F/T reading (:meth:`World.ft_reading`), the surface gap between
the end-effector sphere and the handle capsule and the hull's clearance from the panel are recorded.
Outputs (:class:`ReachResult`): final tip distance, contact flag, peak forces, success, cost.

* **contact**: the normal force of the end-effector-handle contact reaches ``contact_threshold_n``
  (1 N: the PANDORA reproducer declares contact on a F/T jump of at least 1 N, udg_pandora
  ``learning_reproductor_action_v3.py``, docs/reference/mjx_hydrodynamics.md).
* **the F/T force measure**: the F/T sensor's force (``ft_reading``, 3 channels) through a first-order
  low-pass filter of time constant ``ft_filter_tau_s`` = 0.2 s, run at every MuJoCo step (weight
  w = 1 - exp(-dt / tau) per step, :func:`lowpass_weight`), and its magnitude: ``max_ft_filtered_n``
  is the peak over the episode of |filtered F|. Why filtered: the end-effector meets the handle as a
  rigid MuJoCo contact, whose force rises within one or two MuJoCo steps (the constraint's time constant,
  solref 0.02 s) to 100-190 N and oscillates as the stiff contact, the arm's position servos and the
  vehicle's controller react; the height of the first steps' spike is set by solref and the time step
  (the contact solver), not by the real gripper's and valve's compliance, while the impulse exchanged
  and a push sustained over a longer time are physical. The chapter's reactive decision maker reads the
  F/T sensor as a normalised, smoothed force (Kormushev et al., "Robot Learning for Persistent Autonomy"
  eq. 3: gamma = (|F| + beta |T|) / F_max, F_max = 30 N; vjax.mission smooths the same input with weight
  0.2 per 0.05 s step, a time constant of 0.22 s), so the limit is applied to the force such a filter
  passes: a 20 ms spike of height H reads as H (1 - exp(-0.1)) ~ 0.1 H, a push held for more than a few
  tau reads in full (a hand-set policy that drives the end-effector into the bar at the arm's full servo
  stiffness holds 35-100 N for 0.25 s and reads 46-65 N: a failure). The raw peak is reported beside it
  (``max_ft_force_n``), never used for success.
* **success** = contact on the target handle, with the peak low-passed F/T force over the whole
  episode below ``force_limit_n`` (30 N: F_max of the chapter's force/torque input, eq. 3, "the
  maximum threshold"; also the surge force the PANDORA reproducer pushes the valve with once contact is
  declared, udg_pandora ``learning_reproductor_action_v3.py``), the hull never past the panel plane
  (hull-panel contact is not modelled in the world: only the end-effector has contact pairs,
  :mod:`vjax.sim.mjcf`, so a hull through the panel is a failure by definition here) and a finite
  episode. Unlike the paper's reproducer, which stops at the first contact, the episode runs to the
  horizon, so a policy that keeps pushing past the force limit fails.
* **cost** (minimised; [m] plus dimensionless penalties): mean positive gap over the last
  ``hold_s`` seconds + ``miss_penalty`` without contact + ``force_weight`` relu(F_filtered_peak /
  F_limit - 1) + ``clearance_weight`` relu(-clearance) [1/m]; ``nonfinite_cost`` for a non-finite
  episode.

Frames: NED world, FRD body (as vjax.auv); MuJoCo quantities are converted by :mod:`vjax.sim.frames`.
The panel faces south (its normal is -north, :mod:`vjax.sim.mjcf`), so the valve frame's axes are the
NED axes and offsets "in the valve frame" are NED offsets from the handle.

**Batches**: :func:`batch_episodes` (every policy ``(P, D)`` in every world ``(W,)``: ``(P, W)``),
:func:`paired_episodes` (policy i in world i: ``(N,)``, the form one compiled program can serve a search
and an evaluation with) and :func:`reach_objective` (the mean cost over worlds, for :mod:`vjax.optim`).

Input checks (:mod:`vjax.validation`): the world must have the actuated arm and the panel; shapes of
``theta``, the parameters and the scenario always, values (finite, in the box, valve index, start pose)
where concrete; ``ValueError`` naming the argument.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx
from mujoco.mjx._src import support as mjx_support

from vjax import arm, validation
from vjax.auv import fossen
from vjax.auv.params import GRAVITY
from vjax.numerics import matmul
from vjax.sim import frames, mjcf
from vjax.sim.env import World
from vjax.sim.hydro import WorldParams

PARAMETER_NAMES = (
    "standoff_north", "standoff_east", "standoff_down",  # vehicle origin - handle [m], valve (= NED) axes
    "yaw",  # desired yaw [rad] (0: facing the panel)
    "log_kp_position", "log_kd_position", "log_kp_yaw", "log_kd_yaw",  # PD gains (log scale)
    "force_north", "force_east", "force_down",  # constant force [N], NED, added to the feed-forward
    "aim_north", "aim_east", "aim_down",  # end-effector aim point - seen handle [m]
    "log_arm_gain",  # Cartesian gain of the arm [1/s] (log scale)
    "arm_start",  # when the arm starts moving [s]
)
NUM_PARAMETERS = len(PARAMETER_NAMES)
BOUNDS = (-1.0, 1.0)  # the search box of every parameter (decode maps it to physical values)
# Thruster allocation: the rows of the configuration matrix that the wrench (X, Y, Z, M, N) uses.
ALLOCATION_ROWS = (0, 1, 2, 4, 5)
HULL_GEOMS = ("hull_port", "hull_starboard", "hull_lower")


@dataclasses.dataclass(frozen=True)
class ReachConfig:
    """Static settings of the reaching task and of the policy's parameter map.

    Episode: ``horizon_s`` [s] (a whole number of the world's control periods), ``hold_s`` [s] the final
    window of the cost, ``contact_threshold_n`` [N], ``force_limit_n`` [N] applied to the F/T force
    low-passed with time constant ``ft_filter_tau_s`` [s] (module docstring).
    Policy map (:func:`decode`; theta in [-1, 1]): ``standoff_ned`` [m] the nominal vehicle origin minus
    handle, +- ``standoff_range_m``; yaw +- ``yaw_range_rad``; gains ``nominal * exp(log_gain_range *
    theta)`` around ``kp_position`` [N/m], ``kd_position`` [N s/m], ``kp_yaw`` [N m/rad], ``kd_yaw``
    [N m s/rad], ``arm_gain`` [1/s]; constant force +- ``force_range_n``; aim offset ``aim_ned`` +-
    ``aim_range_m``; arm start in ``[0, arm_start_max_s]``. ``heave_gain_ratio`` scales the position gains
    in heave; ``arm_speed_max`` [m/s] caps the end-effector speed; ``roll_target`` [rad], ``roll_gain``
    [1/s] drive the wrist roll.
    Cost weights: ``miss_penalty`` (no contact), ``force_weight``, ``clearance_weight`` [1/m],
    ``nonfinite_cost``.
    """

    horizon_s: float = 8.0
    hold_s: float = 1.0
    contact_threshold_n: float = 1.0
    force_limit_n: float = 30.0
    ft_filter_tau_s: float = 0.2
    standoff_ned: tuple = (-1.25, 0.011, -0.35)
    standoff_range_m: float = 0.25
    yaw_range_rad: float = 0.3
    kp_position: float = 60.0
    kd_position: float = 150.0
    kp_yaw: float = 60.0
    kd_yaw: float = 60.0
    heave_gain_ratio: float = 1.5
    log_gain_range: float = 1.5
    force_range_n: float = 30.0
    aim_ned: tuple = (0.0, 0.0, 0.0)
    aim_range_m: float = 0.06
    arm_gain: float = 2.0
    arm_start_max_s: float = 4.0
    arm_speed_max: float = 0.25
    roll_target: float = 0.0
    roll_gain: float = 2.0
    miss_penalty: float = 0.05
    force_weight: float = 0.5
    clearance_weight: float = 2.0
    nonfinite_cost: float = 10.0

    def __post_init__(self):
        for name in ("horizon_s", "hold_s", "contact_threshold_n", "force_limit_n", "ft_filter_tau_s", "standoff_range_m",
                     "yaw_range_rad", "kp_position", "kd_position", "kp_yaw", "kd_yaw", "heave_gain_ratio",
                     "log_gain_range", "force_range_n", "aim_range_m", "arm_gain", "arm_start_max_s",
                     "arm_speed_max", "roll_gain", "nonfinite_cost"):
            validation.check_real(f"ReachConfig.{name}", getattr(self, name), 0.0, lo_open=True)
        for name in ("miss_penalty", "force_weight", "clearance_weight"):
            validation.check_real(f"ReachConfig.{name}", getattr(self, name), 0.0)
        validation.check_real("ReachConfig.roll_target", self.roll_target)
        for name in ("standoff_ned", "aim_ned"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f"ReachConfig.{name}: expected 3 finite NED offsets [m], got {getattr(self, name)!r}")
        if self.hold_s > self.horizon_s:
            raise ValueError(f"ReachConfig.hold_s: expected at most horizon_s = {self.horizon_s}, got {self.hold_s}")


@struct.dataclass
class ReachScenario:
    """What differs between worlds besides the physics (pytree; vmap over it).

    Attributes:
      start_eta: ``(6,)`` the vehicle's start pose (NED [m], ZYX Euler [rad]), at rest, arm folded.
      valve: ``int32 ()`` index of the target valve (0-3, :data:`vjax.sim.mjcf.VALVE_LAYOUT`).
      handle_error_m: ``(3,)`` detection error [m] (NED) added to the handle position the policy sees.
    """

    start_eta: jax.Array
    valve: jax.Array
    handle_error_m: jax.Array


class ReachResult(struct.PyTreeNode):
    """Outcome of one episode (every field a scalar; batch axes in front when vmapped).

    final_tip_distance_m: tip (``ee_tip`` site) to the handle's centre at the end (minus the world's reward);
    final_gap_m / min_gap_m: end-effector sphere to handle capsule surface distance (< 0: penetration);
    contact: contact force on the target handle reached ``contact_threshold_n``; contact_time_s: first such
    time (``horizon_s`` + 1 if never); max_contact_force_n: peak normal force of that contact [N];
    max_ft_force_n: raw peak F/T force magnitude [N] (any MuJoCo step; the impact spike);
    max_ft_filtered_n: peak magnitude of the low-passed F/T force [N] (what success limits; module
    docstring); panel_contact: the end-effector touched the panel face;
    min_clearance_m: hull to panel plane (< 0: through it); finite; success; cost.
    ``trajectory``: None, or with ``record=True`` a dict of per-control-step arrays (after each step):
    ``time (T,)``, ``eta (T, 6)``, ``tip_ned (T, 3)``, ``ft (T, 6)``, ``ft_peak (T,)`` (the step's peak
    raw |F/T force|), ``ft_filtered (T,)`` (|low-passed F/T force| at the step's end),
    ``contact_force (T,)`` (the step's peak), ``gap (T,)``, ``action (T, 9)``, and ``final`` the last MuJoCo step's ``ft (6,)``,
    ``contact_force_world (3,)`` (the force on the end-effector, world frame, MuJoCo axes) and the
    ``ft`` site's rotation ``ft_rotation (3, 3)``.
    """

    final_tip_distance_m: jax.Array
    final_gap_m: jax.Array
    min_gap_m: jax.Array
    contact: jax.Array
    contact_time_s: jax.Array
    max_contact_force_n: jax.Array
    max_ft_force_n: jax.Array
    max_ft_filtered_n: jax.Array
    panel_contact: jax.Array
    min_clearance_m: jax.Array
    finite: jax.Array
    success: jax.Array
    cost: jax.Array
    trajectory: dict | None = None


# ------------------------------------------------------------------------------------ validation
def check_world(world) -> None:
    """``TypeError``/``ValueError`` unless ``world`` is a :class:`World` with the actuated arm and the panel."""
    validation.check_instance("world", world, World)
    if world.config.arm != "actuated" or not world.config.panel:
        raise ValueError(f"world: expected WorldConfig(arm='actuated', panel=True) (the reaching task needs the "
                         f"arm's joints and the valve handles), got arm={world.config.arm!r}, panel={world.config.panel}")


def num_control_steps(world: World, config: ReachConfig) -> int:
    """Control steps of an episode: ``horizon_s / world.dt`` (must be a whole number, >= 1)."""
    steps = config.horizon_s / world.dt
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
        raise ValueError(f"config.horizon_s: expected a whole number of control periods world.dt = {world.dt:g} s, "
                         f"got {config.horizon_s:g} s ({steps:g} periods)")
    return int(round(steps))


def default_scenario(world: World, valve: int = 2, start_eta=None, handle_error_m=None) -> ReachScenario:
    """A scenario: start at ``start_eta`` (default the NED origin, 2 m from the panel: the 2014 paper's
    inspection distance of 1.75-2.0 m), target ``valve`` (default 2: top row, middle column, where the 2014
    demonstrations were made), no detection error by default."""
    dtype = world.vehicle.mass_kg.dtype
    scenario = ReachScenario(
        start_eta=jnp.zeros(6, dtype) if start_eta is None else jnp.asarray(start_eta, dtype),
        valve=jnp.asarray(valve, jnp.int32),
        handle_error_m=jnp.zeros(3, dtype) if handle_error_m is None else jnp.asarray(handle_error_m, dtype))
    validate_scenario(world, scenario)
    return scenario


def validate_scenario(world: World, scenario: ReachScenario) -> tuple[int, ...]:
    """Shapes (a common leading batch allowed) and, where concrete, values; returns the batch shape."""
    validation.check_instance("scenario", scenario, ReachScenario)
    got = validation.check_array("scenario.start_eta", scenario.start_eta, (..., 6), what="NED pose [m, rad]")
    batch = got[:-1]
    for name, shape in (("valve", ()), ("handle_error_m", (3,))):
        value = getattr(scenario, name)
        got = validation.check_array(f"scenario.{name}", value, (..., *shape))
        lead = got[:len(got) - len(shape)]
        if lead != batch:
            raise ValueError(f"scenario.{name}: expected the batch shape {batch} of scenario.start_eta, got {lead}")
    if not jnp.issubdtype(jnp.asarray(scenario.valve).dtype if not validation.is_traced(scenario.valve)
                          else scenario.valve.dtype, jnp.integer):
        raise ValueError(f"scenario.valve: expected an integer valve index, got dtype {scenario.valve.dtype}")
    valve = validation.concrete(scenario.valve)
    if valve is not None and np.any((valve < 0) | (valve >= world.n_valves)):
        raise ValueError(f"scenario.valve: expected indices in [0, {world.n_valves - 1}], got {valve}")
    start = validation.concrete(scenario.start_eta)
    if start is not None:
        box = np.abs(start[..., :3]).max() if start.size else 0.0
        if box >= 0.5 * 50.0:
            raise ValueError(f"scenario.start_eta: expected a start within 25 m of the origin (the world's box is "
                             f"50 m), got {start[..., :3]}")
    return batch


def validate_theta(theta) -> tuple[int, ...]:
    """``theta (..., NUM_PARAMETERS)``: shape always; finite and inside [-1, 1] where concrete."""
    got = validation.check_array("theta", theta, (..., NUM_PARAMETERS),
                                 what=f"policy parameters in [-1, 1]: {', '.join(PARAMETER_NAMES)}")
    validation.check_range("theta", theta, *BOUNDS, what="the policy's search box; decode() maps it")
    return got[:-1]


# ----------------------------------------------------------------------------------- the policy
def decode(theta, config: ReachConfig) -> dict:
    """Physical values of ``theta (NUM_PARAMETERS,)`` in [-1, 1] (clipped), by name (module docstring)."""
    theta = jnp.clip(theta, *BOUNDS)
    c = config
    dtype = theta.dtype

    def gain(nominal, x):
        return nominal * jnp.exp(c.log_gain_range * x)

    return {
        "standoff_ned": jnp.asarray(c.standoff_ned, dtype) + c.standoff_range_m * theta[0:3],
        "yaw": c.yaw_range_rad * theta[3],
        "kp_position": gain(c.kp_position, theta[4]),
        "kd_position": gain(c.kd_position, theta[5]),
        "kp_yaw": gain(c.kp_yaw, theta[6]),
        "kd_yaw": gain(c.kd_yaw, theta[7]),
        "force_ned": c.force_range_n * theta[8:11],
        "aim_ned": jnp.asarray(c.aim_ned, dtype) + c.aim_range_m * theta[11:14],
        "arm_gain": gain(c.arm_gain, theta[14]),
        "arm_start_s": 0.5 * c.arm_start_max_s * (theta[15] + 1.0),
    }


def allocation_matrix(world: World) -> np.ndarray:
    """``(5, 5)`` thruster forces per unit body wrench (X, Y, Z, M, N): the inverse of the configuration
    matrix's rows X, Y, Z, M, N (Girona 500's 5 thrusters control these 5 DoF; roll is passive)."""
    b = np.asarray(world.vehicle.configuration, dtype=float)[list(ALLOCATION_ROWS)]
    return np.linalg.inv(b)


def _wrap(angle):
    return jnp.arctan2(jnp.sin(angle), jnp.cos(angle))


def policy_action(world: World, config: ReachConfig, theta, eta, nu, q, handle_seen_ned, time_s):
    """The action ``(9,)`` (5 thruster forces [N], 4 arm joint targets [rad]) of the policy ``theta`` at
    vehicle pose ``eta (6,)`` (NED, ZYX), body velocity ``nu (6,)`` (FRD), joint angles ``q (4,)``, seen
    handle position ``handle_seen_ned (3,)`` and time ``time_s`` (module docstring). Traceable; not
    validated (:func:`reach_episode` validates)."""
    p = decode(theta, config)
    dtype = eta.dtype
    rotation = fossen.rotation_matrix(eta[3], eta[4], eta[5])  # body FRD -> NED
    # Vehicle: PD towards the stand-off pose + model feed-forward (net buoyancy) + learned constant force.
    error = handle_seen_ned + p["standoff_ned"] - eta[:3]
    ratio = jnp.asarray([1.0, 1.0, config.heave_gain_ratio], dtype)
    net_buoyancy = world.vehicle.buoyancy_n - world.vehicle.mass_kg * GRAVITY  # > 0: the vehicle floats up
    force_ned = (p["kp_position"] * ratio * error + jnp.stack([0.0, 0.0, net_buoyancy]).astype(dtype)
                 + p["force_ned"])
    force_body = matmul(rotation.T, force_ned) - p["kd_position"] * ratio * nu[:3]
    yaw_moment = p["kp_yaw"] * _wrap(p["yaw"] - eta[5]) - p["kd_yaw"] * nu[5]
    wrench = jnp.stack([force_body[0], force_body[1], force_body[2], jnp.zeros((), dtype), yaw_moment])
    thrust = matmul(jnp.asarray(allocation_matrix(world), dtype), wrench)
    thrust = jnp.clip(thrust, world.vehicle.thrust_min_n, world.vehicle.thrust_max_n)
    # Arm: eq. 11 towards the aim point, the vehicle's velocity subtracted; folded until the start time.
    p_tip_body, _ = _tip_body(q)
    tip_ned = eta[:3] + matmul(rotation, p_tip_body)
    v_tip = p["arm_gain"] * (handle_seen_ned + p["aim_ned"] - tip_ned)
    speed = jnp.sqrt(jnp.sum(v_tip ** 2) + 1e-12)
    v_tip = v_tip * jnp.minimum(1.0, config.arm_speed_max / speed)
    v_vehicle = matmul(rotation, nu[:3])
    servo = world.config.servo_kv / world.config.servo_kp  # [s] ctrl - q per joint rate
    qdot = arm.joint_velocity(q, v_tip, v_vehicle, dt=servo, roll_rate=config.roll_gain * (config.roll_target - q[3]),
                              rotation=rotation, vehicle_angular_velocity=nu[3:])
    moving = time_s >= p["arm_start_s"]
    target = jnp.where(moving, q + servo * qdot, jnp.asarray(world.config.folded_arm, dtype))
    target = jnp.clip(target, jnp.asarray(arm.LOWER, dtype), jnp.asarray(arm.UPPER, dtype))
    return jnp.concatenate([thrust, target])


def _tip_body(q):
    return arm.forward_kinematics(q, tool=float(mjcf.GRIPPER_LENGTH))


def tip_position_ned(eta, q):
    """The end-effector tip (``ee_tip`` site) in NED [m] from the vehicle pose ``eta (6,)`` and joint angles
    ``q (4,)``: eta[:3] + R(eta) p(q), with p the ECA forward kinematics of :mod:`vjax.arm` (FRD body)."""
    validation.check_array("eta", eta, (6,))
    validation.check_array("q", q, (4,))
    eta = jnp.asarray(eta)
    q = jnp.asarray(q, eta.dtype)
    return eta[:3] + matmul(fossen.rotation_matrix(eta[3], eta[4], eta[5]), _tip_body(q)[0])


# --------------------------------------------------------------------------------- F/T low-pass
def lowpass_weight(dt: float, tau: float) -> float:
    """Per-sample weight ``w = 1 - exp(-dt / tau)`` of the first-order low-pass ``y_k = y_{k-1} + w (x_k -
    y_{k-1})``: the exact discretisation of ``tau dy/dt = x - y`` for an input held over each sample
    period ``dt`` [s] (``tau`` [s] > 0). A step of height A from y = 0 gives y_n = A (1 - exp(-n dt / tau))."""
    validation.check_real("dt", dt, 0.0, lo_open=True)
    validation.check_real("tau", tau, 0.0, lo_open=True)
    return float(-np.expm1(-dt / tau))


def lowpass_peak(signal, dt: float, tau: float):
    """Peak magnitude of the low-passed ``signal (T,)`` or ``(T, C)`` (channels filtered separately, the
    magnitude taken over channels), from a zero initial state, sampled every ``dt`` [s], time constant
    ``tau`` [s]: the F/T measure of :func:`reach_episode` (which runs the same filter inside its scan).
    Returns ``(peak, filtered (T, C))``. Traceable in ``signal``."""
    got = validation.shape_of("signal", signal)
    validation.check_finite("signal", signal)
    if len(got) not in (1, 2) or got[0] < 1:
        raise ValueError(f"signal: expected shape (T,) or (T, C) with T >= 1, got shape {got}")
    x = jnp.asarray(signal)
    x = x[:, None] if x.ndim == 1 else x
    w = lowpass_weight(dt, tau)

    def step(y, xk):
        y = y + w * (xk - y)
        return y, y

    _, filtered = jax.lax.scan(step, jnp.zeros(x.shape[1:], x.dtype), x)
    return jnp.max(jnp.sqrt(jnp.sum(filtered ** 2, axis=-1))), filtered


# ------------------------------------------------------------------------------------- geometry
@dataclasses.dataclass(frozen=True)
class _Ids:
    ee_geom: int
    ee_site: int
    ft_site: int
    panel_geom: int
    handle_geoms: np.ndarray
    arm_qpos: np.ndarray
    arm_dofs: np.ndarray
    hull_pos: np.ndarray  # (3, 3) FLU centres of the hull capsules
    hull_half_length: np.ndarray  # (3,)
    hull_radius: np.ndarray  # (3,)


def _ids(world: World) -> _Ids:
    m = world.mj_model
    hulls = [m.geom(n).id for n in HULL_GEOMS]
    return _Ids(ee_geom=m.geom("ee").id, ee_site=m.site("ee_tip").id, ft_site=m.site("ft").id,
                panel_geom=m.geom("panel_face").id,
                handle_geoms=np.array([m.geom(f"handle{i + 1}").id for i in range(world.n_valves)]),
                arm_qpos=np.array([m.jnt_qposadr[m.joint(n).id] for n in mjcf.JOINT_NAMES]),
                arm_dofs=np.array([m.jnt_dofadr[m.joint(n).id] for n in mjcf.JOINT_NAMES]),
                hull_pos=m.geom_pos[hulls].copy(), hull_half_length=m.geom_size[hulls, 1].copy(),
                hull_radius=m.geom_size[hulls, 0].copy())


def handle_gap(tip_mj, handle_pos_mj, handle_mat_mj, half_length: float = mjcf.HANDLE_HALF_LENGTH):
    """Surface distance [m] between the end-effector sphere at ``tip_mj (3,)`` and the handle capsule
    (centre ``handle_pos_mj (3,)``, rotation ``handle_mat_mj (3, 3)``, axis its z column), < 0 inside."""
    axis = handle_mat_mj[:, 2]
    s = jnp.clip(jnp.dot(tip_mj - handle_pos_mj, axis), -half_length, half_length)
    closest = handle_pos_mj + s * axis
    return jnp.sqrt(jnp.sum((tip_mj - closest) ** 2) + 1e-30) - (mjcf.EE_RADIUS + mjcf.HANDLE_RADIUS)


def _contact_forces(m, d, ids: _Ids, handle_geom):
    """(normal force on the target handle's contact [N], that force on the end-effector in the world frame
    (3,) [MuJoCo axes], normal force of the end-effector-panel contact [N])."""
    contact = d._impl.contact
    dtype = d.qpos.dtype
    handle_n = jnp.zeros((), dtype)
    handle_world = jnp.zeros(3, dtype)
    panel_n = jnp.zeros((), dtype)
    for c in range(int(contact.dist.shape[0])):
        force = mjx_support.contact_force(m, d, c)  # contact frame: normal first, >= 0 pushes geoms apart
        world_force = matmul(force[:3], contact.frame[c])  # rows of frame: normal, tangents (world)
        g1, g2 = contact.geom1[c], contact.geom2[c]
        active = contact.dist[c] < 0.0
        normal = jnp.where(active, force[0], 0.0)
        ee_first = g1 == ids.ee_geom
        on_handle = (ee_first & (g2 == handle_geom)) | ((g2 == ids.ee_geom) & (g1 == handle_geom))
        on_panel = (ee_first & (g2 == ids.panel_geom)) | ((g2 == ids.ee_geom) & (g1 == ids.panel_geom))
        # MuJoCo's contact force acts on geom2 along +normal (normal from geom1 to geom2); on the ee it is
        # -force if the ee is geom1.
        sign = jnp.where(ee_first, -1.0, 1.0)
        handle_n = handle_n + jnp.where(on_handle, normal, 0.0)
        handle_world = handle_world + jnp.where(on_handle & active, sign * world_force, 0.0)
        panel_n = panel_n + jnp.where(on_panel, normal, 0.0)
    return handle_n, handle_world, panel_n


def _clearance(world: World, ids: _Ids, d):
    """Panel plane north minus the hull's northmost point [m] (the capsules' forward caps)."""
    vehicle = world.layout.vehicle_body
    rot = d.xmat[vehicle]
    dtype = d.qpos.dtype
    ends = jnp.asarray(ids.hull_pos, dtype) + jnp.asarray(ids.hull_half_length, dtype)[:, None] * jnp.asarray(
        [1.0, 0.0, 0.0], dtype)
    north = d.xpos[vehicle][0] + matmul(ends, rot.T)[:, 0] + jnp.asarray(ids.hull_radius, dtype)
    return jnp.asarray(world.config.panel_pos_ned[0], dtype) - jnp.max(north)


# -------------------------------------------------------------------------------------- episode
def reach_episode(world: World, theta, world_params: WorldParams, config: ReachConfig | None = None,
                  scenario: ReachScenario | None = None, record: bool = False) -> ReachResult:
    """One reaching episode of the policy ``theta (NUM_PARAMETERS,)`` in the world ``world_params`` (one
    world's :class:`WorldParams`) from ``scenario`` (default :func:`default_scenario`). Traceable: call it
    inside ``jit``/``vmap`` over ``theta``, ``world_params`` and ``scenario`` (values are checked only where
    concrete; shapes always). ``record`` (static) adds the per-step trajectory. Returns a :class:`ReachResult`."""
    check_world(world)
    config = ReachConfig() if config is None else config
    validation.check_instance("config", config, ReachConfig)
    scenario = default_scenario(world) if scenario is None else scenario
    if validate_theta(theta) != ():
        raise ValueError(f"theta: expected one policy of shape ({NUM_PARAMETERS},) (vmap for a batch), "
                         f"got shape {np.shape(theta)}")
    world.validate_params(world_params)
    validation.check_shape("world_params.health", world_params.health, (5,), "one world; vmap for a batch")
    if validate_scenario(world, scenario) != ():
        raise ValueError(f"scenario: expected one world's scenario (vmap for a batch), got start_eta shape "
                         f"{np.shape(scenario.start_eta)}")
    result = _jitted_episode(world, config, num_control_steps(world, config))(theta, world_params, scenario)
    return result if record else result.replace(trajectory=None)


def _episode(world: World, config: ReachConfig, steps: int, record: bool, theta, params, scenario):
    ids = _ids(world)
    dtype = world.vehicle.mass_kg.dtype
    theta = jnp.asarray(theta, dtype)
    handle_geom = jnp.asarray(ids.handle_geoms, jnp.int32)[scenario.valve]
    hold_steps = max(1, int(round(config.hold_s / world.dt)))
    d0 = mjx.kinematics(world.model, world.initial_data(eta=scenario.start_eta))
    handle_true_ned = frames.vec_mj_to_ned(d0.geom_xpos[handle_geom])  # the panel is fixed in the world
    handle_seen = handle_true_ned + scenario.handle_error_m
    zero = jnp.zeros((), dtype)
    big = jnp.asarray(jnp.inf, dtype)
    ft_weight = lowpass_weight(world.config.timestep, config.ft_filter_tau_s)  # the F/T filter, per MuJoCo step
    metrics0 = dict(min_gap=big, max_contact=zero, max_ft=zero, panel=jnp.asarray(False), min_clear=big,
                    contact_time=jnp.asarray(config.horizon_s + 1.0, dtype), hold_gap=zero, gap=big,
                    step_contact=zero, ft_state=jnp.zeros(3, dtype), max_ft_filtered=zero, step_ft=zero)

    def measure(d, metrics, time_s, in_hold):
        handle_n, _, panel_n = _contact_forces(world.model, d, ids, handle_geom)
        gap = handle_gap(d.site_xpos[ids.ee_site], d.geom_xpos[handle_geom], d.geom_xmat[handle_geom])
        ft_vector = world.ft_reading(d)[:3]
        ft = jnp.sqrt(jnp.sum(ft_vector ** 2))
        ft_state = metrics["ft_state"] + ft_weight * (ft_vector - metrics["ft_state"])
        ft_filtered = jnp.sqrt(jnp.sum(ft_state ** 2))
        touched = handle_n >= config.contact_threshold_n
        first = touched & (metrics["contact_time"] > config.horizon_s)
        return dict(min_gap=jnp.minimum(metrics["min_gap"], gap), max_contact=jnp.maximum(metrics["max_contact"], handle_n),
                    max_ft=jnp.maximum(metrics["max_ft"], ft), panel=metrics["panel"] | (panel_n > 0),
                    min_clear=jnp.minimum(metrics["min_clear"], _clearance(world, ids, d)),
                    contact_time=jnp.where(first, time_s, metrics["contact_time"]),
                    hold_gap=metrics["hold_gap"] + jnp.where(in_hold, jnp.maximum(gap, 0.0), 0.0), gap=gap,
                    step_contact=jnp.maximum(metrics["step_contact"], handle_n), ft_state=ft_state,
                    max_ft_filtered=jnp.maximum(metrics["max_ft_filtered"], ft_filtered),
                    step_ft=jnp.maximum(metrics["step_ft"], ft))

    def control(carry, k):
        d, thrust, metrics, finite, measured = carry
        time_s = k.astype(dtype) * world.dt
        eta = frames.qpos_to_eta(d.qpos[:7])
        nu = frames.qvel_to_nu(d.qpos[:7], d.qvel[:6])
        action = policy_action(world, config, theta, eta, nu, d.qpos[ids.arm_qpos], handle_seen, time_s)
        in_hold = k >= steps - hold_steps
        metrics_in = dict(metrics, step_contact=zero, step_ft=zero)

        def physics(c, j):
            d, thrust, m, _ = c
            measured = d.qpos  # the step's forward pass (contacts, sensors, kinematics) is at this state
            d, thrust = world.physics_step(d, thrust, params, action)
            m = measure(d, m, time_s + j.astype(dtype) * world.config.timestep, in_hold & (j == world.substeps - 1))
            return (d, thrust, m, measured), None

        (d1, thrust1, metrics1, measured1), _ = jax.lax.scan(physics, (d, thrust, metrics_in, d.qpos),
                                                             jnp.arange(world.substeps))
        ok = (jnp.all(jnp.isfinite(d1.qpos)) & jnp.all(jnp.isfinite(d1.qvel)) & jnp.all(jnp.isfinite(thrust1))
              & jnp.all(jnp.abs(d1.qpos[:3]) < 50.0))
        keep = finite & ok
        d1 = jax.tree.map(lambda new, old: jnp.where(keep, new, old), d1, d)
        thrust1 = jnp.where(keep, thrust1, thrust)
        metrics1 = jax.tree.map(lambda new, old: jnp.where(keep, new, old), metrics1, metrics)
        measured1 = jnp.where(keep, measured1, measured)
        out = None
        if record:
            out = dict(time=time_s + world.dt, eta=frames.qpos_to_eta(d1.qpos[:7]),
                       tip_ned=frames.vec_mj_to_ned(d1.site_xpos[ids.ee_site]), ft=world.ft_reading(d1),
                       ft_peak=metrics1["step_ft"], ft_filtered=jnp.sqrt(jnp.sum(metrics1["ft_state"] ** 2)),
                       contact_force=metrics1["step_contact"], gap=metrics1["gap"], action=action)
        return (d1, thrust1, metrics1, keep, measured1), out

    carry0 = (d0, jnp.zeros(5, dtype), metrics0, jnp.asarray(True), d0.qpos)
    (d, _, m, finite, measured), trajectory = jax.lax.scan(control, carry0, jnp.arange(steps))
    final_tip = jnp.linalg.norm(d.site_xpos[ids.ee_site] - d.geom_xpos[handle_geom])
    contact = m["contact_time"] <= config.horizon_s
    hold_gap = m["hold_gap"] / hold_steps
    success = finite & contact & (m["max_ft_filtered"] < config.force_limit_n) & (m["min_clear"] >= 0.0)
    cost = (hold_gap + config.miss_penalty * (~contact).astype(dtype)
            + config.force_weight * jax.nn.relu(m["max_ft_filtered"] / config.force_limit_n - 1.0)
            + config.clearance_weight * jax.nn.relu(-m["min_clear"]))
    cost = jnp.where(finite & jnp.isfinite(cost), cost, jnp.asarray(config.nonfinite_cost, dtype))
    if record:
        _, contact_world, _ = _contact_forces(world.model, d, ids, handle_geom)
        trajectory = dict(trajectory, final=dict(ft=world.ft_reading(d), contact_force_world=contact_world,
                                                 ft_rotation=d.site_xmat[ids.ft_site], qpos=measured))
    return ReachResult(final_tip_distance_m=final_tip, final_gap_m=m["gap"], min_gap_m=m["min_gap"], contact=contact,
                       contact_time_s=m["contact_time"], max_contact_force_n=m["max_contact"],
                       max_ft_force_n=m["max_ft"], max_ft_filtered_n=m["max_ft_filtered"], panel_contact=m["panel"], min_clearance_m=m["min_clear"],
                       finite=finite, success=success, cost=cost, trajectory=trajectory if record else None)


# ------------------------------------------------------------------------------------ batches
def _check_batch(world, config, thetas, world_params, rows: str):
    """The checks both batch entry points share: ``(config or its default, thetas' leading shape)``;
    ``rows`` names thetas' leading axis in the message."""
    check_world(world)
    config = ReachConfig() if config is None else config
    validation.check_instance("config", config, ReachConfig)
    lead = validate_theta(thetas)
    if len(lead) != 1:
        raise ValueError(f"thetas: expected shape ({rows}, {NUM_PARAMETERS}), got shape {np.shape(thetas)}")
    world.validate_params(world_params)
    return config, lead


def batch_episodes(world: World, thetas, world_params: WorldParams, scenarios: ReachScenario,
                   config: ReachConfig | None = None, record: bool = False) -> ReachResult:
    """Every policy ``thetas (P, D)`` in every world (``world_params`` and ``scenarios`` with a leading axis
    ``W``): a :class:`ReachResult` of shape ``(P, W)``, one ``vmap`` over worlds inside one over policies.
    Traceable (validated where concrete)."""
    config, lead = _check_batch(world, config, thetas, world_params, "P")
    worlds = validation.check_shape("world_params.health", world_params.health, (None, 5), "(W, 5): W worlds")[0]
    batch = validate_scenario(world, scenario=scenarios)
    if batch != (worlds,):
        raise ValueError(f"scenarios: expected the batch shape ({worlds},) of world_params, got {batch}")
    # One vmap over the flattened P x W pairs (each vmap level re-traces the MJX step's jaxpr: nesting two
    # doubles the tracing time, the most of a CPU compile).
    num = lead[0]
    tile = lambda x: jnp.broadcast_to(x[None], (num, *x.shape)).reshape(num * worlds, *x.shape[1:])  # noqa: E731
    flat = _paired(world, config, record, jnp.repeat(thetas, worlds, axis=0), jax.tree.map(tile, world_params),
                   jax.tree.map(tile, scenarios))
    return jax.tree.map(lambda x: x.reshape(num, worlds, *x.shape[1:]), flat)


def paired_episodes(world: World, thetas, world_params: WorldParams, scenarios: ReachScenario,
                    config: ReachConfig | None = None, record: bool = False) -> ReachResult:
    """Episode ``i`` of the policy ``thetas[i]`` in the world ``world_params[i]`` from ``scenarios[i]``,
    for ``thetas (N, D)`` and ``N`` worlds: a :class:`ReachResult` of shape ``(N,)``, one ``vmap``. The
    flat form of :func:`batch_episodes`: one compiled program of N episodes can serve a search (a
    generation's policies, each in its training worlds) and an evaluation (other policies, other worlds)
    alike, since the pairing is data, not shape. Traceable (validated where concrete)."""
    config, lead = _check_batch(world, config, thetas, world_params, "N")
    validation.check_shape("world_params.health", world_params.health, (lead[0], 5), "(N, 5): one world per policy")
    if validate_scenario(world, scenarios) != lead:
        raise ValueError(f"scenarios: expected the batch shape {lead} of thetas, got "
                         f"{validate_scenario(world, scenarios)}")
    return _paired(world, config, record, thetas, world_params, scenarios)


def _paired(world: World, config: ReachConfig, record: bool, thetas, world_params, scenarios):
    episode = _jitted_episode(world, config, num_control_steps(world, config))

    def one(theta, params, scenario):
        result = episode(theta, params, scenario)
        return result if record else result.replace(trajectory=None)  # unused outputs: removed by XLA

    return jax.vmap(one)(thetas, world_params, scenarios)


@functools.lru_cache(maxsize=32)
def _jitted_episode(world: World, config: ReachConfig, steps: int):
    """One jitted, recording episode per (world, config): every caller (objectives of the different
    optimisers, the replay) calls this one function, so MJX's step is traced once per process and each
    further call site costs only XLA's compilation of its copy (tracing the MJX step is most of the compile
    time on a CPU). Outputs a caller does not use (the trajectory) are pruned from its program."""
    return jax.jit(lambda theta, params, scenario: _episode(world, config, steps, True, theta, params, scenario))


def reach_objective(world: World, world_params: WorldParams, scenarios: ReachScenario,
                    config: ReachConfig | None = None):
    """The objective for :mod:`vjax.optim`: ``f(thetas (P, D)) -> (P,)`` the mean episode cost over the ``W``
    worlds (``world_params``, ``scenarios`` with a leading axis W; common random worlds for every policy,
    so a run's values are deterministic). Validated now (world, parameters, scenarios); the search box is
    :data:`BOUNDS`."""
    check_world(world)
    config = ReachConfig() if config is None else config
    validation.check_instance("config", config, ReachConfig)
    world.validate_params(world_params)
    worlds = validation.check_shape("world_params.health", world_params.health, (None, 5), "(W, 5): W worlds")[0]
    if validate_scenario(world, scenarios) != (worlds,):
        raise ValueError(f"scenarios: expected the batch shape ({worlds},) of world_params")
    num_control_steps(world, config)

    def objective(thetas):
        return jnp.mean(batch_episodes(world, thetas, world_params, scenarios, config).cost, axis=-1)

    return objective


def make_scenarios(world: World, key, n: int, valves=(2,), start_noise_m: float = 0.0, yaw_noise_rad: float = 0.0,
                   detection_noise_m: float = 0.0) -> ReachScenario:
    """``n`` scenarios: valves cycled from ``valves``, start positions N(0, start_noise_m^2) around the NED
    origin (yaw N(0, yaw_noise_rad^2)), detection errors N(0, detection_noise_m^2) per axis, from ``key``."""
    n = validation.check_int("n", n, 1)
    validation.check_shape("key", key, (2,), "a jax.random.PRNGKey")
    for name, value in (("start_noise_m", start_noise_m), ("yaw_noise_rad", yaw_noise_rad),
                        ("detection_noise_m", detection_noise_m)):
        validation.check_real(name, value, 0.0)
    valves = np.asarray(valves, dtype=int).ravel()
    if valves.size == 0 or np.any((valves < 0) | (valves >= world.n_valves)):
        raise ValueError(f"valves: expected indices in [0, {world.n_valves - 1}], got {valves.tolist()}")
    dtype = world.vehicle.mass_kg.dtype
    k1, k2, k3 = jax.random.split(key, 3)
    start = jnp.zeros((n, 6), dtype)
    start = start.at[:, :3].set(start_noise_m * jax.random.normal(k1, (n, 3), dtype))
    start = start.at[:, 5].set(yaw_noise_rad * jax.random.normal(k2, (n,), dtype))
    scenario = ReachScenario(start_eta=start, valve=jnp.asarray(valves[np.arange(n) % valves.size], jnp.int32),
                             handle_error_m=detection_noise_m * jax.random.normal(k3, (n, 3), dtype))
    validate_scenario(world, scenario)
    return scenario


def mujoco_geom_gap(world: World, qpos, valve: int) -> float:
    """Reference for :func:`handle_gap` from MuJoCo C (``mj_geomDistance`` of the ``ee`` sphere and the
    handle capsule at ``qpos``), for tests and checks (NumPy; no JAX)."""
    m = world.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = np.asarray(qpos, dtype=float)
    mujoco.mj_kinematics(m, data)
    fromto = np.zeros(6)
    return float(mujoco.mj_geomDistance(m, data, m.geom("ee").id, m.geom(f"handle{valve + 1}").id, 10.0, fromto))
