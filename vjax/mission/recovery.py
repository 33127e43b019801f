"""The mission's learned fault-recovery policy (Kormushev et al., "Robot Learning for Persistent Autonomy" §4,
"fault recovery": model-based direct policy search; state-feedback policies on the functional thrusters, found by
optimisation in the on-board model, then run in closed loop).

**Why a policy.** With the right surge thruster (1) dead, the horizontal plane has two thrusters: the port
surge thruster 0 gives ``(X, N) = (-u0, -0.2432 u0)`` (COLA2 configuration matrix) and the sway thruster 4 gives
``Y = u4`` and, in that matrix, no yaw moment at all. Free-floating, every surge force comes with a yaw moment in a
fixed ratio; integrating m u' + d_u(u) = X and I r' + d_r(r) = 0.2432 X from rest to rest gives
``psi = 0.97 x + 3.96 int u^2 dt - 8 int r^2 dt`` (COLA2's damping): the heading follows the distance surged,
about 0.75-1 rad per metre, and no allocation of a (X, Y, N) wrench can change that (the linearised system is
not controllable in (x, psi)). Two things can: the sway direction turns with the heading (swaying while turned
moves the vehicle along the panel normal), and, in contact, the tip held on the handle gives the sway force a
lever of ~1.3 m about the tip.

**Policy.** A linear state-feedback map (the chapter's "linear function of the state"), saturated:
``(u0, u4) = u_max clip(W phi, -1, 1)``, ``W (2, F)``, on :func:`features`: the station keeper's wrench (which
carries the hybrid push in contact), the body-frame pose errors and velocities, the bearing of the estimated
valve from the vehicle's camera axis, the contact flag, and the tip point's errors and velocities
(:func:`tip_point_errors`) gated by the contact / held flags as tip-point control gates them, so that both the
health-aware re-allocation (:func:`reallocation_weights`) and tip-point control (:func:`tip_point_weights`) are
members of the family. The heave thrusters stay with the original controller (the chapter: "the heave movement
... is always controlled by its original controller"): the pseudo-inverse of their columns for (Z, M = 0). The
broken thruster gets no command.

**Search in the world** (``experiments/mission_recovery.py``; what :data:`POLICY_FILE` holds, stored by
:func:`save_policy`, loaded by :func:`learned_weights`): CMA-ES over the 11 parameters of
:func:`structured_weights` (log-scales of the tip-point terms, heading terms added to the surge / sway forces) on
complete MJX missions with the thruster dead, from ``theta = 0`` (tip-point control). The stored policy (seed 0,
8 candidates x 12 training trials x 8 generations) on valve_mission's 32 trials of seed 0 (abort_hold_s 0.5): 16/32,
tip-point control 17/32, no recovery 5/32, the re-allocation 3/32: the policy family is what recovers; the search
did not improve on its start within its budget (docs/benchmarks.md, twelfth session).

**On-board model and search** (the chapter's method; :func:`episode_cost`, :func:`train`): the pure-JAX Fossen
model of :mod:`vjax.auv` (COLA2 parameters: 180 kg, the arm included) with the mission's control step, station
keeper, DMP (the recorded 8-DoF skill, decision 1), hybrid push (chapter eq. 2) and a simple contact: the tip
rigidly on the vehicle at the arm's grasp pose (the arm absorbs small lateral / vertical offsets), a one-sided
spring on the handle face and, once the tip touches within the capture radius, the jaws' saturated lateral
spring. Randomised per episode as the mission draws its trials: start pose, ocean current, the panel
oscillation's fictitious force. The running cost keeps the camera on the valve, the tip near the DMP's reference
and, in contact, the grip and the push; the outcome (held and aligned at the end, no collision, the valve never
out of view for ``lost_s``) adds ``w_fail``. CMA-ES (:class:`vjax.optim.CMAES`) from tip-point control. In that
model the search improves on its start (32 held-out episodes: 23 -> 28 held and aligned), but the policy it finds
fails in the MJX world (docs/benchmarks.md, twelfth session): the on-board contact and rigid arm
are kinder than the world's, and its gains push harder than the world's wrist force limit allows. Units: m, rad,
s, N. Frames: NED world, FRD body.

**Tip-point control** (:func:`tip_point_thrust`, ``MissionConfig.recovery`` 3; model-based, not learned): what
the two working thrusters *can* hold is a point, not a pose. The tip's grasp position P (fixed in the body, ~1.26 m
ahead) has the body-frame velocity ``(u - r p_y, v + r p_x)``, an invertible map of (surge, sway): P follows the
skill's tip path while the heading, tied to the surge, is left free (the zero dynamics). Because the camera looks
along the body axis through P, the valve stays near the camera axis as P nears it. Once the jaws hold the bar the
tip is a pivot, and the sway force turns the vehicle about it (moment ``-p_x Y``): the yaw is aligned before the
wrist turns (``MissionConfig.turn_yaw_tolerance_rad``). Its limit: a steady surge disturbance (current, the panel's
push) must be resisted by X, and X brings the yaw moment 0.2432 X, so free-floating there is no equilibrium at a
fixed heading, and the heading drifts (1.0-1.8 rad off the valve axis at the first contact in most failed trials). No static feedback
of the two thrusters fixes that: forward progress at a heading below 90 degrees needs a positive surge, which
turns the vehicle further (a guard that traded P's x error for the heading beyond 0.6 rad: 4/16 against 5/16,
dropped); a time-varying surge-sway cycle (the Lie bracket of the two inputs) would be the next step.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from vjax import validation
from vjax.io import atomic_open
from vjax.auv import fossen, thrusters
from vjax.auv.params import VehicleParams, cola2_params, rigid_body_mass_matrix
from vjax.mission import execution

TRAINED_THRUSTER = 1  # the right (starboard) surge thruster, as experiments/fault_recovery.py
WORKING = (0, 4)  # the horizontal thrusters the policy drives with thruster 1 dead (port surge, sway)
HEAVE = (2, 3)
U_MAX = 100.0  # [N] the policy's output scale (the thrusters saturate at +95.1 / -104.7 N)
FEATURES = ("X/100", "Y/100", "N/25", "ex", "ey", "epsi", "u", "v", "r", "bearing", "c", "c X/100",
            "(1-c) pex", "(1-c) vpx", "(1-h) pey", "(1-h) vpy", "h epsi", "h r")
NUM_FEATURES = len(FEATURES)
POLICY_FILE = __file__.rsplit("/", 1)[0] + "/recovery_policy.npz"


def body_errors(eta, target):
    """``(3,)`` the station keeper's body-frame errors (x, y [m], yaw [rad]) of ``target (4,)`` (x, y, z, yaw NED)
    from ``eta (6,)``, as :func:`vjax.mission.execution.vehicle_wrench` computes them."""
    c, s = jnp.cos(eta[5]), jnp.sin(eta[5])
    dx, dy = target[0] - eta[0], target[1] - eta[1]
    return jnp.stack([c * dx + s * dy, -s * dx + c * dy, execution.wrap(target[3] - eta[5])])


def bearing(eta, valve_ned):
    """``()`` [rad] the valve's horizontal bearing from the vehicle's forward (camera) axis."""
    return execution.wrap(jnp.arctan2(valve_ned[1] - eta[1], valve_ned[0] - eta[0]) - eta[5])


def tip_point_errors(eta, nu, target):
    """``(error (2,), velocity (2,))`` of the tip point P (:func:`grasp_tip_xy`, fixed in the body) in the body
    frame [m, m/s]: P's set-point (the target's P) minus P, and P's velocity ``(u - r p_y, v + r p_x)``.
    ValueError naming the argument for a wrong shape or a concrete NaN / inf."""
    for name, x, shape in (("eta", eta, (6,)), ("nu", nu, (6,)), ("target", target, (4,))):
        validation.check_array(name, x, shape)
    dtype = nu.dtype
    p = jnp.asarray(grasp_tip_xy(), dtype)
    rot = execution.yaw_matrix(eta[5])[:2, :2]
    e = rot.T @ (target[:2] + execution.yaw_matrix(target[3])[:2, :2] @ p - (eta[:2] + rot @ p))
    return e, jnp.stack([nu[0] - nu[5] * p[1], nu[1] + nu[5] * p[0]])


def features(wrench, error, nu, bearing_rad, contact, tip_error, tip_velocity, held):
    """phi ``(NUM_FEATURES,)`` (:data:`FEATURES`): ``wrench (4,)`` the station keeper's (X, Y, Z, N) [N, N m]
    (the push in contact), ``error (3,)`` :func:`body_errors`, ``nu (6,)`` body velocity, ``bearing_rad ()``,
    ``contact ()`` 0 / 1 (the operational level's push or turn), ``tip_error, tip_velocity (2,)``
    (:func:`tip_point_errors`) and ``held ()`` 0 / 1 (the jaws closed on the bar), the tip point's terms gated
    as :func:`tip_point_thrust` gates them (so that a linear ``W`` can reproduce it, :func:`tip_point_weights`).
    ValueError naming the argument for a wrong shape or a concrete NaN / inf."""
    for name, x, shape in (("wrench", wrench, (4,)), ("error", error, (3,)), ("nu", nu, (6,)),
                           ("bearing_rad", bearing_rad, ()), ("contact", contact, ()),
                           ("tip_error", tip_error, (2,)), ("tip_velocity", tip_velocity, (2,)), ("held", held, ())):
        validation.check_array(name, x, shape)
    c = jnp.asarray(contact, wrench.dtype)
    h = jnp.asarray(held, wrench.dtype)
    return jnp.stack([wrench[0] / 100.0, wrench[1] / 100.0, wrench[3] / 25.0, error[0], error[1], error[2],
                      nu[0], nu[1], nu[5], bearing_rad, c, c * wrench[0] / 100.0,
                      (1 - c) * tip_error[0], (1 - c) * tip_velocity[0], (1 - h) * tip_error[1],
                      (1 - h) * tip_velocity[1], h * error[2], h * nu[5]])


def reallocation_weights(configuration) -> np.ndarray:
    """``W (2, NUM_FEATURES)`` that reproduce the health-aware re-allocation (pinv of B diag(h), thruster 1 dead)
    on the working horizontal thrusters: the search's starting point."""
    b = np.asarray(configuration, float)[[0, 1, 5]][:, list(WORKING)]  # (X, Y, N) x (u0, u4)
    p = np.linalg.pinv(b)  # (2, 3)
    w = np.zeros((2, NUM_FEATURES))
    w[:, 0] = p[:, 0] * 100.0 / U_MAX
    w[:, 1] = p[:, 1] * 100.0 / U_MAX
    w[:, 2] = p[:, 2] * 25.0 / U_MAX
    return w


def policy_thrust(weights, configuration, wrench, phi):
    """Thruster commands ``(5,)`` [N]: thrusters 0 and 4 from the policy ``weights (2, F)`` on ``phi (F,)``, the
    heave thrusters by the pseudo-inverse of their (Z, M) columns for (Z = wrench[2], M = 0), thruster 1 none."""
    check_weights(weights)
    validation.check_shape("configuration", configuration, (6, 5), "the thruster configuration matrix")
    validation.check_shape("wrench", wrench, (4,), "(X, Y, Z, N)")
    validation.check_shape("phi", phi, (NUM_FEATURES,), f"the features {FEATURES}")
    u = U_MAX * jnp.clip(jnp.asarray(weights, phi.dtype) @ phi, -1.0, 1.0)
    return _with_heave(configuration, u, wrench[2])


def _with_heave(configuration, working, heave_force):
    """``(5,)`` [N]: ``working (2,)`` on thrusters :data:`WORKING`, the heave pair by the pseudo-inverse of their
    (Z, M) columns for (Z = ``heave_force``, M = 0) (the chapter: heave keeps its original controller), thruster 1
    none."""
    dtype = working.dtype
    b = jnp.asarray(configuration, dtype)[jnp.asarray([2, 4])][:, jnp.asarray(HEAVE)]
    heave = jnp.linalg.pinv(b)[:, 0] * heave_force
    return jnp.zeros(5, dtype).at[jnp.asarray(WORKING)].set(working).at[jnp.asarray(HEAVE)].set(heave)


def check_weights(weights) -> None:
    validation.check_array("weights", weights, (2, NUM_FEATURES),
                           what=f"the policy's gains: thrusters {WORKING} x features {FEATURES}")
    validation.check_finite("weights", weights)


@functools.lru_cache(maxsize=4)
def _load(path: str) -> np.ndarray:
    data = np.load(path)
    if "features" in data.files and list(data["features"]) != list(FEATURES):
        stored = [str(f) for f in data["features"]]
        raise ValueError(f"path: the policy at {path!r} was trained on the features {stored}, not on "
                         f"{list(FEATURES)}; search it again (experiments/mission_recovery.py --install)")
    w = np.asarray(data["weights"], np.float32)
    check_weights(w)
    return w


def learned_weights(path: str = POLICY_FILE) -> np.ndarray:
    """The trained ``W (2, F)`` stored at ``path`` (:func:`train`, ``python -m vjax.mission.recovery``).
    Raises ``ValueError`` naming the file when it is missing (train it first)."""
    try:
        return _load(path)
    except FileNotFoundError:
        raise ValueError(f"path: no learned recovery policy at {path!r}; train it with "
                         f"`python -m vjax.mission.recovery`") from None


RECOVERY_MODES = (0, 1, 2, 3)  # none, the learned policy, the health-aware re-allocation, tip-point control


@dataclasses.dataclass(frozen=True)
class TipPointGains:
    """Static gains of :func:`tip_point_thrust`: the tip point's PD [N/m, N s/m] (the station keeper's x / y
    gains, :class:`vjax.mission.execution.Gains`) and, held, the yaw PD about the tip [N m/rad, N m s/rad]."""

    kp: float = 120.0
    kd: float = 200.0
    # held, the yaw about the tip: inertia I_z + m_v p_x^2 ~ 470 kg m^2 (COLA2, added mass included), damping ~74 N m s
    # from the sway (v = p_x r) and yaw drag: natural frequency ~0.8 rad/s, damping ratio ~0.6 (aligned in a few s)
    yaw_kp: float = 300.0
    yaw_kd: float = 400.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            validation.check_real(f.name, getattr(self, f.name), 0.0, None)  # finite, >= 0


def grasp_tip_xy():
    """``(2,)`` [m] the tip's horizontal position in the body frame (FRD) with the arm at the grasp pose
    (:data:`vjax.mission.plant.GRASP_ARM`): the point :func:`tip_point_thrust` steers (about (1.26, -0.01))."""
    from vjax.mission import plant
    with jax.ensure_compile_time_eval():
        tip = plant.arm_tip_body(jnp.asarray(plant.GRASP_ARM, jnp.float32))
    return np.asarray(tip, np.float64)[:2]


def tip_point_thrust(configuration, wrench, eta, nu, target, contact, held, gains: TipPointGains = TipPointGains()):
    """Thruster commands ``(5,)`` [N] of the model-based recovery with the right surge thruster (1) dead
    (module docstring): steer the *tip point* P (:func:`grasp_tip_xy`, the tip at the grasp pose, fixed in the
    body) instead of the vehicle's origin, and leave the heading free until the valve is held.

    P's horizontal velocity in the body frame is ``(u - r p_y, v + r p_x)``: surge and sway move it in any
    direction (the matrix is invertible), while the heading, tied to the surge by thruster 0's yaw moment, is
    the zero dynamics. Free-floating, only the heading is given up: P reaches the handle and, the camera being
    on the body's x axis through P, the valve stays near the camera's axis (bearing ~ 0 once P is near it).
    Once the jaws hold the tip (``held``), the tip is a pivot: a sway force Y at the origin gives the moment
    ``-p_x Y`` about it, so the yaw is aligned with the valve axis by ``Y = -(k (psi_ref - psi) - d r) / p_x``.

    ``wrench (4,)`` the station keeper's (X, Y, Z, N) (X the hybrid push in contact), ``eta, nu (6,)``, ``target
    (4,)`` the vehicle's set-point (x, y, z, yaw NED; P's set-point is the target's P), ``contact ()`` 0 / 1 the
    push / turn modes (X is then ``wrench[0]``, the hybrid push; else P's PD), ``held ()`` 0 / 1 the jaws closed
    on the bar (Y aligns the yaw; else P's PD). Thrusters 0 and 4 by the pseudo-inverse of their (X, Y)
    columns, the heave thrusters as :func:`policy_thrust`, thruster 1 none. ValueError naming the argument for a
    wrong shape or a concrete NaN / inf."""
    for name, x, shape in (("configuration", configuration, (6, 5)), ("wrench", wrench, (4,)), ("eta", eta, (6,)),
                           ("nu", nu, (6,)), ("target", target, (4,))):
        validation.check_array(name, x, shape)
    dtype = wrench.dtype
    p = jnp.asarray(grasp_tip_xy(), dtype)
    e, v_p = tip_point_errors(eta, nu.astype(dtype), target)
    f = gains.kp * e - gains.kd * v_p
    contact, held = jnp.asarray(contact, dtype) > 0.5, jnp.asarray(held, dtype) > 0.5
    align = -(gains.yaw_kp * execution.wrap(target[3] - eta[5]) - gains.yaw_kd * nu[5]) / p[0]
    xy = jnp.stack([jnp.where(contact, wrench[0], f[0]), jnp.where(held, align, f[1])])
    b = jnp.asarray(configuration, dtype)[jnp.asarray([0, 1])][:, jnp.asarray(WORKING)]
    return _with_heave(configuration, jnp.linalg.pinv(b) @ xy, wrench[2])


def tip_point_weights(configuration, gains: TipPointGains = TipPointGains()) -> np.ndarray:
    """``W (2, NUM_FEATURES)`` with which :func:`policy_thrust` reproduces :func:`tip_point_thrust` (within the
    policy's +-:data:`U_MAX` saturation): the tip point's PD on the ``(1-c)`` / ``(1-h)`` gated features, the push
    on ``c X``, the yaw PD about the held tip on ``h epsi`` / ``h r``, each through the pseudo-inverse of the
    working thrusters' (X, Y) columns. The learned policy's search starts here (:func:`train`).
    ValueError naming ``configuration`` unless it is a finite ``(6, 5)`` matrix."""
    validation.check_array("configuration", configuration, (6, 5), what="the thruster configuration matrix")
    b = np.asarray(configuration, float)[[0, 1]][:, list(WORKING)]  # (X, Y) x (u0, u4)
    p = np.linalg.pinv(b) / U_MAX  # (2, 2)
    px = float(grasp_tip_xy()[0])
    i = {name: k for k, name in enumerate(FEATURES)}
    w = np.zeros((2, NUM_FEATURES))
    w[:, i["c X/100"]] = p[:, 0] * 100.0
    w[:, i["(1-c) pex"]] = p[:, 0] * gains.kp
    w[:, i["(1-c) vpx"]] = -p[:, 0] * gains.kd
    w[:, i["(1-h) pey"]] = p[:, 1] * gains.kp
    w[:, i["(1-h) vpy"]] = -p[:, 1] * gains.kd
    w[:, i["h epsi"]] = -p[:, 1] * gains.yaw_kp / px
    w[:, i["h r"]] = p[:, 1] * gains.yaw_kd / px
    return w


TIP_COLUMNS = ("c X/100", "(1-c) pex", "(1-c) vpx", "(1-h) pey", "(1-h) vpy", "h epsi", "h r")
TRADE_COLUMNS = ("epsi", "bearing")  # the heading terms the in-world search may add to the (X, Y) channels
NUM_THETA = len(TIP_COLUMNS) + 2 * len(TRADE_COLUMNS)


def structured_weights(theta, configuration, gains: TipPointGains = TipPointGains()):
    """``W (2, NUM_FEATURES)`` of the in-world search's policy family (``experiments/mission_recovery.py``):
    ``theta (NUM_THETA,)``: the first ``len(TIP_COLUMNS)`` entries scale :func:`tip_point_weights`' columns
    :data:`TIP_COLUMNS` by ``exp(theta_i)`` (0: tip-point control), the last four add the (X, Y) forces
    ``100 N/rad x theta`` on :data:`TRADE_COLUMNS` (the heading error and the valve's bearing; X from the
    first pair, Y from the second) through the working thrusters' pseudo-inverse. A linear state feedback, so
    ``policy_thrust`` / ``MissionConfig.recovery`` 1 runs it as it runs any ``W``. Traceable in ``theta``."""
    validation.check_array("theta", theta, (NUM_THETA,), what=f"{NUM_THETA} policy parameters")
    validation.check_array("configuration", configuration, (6, 5), what="the thruster configuration matrix")
    b = np.asarray(configuration, float)[[0, 1]][:, list(WORKING)]
    p = jnp.asarray(np.linalg.pinv(b) / U_MAX, jnp.result_type(theta, jnp.float32))  # (2, 2): (X, Y) -> (u0, u4)
    i = {name: k for k, name in enumerate(FEATURES)}
    w = jnp.asarray(tip_point_weights(configuration, gains), p.dtype)
    tip = jnp.asarray([i[n] for n in TIP_COLUMNS])
    w = w.at[:, tip].multiply(jnp.exp(theta[:len(TIP_COLUMNS)]))
    trade = 100.0 * theta[len(TIP_COLUMNS):].reshape(2, len(TRADE_COLUMNS))  # (X, Y) x columns [N/rad]
    return w.at[:, jnp.asarray([i[n] for n in TRADE_COLUMNS])].add(p @ trade)


def vehicle_thrust(configuration, wrench, health, recovery, eta, nu, target, valve_ned, contact, weights=None,
                   held=0.0):
    """Thruster commands ``(5,)`` [N] under the recovery switch ``recovery`` (a Python number or a traced 0-3,
    :data:`RECOVERY_MODES`; every branch computed, selected by ``jnp.where``): 0 ``execution.allocate(.., False)``, 2
    ``execution.allocate(.., True)``, 1 the learned policy (:func:`policy_thrust` with ``weights (2, F)``,
    default :func:`learned_weights`) and 3 tip-point control (:func:`tip_point_thrust`), each where the thruster
    they were made for is broken (health < 0.05), else the re-allocation. ``wrench (4,)`` the station keeper's
    (X, Y, Z, N) (the push in contact), ``eta, nu (6,)``, ``target (4,)`` its set-point (x, y, z, yaw NED),
    ``valve_ned (3,)`` the estimated valve, ``contact ()`` the push / turn modes, ``held ()`` the jaws closed on the
    bar. ValueError naming the argument for a wrong shape, a concrete NaN / inf, a concrete ``health`` outside
    [0, 1] or a concrete ``recovery`` not in :data:`RECOVERY_MODES` (traced values pass)."""
    for name, x, shape in (("wrench", wrench, (4,)), ("health", health, (5,)), ("eta", eta, (6,)), ("nu", nu, (6,)),
                           ("target", target, (4,)), ("valve_ned", valve_ned, (3,))):
        validation.check_array(name, x, shape)
    validation.check_range("health", health, 0.0, 1.0)
    if not validation.is_traced(recovery) and recovery not in RECOVERY_MODES:
        raise ValueError(f"recovery: expected one of {RECOVERY_MODES} (none, the learned policy, the re-allocation, "
                         f"tip-point control), got {recovery!r}")
    weights = learned_weights() if weights is None else weights
    mode = jnp.asarray(recovery, jnp.float32)
    unaware = execution.allocate(configuration, wrench, health, False)
    aware = execution.allocate(configuration, wrench, health, True)
    e_tip, v_tip = tip_point_errors(eta, nu, target)
    phi = features(wrench, body_errors(eta, target), nu, bearing(eta, valve_ned), contact, e_tip, v_tip, held)
    learned = policy_thrust(weights, configuration, wrench, phi.astype(wrench.dtype))
    tip = tip_point_thrust(configuration, wrench, eta, nu, target, contact, held)
    broken = health[TRAINED_THRUSTER] < 0.05
    learned, tip = jnp.where(broken, learned, aware), jnp.where(broken, tip, aware)
    return jnp.where(mode > 2.5, tip, jnp.where(mode > 1.5, aware, jnp.where(mode > 0.5, learned, unaware)))


# ------------------------------------------------------------------------------------- on-board model


@dataclasses.dataclass(frozen=True)
class TrainingTask:
    """Static settings of the on-board training episodes (module docstring). Weights of the cost per second."""

    horizon_s: float = 32.0
    contact_s: float = 6.0  # [s] the push + turn after the DMP's end / the first contact
    dt: float = 0.05  # the mission's control step
    substeps: int = 2
    batch: int = 16
    start_std_m: float = 0.08
    start_yaw_std: float = 0.05
    current_max_mps: float = 0.1
    oscillation_max_m: float = 0.05
    oscillation_hz: tuple = (0.05, 0.25)
    desired_force_n: float = 8.0
    force_gain: float = 3.0  # eq. 2's k_p (MissionConfig.force_gain)
    push_damping_nspm: float = 200.0
    face_m: float = -0.02  # [m] the handle's face along the valve axis (valve frame)
    contact_stiffness: float = 3000.0
    contact_damping: float = 200.0
    capture_radius_m: float = 0.035
    grip_stiffness: float = 1000.0
    grip_damping: float = 60.0
    grip_max_n: float = 30.0
    arm_lateral_m: float = 0.12  # [m] how far the arm's slew / shoulder move the tip off the grasp pose
    bearing_soft: float = 0.3  # [rad] the camera cost starts here
    fov_half: float = 0.52
    w_bearing: float = 20.0
    w_lost: float = 5.0
    w_tip: float = 2.0
    w_grip: float = 3.0
    w_force: float = 0.5
    w_collision: float = 50.0
    w_yaw: float = 20.0
    yaw_soft: float = 0.4  # [rad] the heading off the valve axis the cost starts at (the gripper along the axis)
    # the episode's outcome as the mission judges it: held at the end, within the turn gate's heading tolerance
    # (MissionConfig.turn_yaw_tolerance_rad), no collision and the valve never out of view for lost_s, else
    # w_fail; the running cost enters as log1p(cost / cost_scale), so that one diverging episode cannot outweigh
    # the others in the batch mean
    yaw_tolerance_rad: float = 0.2
    lost_s: float = 8.0  # MissionConfig.lost_s
    w_fail: float = 5.0
    cost_scale: float = 100.0
    valve_ned: tuple = (1.89, 0.0, 0.725)  # valve 1's handle (vjax.mission.plant.valve_handles_ned)
    panel_north_m: float = 2.0  # the panel's face (vjax.sim.mjcf.WorldConfig.panel_pos_ned)
    bow_m: float = 0.75  # vjax.mission.mission.BOW_M
    clearance_m: float = 0.05  # MissionConfig.collision_clearance_m

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("valve_ned", "oscillation_hz"):
                validation.check_real_array(f.name, value)
                validation.check_array(f.name, value, (3,) if f.name == "valve_ned" else (2,))
            elif f.name in ("substeps", "batch"):
                validation.check_int(f.name, value, 1)
            elif f.name not in ("face_m", "panel_north_m"):  # signed positions; the rest >= 0
                validation.check_real(f.name, value, 0.0, None, lo_open=f.name in ("horizon_s", "dt"))
        lo, hi = self.oscillation_hz
        if not 0.0 <= lo <= hi:
            raise ValueError(f"oscillation_hz: expected (low, high) with 0 <= low <= high, got {self.oscillation_hz!r}")

    @property
    def num_steps(self) -> int:
        return int(round(self.horizon_s / self.dt))


def _rotation(psi):
    return fossen.rotation_matrix(jnp.zeros_like(psi), jnp.zeros_like(psi), psi)


def sample_training_conditions(key, task: TrainingTask, dtype=jnp.float32):
    """``(start_eta (B, 6), current (B, 3), osc (B, 3): amplitude [m], frequency [Hz], phase [rad])``."""
    k = jax.random.split(key, 6)
    b = task.batch
    start = jnp.concatenate([task.start_std_m * jax.random.normal(k[0], (b, 3)), jnp.zeros((b, 2)),
                             task.start_yaw_std * jax.random.normal(k[1], (b, 1))], axis=1)
    heading = 2 * np.pi * jax.random.uniform(k[2], (b,))
    speed = task.current_max_mps * jax.random.uniform(k[3], (b,))
    current = jnp.stack([speed * jnp.cos(heading), speed * jnp.sin(heading), jnp.zeros(b)], axis=1)
    lo, hi = task.oscillation_hz
    u = jax.random.uniform(k[4], (b, 3))
    osc = jnp.stack([task.oscillation_max_m * u[:, 0], lo + (hi - lo) * u[:, 1], 2 * np.pi * u[:, 2]], axis=1)
    return start.astype(dtype), current.astype(dtype), osc.astype(dtype)


def episode_cost(weights, model, task: TrainingTask, params: VehicleParams, start_eta, current, osc,
                 use_policy=True, record: bool = False):
    """One on-board episode (module docstring) from ``start_eta (6,)`` (NED, the mission's start) in a current
    ``(3,)`` [m/s] with the panel oscillation ``osc (3,)``: ``cost ()`` or, with ``record``, ``(cost, trace)``,
    trace a dict of ``(T, ...)`` arrays (``eta``, ``bearing``, ``contact``, ``grip``, ``force``, ``tip``, ``ref``,
    ``failed``). The cost: ``log1p(running / cost_scale) + w_fail (1 - success)`` (:class:`TrainingTask`).
    ``use_policy`` False runs the health-aware re-allocation instead (the comparison). A state that turns
    non-finite makes the cost inf (counted by the optimiser as a non-finite evaluation)."""
    from vjax.dmp.rollout import initial_state
    from vjax.mission import layer2, plant

    f32 = start_eta.dtype
    gains = execution.Gains()
    dt, h = task.dt, task.dt / task.substeps
    valve = jnp.asarray(task.valve_ned, f32)
    health = jnp.ones(5, f32).at[TRAINED_THRUSTER].set(0.0)
    minv = jnp.linalg.inv(rigid_body_mass_matrix(params) + params.added_mass).astype(f32)
    grasp = jnp.asarray(plant.arm_tip_body(jnp.asarray(plant.GRASP_ARM, f32)), f32)
    folded_tip = jnp.asarray(plant.arm_tip_body(jnp.asarray((0.0, 0.0, 0.0, 0.0), f32)), f32)
    w_osc = 2 * np.pi * osc[1]
    m_eff = jnp.asarray(float(params.mass_kg) + np.diag(np.asarray(params.added_mass))[:3], f32)
    osc_dir = jnp.stack([jnp.ones((), f32), 0.5 * jnp.cos(osc[2]), jnp.zeros((), f32)])
    final_phase = jnp.exp(-model.alpha * model.duration)
    tip0 = start_eta[:3] + _rotation(start_eta[5]) @ folded_tip
    pose0 = jnp.concatenate([start_eta[:3] - valve, start_eta[5:6], tip0 - valve, jnp.zeros(1, f32)])
    weights = jnp.asarray(weights, f32)

    def tip_of(eta, tip_ref_ned, contact):
        rot = _rotation(eta[5])
        want = rot.T @ (tip_ref_ned - eta[:3]) - grasp
        lim = jnp.asarray([0.0, task.arm_lateral_m, task.arm_lateral_m], f32)
        body = grasp + jnp.clip(want * jnp.asarray([0.0, 1.0, 1.0], f32), -lim, lim)
        return body, eta[:3] + rot @ body

    def body(carry, _):
        state, integral, dmp, contact, grip, timer, f_act, cost, unseen, failed = carry
        eta, nu = state["eta"], state["nu"]
        ref = dmp.position
        target = jnp.concatenate([ref[:3] + valve, ref[3:4]])
        tip_ref = ref[4:7] + valve
        integral, w = execution.vehicle_wrench(gains, integral, eta, nu, target, dt=dt)
        push = execution.hybrid_push(task.desired_force_n, f_act, task.force_gain) - task.push_damping_nspm * nu[0]
        w = w.at[0].set(jnp.where(contact, push * jnp.cos(eta[5]), w[0]))
        integral = integral.at[0].set(jnp.where(contact, 0.0, integral[0]))
        err = body_errors(eta, target)
        beta = bearing(eta, valve)
        e_tip, v_tip = tip_point_errors(eta, nu, target)
        phi = features(w, err, nu, beta, contact, e_tip, v_tip, grip & contact)
        thrust_cmd = jnp.where(use_policy, policy_thrust(weights, params.configuration, w, phi),
                               execution.allocate(params.configuration, w, health, True))
        # the arm's lateral target in contact is the valve axis (mission: tip_ref * (1, 0, 0))
        tip_ref_now = jnp.where(contact, jnp.stack([tip_ref[0], valve[1], valve[2]]), tip_ref)

        def sub(sc, _):
            eta, nu, thrust, f_ax, grip_f = sc
            rot = _rotation(eta[5])
            tb, tip = tip_of(eta, tip_ref_now, contact)
            p = tip - valve
            vtip = rot @ (nu[:3] + jnp.cross(nu[3:], tb))
            pen = p[0] - task.face_m
            fx = jnp.where(pen > 0, -task.contact_stiffness * pen - task.contact_damping * vtip[0], 0.0)
            fx = jnp.minimum(fx, 0.0)
            lat = -task.grip_stiffness * p[1:] - task.grip_damping * vtip[1:]
            lat = lat * jnp.minimum(1.0, task.grip_max_n / (jnp.linalg.norm(lat) + 1e-9)) * grip
            f_world = jnp.concatenate([fx[None], lat])
            fb = rot.T @ f_world
            ext = jnp.concatenate([fb, jnp.cross(tb, fb)])
            t_now = timer[1]
            f_osc = m_eff * osc[0] * w_osc ** 2 * jnp.sin(w_osc * t_now + osc[2]) * osc_dir
            ext = ext + jnp.concatenate([rot.T @ f_osc, jnp.zeros(3, f32)])
            force = thrusters.generalised_force(params, thrusters.delivered_thrust(thrust, health)) + ext
            nu = nu + h * fossen.body_acceleration(params, eta, nu, force, current, minv)
            eta = eta + h * (fossen.kinematics_matrix(eta) @ nu)
            thrust = thrusters.lag_step(params, thrust, thrust_cmd, h)
            return (eta, nu, thrust, -fx, grip_f), None

        (eta_n, nu_n, thrust_n, f_ax, _), _ = jax.lax.scan(sub, (eta, nu, state["thrust"], 0.0, 0.0), None,
                                                            length=task.substeps)
        _, tip = tip_of(eta_n, tip_ref_now, contact)
        p = tip - valve
        touch = f_ax > 1.0
        grip_n = jnp.where(contact & (grip | (touch & (jnp.linalg.norm(p[1:]) < task.capture_radius_m))), 1.0, 0.0)
        dmp_n = layer2.advance_skill(model, dmp, jnp.ones((), f32), dt, ~contact)
        at_end = (dmp.phase <= final_phase * 1.001) | (jnp.linalg.norm(ref[4:7] - model.attractors[-1, 4:7]) < 0.01)
        contact_n = contact | at_end | touch
        timer_n = jnp.stack([timer[0] + dt * contact_n, timer[1] + dt])
        # -- cost per second
        d3 = valve - eta_n[:3]
        fwd = jnp.stack([jnp.cos(eta_n[5]), jnp.sin(eta_n[5]), jnp.zeros((), f32)])
        angle = jnp.arccos(jnp.clip(jnp.dot(d3, fwd) / (jnp.linalg.norm(d3) + 1e-9), -1.0, 1.0))
        c_cam = task.w_bearing * jnp.maximum(angle - task.bearing_soft, 0.0) ** 2 + task.w_lost * (angle > task.fov_half)
        late = 1.0 - jnp.clip((dmp.phase - final_phase) / (1.0 - final_phase), 0.0, 1.0)  # 0 at the start, 1 at the end
        tip_err = jnp.linalg.norm(tip - tip_ref)
        c_tip = task.w_tip * late ** 2 * tip_err ** 2 / 0.05 ** 2 / (1 + tip_err ** 2 / 0.05 ** 2) * 4
        c_contact = contact * (task.w_grip * (1 - grip_n) + task.w_force * ((f_ax - task.desired_force_n) / task.desired_force_n) ** 2)
        bow = eta_n[0] + task.bow_m * jnp.cos(eta_n[5])
        c_safe = (task.w_collision * (bow > task.panel_north_m - task.clearance_m)
                  + task.w_yaw * jnp.maximum(jnp.abs(execution.wrap(eta_n[5])) - task.yaw_soft, 0.0) ** 2 / 0.1 ** 2)
        step_cost = dt * (c_cam + c_tip + c_contact + c_safe)
        finished = timer[0] >= task.contact_s
        step_cost = jnp.where(finished, 0.0, step_cost)
        # the mission's failures: the bow at the panel, the valve out of the camera's view for lost_s
        unseen_n = jnp.where(angle > task.fov_half, unseen + dt, 0.0)
        failed_n = failed | (~finished & ((bow > task.panel_north_m - task.clearance_m) | (unseen_n > task.lost_s)))
        finite = jnp.all(jnp.isfinite(eta_n)) & jnp.all(jnp.isfinite(nu_n))
        eta_n = jnp.where(finite, eta_n, eta)
        nu_n = jnp.where(finite, nu_n, jnp.zeros_like(nu))
        # a diverged episode costs inf: the optimiser counts it (status.non_finite) and ranks it worst
        step_cost = jnp.where(finite, step_cost, jnp.inf)
        new = (dict(eta=eta_n, nu=nu_n, thrust=thrust_n), integral, dmp_n, contact_n, grip_n > 0.5, timer_n,
               f_ax, cost + step_cost, unseen_n, failed_n)
        trace = (dict(eta=eta_n, bearing=angle, contact=contact_n, grip=grip_n, force=f_ax, tip=p, ref=ref,
                      failed=failed_n) if record else None)
        return new, trace

    state = dict(eta=start_eta, nu=jnp.zeros(6, f32), thrust=jnp.zeros(5, f32))
    carry = (state, jnp.zeros(4, f32), initial_state(model, pose0), jnp.zeros((), bool), jnp.zeros((), bool),
             jnp.zeros(2, f32), jnp.zeros((), f32), jnp.zeros((), f32), jnp.zeros((), f32), jnp.zeros((), bool))
    final, trace = jax.lax.scan(body, carry, None, length=task.num_steps)
    # a contact never reached / held costs what it would have cost to wait it out
    missing = jnp.maximum(task.contact_s - final[5][0], 0.0) * (task.w_grip + task.w_force)
    aligned = jnp.abs(execution.wrap(final[0]["eta"][5] - final[2].position[3])) < task.yaw_tolerance_rad
    success = final[4] & aligned & ~final[9]
    cost = jnp.log1p((final[7] + missing) / task.cost_scale) + task.w_fail * (1.0 - success)
    return (cost, trace) if record else cost


def batch_cost(weights_flat, model, task: TrainingTask, params, conditions, use_policy=True):
    """The mean :func:`episode_cost` over a batch of conditions (:func:`sample_training_conditions`)."""
    w = weights_flat.reshape(2, NUM_FEATURES)
    start, current, osc = conditions
    costs = jax.vmap(lambda s, c, o: episode_cost(w, model, task, params, s, c, o, use_policy))(start, current, osc)
    return jnp.mean(costs)


def train(key, model, task: TrainingTask = TrainingTask(), generations: int = 60, population: int = 16,
          initial_std: float = 0.3, params: VehicleParams | None = None):
    """CMA-ES over ``W`` (flattened) on :func:`batch_cost` with one fixed batch of conditions drawn from ``key``
    (common random numbers), from :func:`tip_point_weights` (the model-based controller as the search's start).
    Returns ``(weights (2, F), result)`` with the optimiser's :class:`vjax.optim.OptimiserResult`."""
    from vjax.optim import CMAES
    validation.check_key("key", key)
    validation.check_int("generations", generations, 1)
    validation.check_int("population", population, 2)
    params = cola2_params() if params is None else params
    k_cond, k_opt = jax.random.split(key)
    conditions = sample_training_conditions(k_cond, task)
    x0 = jnp.asarray(tip_point_weights(params.configuration).ravel(), jnp.float32)
    objective = jax.jit(jax.vmap(lambda x: batch_cost(x, model, task, params, conditions)))
    result = CMAES(population_size=population, initial_std=initial_std).run(k_opt, objective, x0, generations)
    return np.asarray(result.best_x, np.float32).reshape(2, NUM_FEATURES), result


def save_policy(path, weights, **metadata) -> None:
    """Store ``weights (2, NUM_FEATURES)`` (checked) at ``path`` atomically (a crash leaves the previous file),
    with :data:`FEATURES` and ``metadata`` (numbers / arrays: how it was found), for :func:`learned_weights`."""
    w = np.asarray(weights, np.float32)
    check_weights(w)
    with atomic_open(path, "wb") as f:
        np.savez(f, weights=w, features=np.array(FEATURES), **{k: np.asarray(v) for k, v in metadata.items()})
    _load.cache_clear()
