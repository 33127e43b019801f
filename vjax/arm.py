"""ECA 5E Micro arm kinematics and the pseudo-inverse Jacobian controller of Carrera et al. 2014,
"An intervention-AUV learns how to perform an underwater valve turning", §III-E eq. 11.

Eq. 11: "This controller computes the desired speed for each joint (qdot) in order to reach the desired
velocity of the end-effector in the Cartesian space ... using the pseudo-inverse Jacobian (J+) of the
manipulator, qdot = J+ xdot. As the manipulator is underactuated, the orientations are not included in
the pseudo-inverse Jacobian." The Cartesian velocity is "the end-effector velocity minus the AUV
velocity" (§III-F), :func:`vjax.dmp.rollout.manipulator_command`, reused here.

Geometry: the ONE parameter source is :mod:`vjax.sim.mjcf` (the MJCF of the MJX world): standard DH
``DH_A``, ``DH_ALPHA``, ``DH_D``, ``JOINT_LIMITS``, ``ARM_MOUNT_FRD``, ``GRIPPER_LENGTH`` (udg_cirs
``girona500_eca5emicro_gripper.scn``; Stonefish ``UnderwaterTestManager.cpp``). Frames: the vehicle
frame is Fossen's body frame (FRD, origin the CO, as vjax.auv); the arm base sits at ``ARM_MOUNT_FRD``
with axes aligned to the body (slew axis z0 pointing down, as the MJCF's ``arm_base``). Then

    T(q) = Trans(mount) prod_i Rz(q_i) Trans(a_i, 0, d_i) Rx(alpha_i) Trans(0, 0, tool)

with ``tool`` the distance past the wrist flange (default ``GRIPPER_LENGTH`` = 0.086 m, the MJCF's
``ee_tip`` site; 0 gives the ``ft`` site). The tool point lies on the wrist-roll axis, so the roll joint
(q4) does not move it: the position Jacobian's 4th column is zero and eq. 11 is solved with the 3 x 3
Jacobian of slew, shoulder and elbow; the roll joint is driven directly by the skill's end-effector
roll rate (the 8th DoF of the 2014 skill).

Joint limits (documented policy, one pass): the pseudo-inverse solution is computed; each limited
joint whose step ``q + qdot dt`` would leave its range is "blocked": its velocity is clamped so that it
lands exactly on the limit (0 if it is already there and pushes outwards), its column is nulled, and
the remaining Cartesian velocity (``xdot - J_blocked qdot_blocked``) is re-solved by the pseudo-inverse
of the Jacobian with the blocked columns zero; a final clamp keeps every joint inside its range (the
end-effector velocity is then not exactly reproduced, only the feasible part). Near a singularity the
plain pseudo-inverse (``jnp.linalg.pinv``, as eq. 11) gives large rates; no damping is added.

Units: metres, radians, seconds. Shapes per arm: ``q (4,)``; ``vmap`` for many.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vjax.dmp.rollout import manipulator_command
from vjax.numerics import matmul
from vjax.sim.mjcf import ARM_MOUNT_FRD, DH_A, DH_ALPHA, DH_D, GRIPPER_LENGTH, JOINT_LIMITS
from vjax.validation import check_array, check_shape, concrete

NUM_JOINTS = 4
LOWER = np.array([-np.inf if lim is None else lim[0] for lim in JOINT_LIMITS])
UPPER = np.array([np.inf if lim is None else lim[1] for lim in JOINT_LIMITS])


def _rz(q):
    c, s = jnp.cos(q), jnp.sin(q)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z, z]), jnp.stack([s, c, z, z]), jnp.stack([z, z, o, z]),
                      jnp.stack([z, z, z, o])])


def _const(a, alpha, d):
    """Trans(a, 0, d) Rx(alpha) as a (4, 4) NumPy matrix."""
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, a], [0.0, c, -s, 0.0], [0.0, s, c, d], [0.0, 0.0, 0.0, 1.0]])


def _kinematics(q, tool):
    t = jnp.eye(4, dtype=q.dtype).at[:3, 3].set(jnp.asarray(ARM_MOUNT_FRD, q.dtype))
    for i in range(NUM_JOINTS):
        t = matmul(matmul(t, _rz(q[i])), jnp.asarray(_const(DH_A[i], DH_ALPHA[i], DH_D[i]), q.dtype))
    return matmul(t, jnp.eye(4, dtype=q.dtype).at[2, 3].set(tool))


_kinematics_jit = jax.jit(_kinematics)
_jacobian_jit = jax.jit(jax.jacfwd(lambda q, tool: _kinematics(q, tool)[:3, 3]))


def _validate_q(q):
    check_array("q", q, (NUM_JOINTS,), what="joint angles (slew, shoulder, elbow, roll) [rad]")
    q = jnp.asarray(q)
    return q if jnp.issubdtype(q.dtype, jnp.floating) else q.astype(jnp.zeros(()).dtype)


def forward_kinematics(q, tool: float = GRIPPER_LENGTH):
    """The tool frame in the vehicle (FRD body) frame: ``(position (3,) [m], rotation (3, 3))``."""
    q = _validate_q(q)
    t = _kinematics_jit(q, tool)
    return t[:3, 3], t[:3, :3]


def _position(q, tool):
    return _kinematics(q, tool)[:3, 3]


def position_jacobian(q, tool: float = GRIPPER_LENGTH):
    """d p / d q ``(3, 4)`` [m/rad] by ``jax.jacfwd`` of the forward kinematics."""
    q = _validate_q(q)
    return _jacobian_jit(q, tool)


def _solve(q, dx, roll_rate, dt, tool, lower, upper):
    jac = jax.jacfwd(_position)(q, tool)[:, :3]  # roll column is zero (module docstring)
    lo, hi = lower[:3], upper[:3]
    qd = matmul(jnp.linalg.pinv(jac), dx)
    # Rates that land exactly on the limits (inf for unlimited joints cancels in the clip).
    rate_lo, rate_hi = (lo - q[:3]) / dt, (hi - q[:3]) / dt
    blocked = (qd < rate_lo) | (qd > rate_hi)
    qd_blocked = jnp.where(blocked, jnp.clip(qd, rate_lo, rate_hi), 0.0)
    jac_free = jnp.where(blocked[None, :], 0.0, jac)
    rest = dx - matmul(jac, qd_blocked)
    qd_free = matmul(jnp.linalg.pinv(jac_free), rest)
    qd = jnp.clip(jnp.where(blocked, qd_blocked, qd_free), rate_lo, rate_hi)
    roll = jnp.clip(roll_rate, (lower[3] - q[3]) / dt, (upper[3] - q[3]) / dt)
    return jnp.concatenate([qd, roll[None]])


_solve_jit = jax.jit(_solve)


def joint_velocity(q, end_effector_velocity, vehicle_velocity, *, dt: float, roll_rate=0.0, rotation=None,
                   vehicle_angular_velocity=None, tool: float = GRIPPER_LENGTH, lower=None, upper=None):
    """Eq. 11 with joint limits: joint rates ``(4,)`` [rad/s] for the end-effector to move at
    ``end_effector_velocity (3,)`` [m/s] while the vehicle moves at ``vehicle_velocity (3,)`` [m/s].

    Both velocities are in one frame (the valve or world frame of the 8-DoF skill); ``rotation (3, 3)``
    is the vehicle body -> that frame rotation (identity when None), so the arm must produce
    ``R^T (v_ee - v_vehicle) - omega x p_ee(q)`` in the body frame (``vehicle_angular_velocity (3,)``
    [rad/s] in the body frame, zero when None; the papers' controller leaves this term out).
    ``roll_rate`` [rad/s] drives the wrist roll directly. ``dt`` [s] is the control period over which
    the limits (``lower``/``upper`` (4,), default the ECA's, inf for none) are respected."""
    q = _validate_q(q)
    dx = manipulator_command(end_effector_velocity, vehicle_velocity)
    check_shape("end_effector_velocity", end_effector_velocity, (3,))
    check_shape("vehicle_velocity", vehicle_velocity, (3,))
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a positive finite control period [s], got {dt!r}")
    check_array("roll_rate", roll_rate, (), what="wrist roll rate [rad/s]")
    dtype = q.dtype
    dx = jnp.asarray(dx, dtype)
    if rotation is not None:
        check_array("rotation", rotation, (3, 3), what="vehicle body -> skill frame rotation")
        dx = matmul(jnp.asarray(rotation, dtype).T, dx)
    if vehicle_angular_velocity is not None:
        check_array("vehicle_angular_velocity", vehicle_angular_velocity, (3,), what="body rates [rad/s]")
        dx = dx - jnp.cross(jnp.asarray(vehicle_angular_velocity, dtype), _position(q, tool))
    bounds = []
    for name, value, default in (("lower", lower, LOWER), ("upper", upper, UPPER)):
        value = default if value is None else value
        check_shape(name, value, (NUM_JOINTS,), what="joint limits [rad] (inf: none)")
        v = concrete(value)
        if v is not None and np.isnan(v).any():
            raise ValueError(f"{name}: expected joint limits (inf for none), got NaN entries: {v}")
        bounds.append(jnp.asarray(value, dtype))
    lo_c, hi_c = concrete(bounds[0]), concrete(bounds[1])
    if lo_c is not None and hi_c is not None and np.any(lo_c > hi_c):
        raise ValueError(f"lower, upper: expected lower <= upper, got {lo_c} and {hi_c}")
    return _solve_jit(q, dx, jnp.asarray(roll_rate, dtype), dt, float(tool), bounds[0], bounds[1])


def within_limits(q, lower=None, upper=None):
    """``(...,)`` bool: every joint of ``q (..., 4)`` inside ``[lower, upper]`` (default the ECA's)."""
    check_array("q", q, (..., NUM_JOINTS))
    lo = LOWER if lower is None else np.asarray(lower)
    hi = UPPER if upper is None else np.asarray(upper)
    q = jnp.asarray(q)
    return jnp.all((q >= lo) & (q <= hi), axis=-1)
