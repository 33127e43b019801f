"""Execution level: the controllers that turn the layers' references into thruster forces and joint
targets (Kormushev et al., "Robot Learning for Persistent Autonomy" §2, execution level).

* **Vehicle**: a PD(+I) station keeper on (x, y, z, yaw) with the errors in the body frame, its wrench
  ``(X, Y, Z, N)`` [N, N m] allocated to the 5 thrusters by the pseudo-inverse of the configuration
  matrix (:func:`vjax.auv.controller.allocation_matrix`). With ``health_aware``
  (:func:`allocate`) the pseudo-inverse of B diag(health) instead (the broken thruster's column removed), the
  re-allocation of the fault-recovery switch; the switch itself (``MissionConfig.recovery``: none, the learned
  policy, the re-allocation) is :func:`vjax.mission.recovery.vehicle_thrust`.
* **Arm**: Carrera et al. 2014 eq. 11, qdot = J+ xdot with the joint limits of :mod:`vjax.arm`; the
  Cartesian command is the skill's end-effector velocity minus the vehicle's (§III-F) plus a
  proportional correction of the tip error, all in the vehicle body frame (FRD); the joint targets of
  the world's position servos are q_ref + qdot dt with q_ref the previous target (the mission keeps it within a
  clamp of the measured q, :mod:`.mission`); the rate limit scales the whole qdot (direction kept).
* **Hybrid force/motion** (chapter eq. 2, :func:`vjax.force_control._law`): along the approach axis the
  command is F_des + k_p (F_des - F_act) (the vehicle pushes: PANDORA's surge push), motion control on
  the other axes.

Frames: NED world, FRD body (vjax.auv); the valve frame is NED turned by the valve yaw about z, origin
at the handle centre, x into the panel. Units: m, rad, s, N.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from vjax import arm
from vjax.auv.controller import CONTROLLED_DOFS
from vjax.force_control import _law, approach_selection
from vjax.numerics import matmul
from vjax.validation import check_range


@dataclasses.dataclass(frozen=True)
class Gains:
    """Static controller gains. Vehicle PD per (x, y, z, yaw) [N/m, N s/m; N m/rad, N m s/rad], integral
    [N/(m s)] with its clamp [m s]; the arm's tip-error gain [1/s] and rate clamp [rad/s] (the force loop's k_p
    is ``MissionConfig.force_gain``, a traced number)."""

    kp: tuple = (120.0, 120.0, 150.0, 60.0)
    kd: tuple = (200.0, 200.0, 200.0, 50.0)
    ki: tuple = (4.0, 4.0, 10.0, 1.0)
    integral_limit: float = 2.0
    arm_kp: float = 2.0
    arm_rate_limit: float = 1.0


def yaw_matrix(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def vehicle_wrench(gains: Gains, integral, eta, nu, target, force_axis=None, dt: float = 0.05):
    """Station keeping: ``eta, nu (6,)`` NED pose / FRD velocity, ``target (4,)`` (x, y, z, yaw) NED.
    ``force_axis``: None, or ``(surge_force,)`` [N] that replaces the surge (body x) PD term (the hybrid
    push). Returns ``(integral (4,), wrench (4,) = X, Y, Z, N)``."""
    c, s = jnp.cos(eta[5]), jnp.sin(eta[5])
    dx, dy = target[0] - eta[0], target[1] - eta[1]
    error = jnp.stack([c * dx + s * dy, -s * dx + c * dy, target[2] - eta[2], wrap(target[3] - eta[5])])
    integral = jnp.clip(integral + dt * error, -gains.integral_limit, gains.integral_limit)
    velocity = jnp.stack([nu[0], nu[1], nu[2], nu[5]])
    wrench = (jnp.asarray(gains.kp) * error + jnp.asarray(gains.ki) * integral - jnp.asarray(gains.kd) * velocity)
    if force_axis is not None:
        wrench = wrench.at[0].set(force_axis)
        integral = integral.at[0].set(0.0)
    return integral, wrench


def allocate(configuration, wrench, health, health_aware):
    """Thruster commands ``(5,)`` [N] for ``wrench (4,)`` (X, Y, Z, N): pinv(B_c) w, or pinv(B_c diag(h)) w
    when ``health_aware`` (``configuration (6, 5)``, ``health (5,)``; ``health_aware`` a Python bool or a traced
    0 / 1: the matrix is selected by ``jnp.where``, one pseudo-inverse)."""
    b = jnp.asarray(configuration)[np.asarray(CONTROLLED_DOFS)]
    aware = b * jnp.where(health > 0.05, health, 0.0)[None, :]
    b = jnp.where(jnp.asarray(health_aware, jnp.float32) > 0.5, aware, b)
    return matmul(jnp.linalg.pinv(b), wrench)


def hybrid_push(desired_n, measured_n, force_gain):
    """Chapter eq. 2 on the approach axis (selection (1, 0, ..., 0)): the surge force [N] commanded."""
    sel = approach_selection(0)
    w = _law(sel, jnp.zeros(6).at[0].set(desired_n), jnp.zeros(6).at[0].set(measured_n), force_gain,
             jnp.zeros(6), jnp.zeros(6), 0.0, 0.0, jnp.zeros(6))
    return w[0]


MAX_JOINT_MARGIN_RAD = 0.5  # [rad] below half the ECA's narrowest joint range (joint 2: 1.55 rad)


def arm_targets(gains: Gains, q, tip_body, tip_target_body, ee_velocity_body, roll_rate, dt: float,
                axis_mask=None, kp=None, margin=0.0):
    """Eq. 11 with limits: joint targets ``(4,)`` for the position servos. ``q (4,)`` joint angles, ``tip_body``
    and ``tip_target_body (3,)`` the tip and its reference in the body frame (FRD) [m], ``ee_velocity_body
    (3,)`` the skill's tip velocity relative to the vehicle [m/s], ``roll_rate`` [rad/s]; ``axis_mask (3,)``
    zeroes the Cartesian command on force-controlled axes; ``kp`` [1/s] overrides ``gains.arm_kp`` (1/dt: the
    servos' target is the tip target itself, the contact hold); ``margin`` [rad] (>= 0) moves the joint limits that
    far inside the ECA's stops (``MissionConfig.joint_margin_rad``). Returns ``(targets (4,), qdot (4,))``."""
    check_range("margin", margin, 0.0, MAX_JOINT_MARGIN_RAD)  # a concrete margin (traced values pass)
    xdot = ee_velocity_body + (gains.arm_kp if kp is None else kp) * (tip_target_body - tip_body)
    if axis_mask is not None:
        xdot = xdot * axis_mask
    lower, upper = jnp.asarray(arm.LOWER, q.dtype) + margin, jnp.asarray(arm.UPPER, q.dtype) - margin
    qd = arm._solve(q, xdot, roll_rate, dt, float(arm.GRIPPER_LENGTH), lower, upper)
    # the rate limit scales the whole vector (a per-joint clip would turn the tip's motion off the commanded
    # direction, e.g. a lateral correction into a pull-back along the push axis)
    qd = qd * jnp.minimum(1.0, gains.arm_rate_limit / (jnp.max(jnp.abs(qd)) + 1e-9))
    qd = jnp.where(jnp.isfinite(qd), qd, 0.0)
    target = jnp.clip(q + qd * dt, lower, upper)
    return target, qd


def grip_force(p, v, grasp_x, stiffness, damping, force_max, axial=1.0):
    """The closed jaws' force on the tip ``(3,)`` [N] (valve frame: x along the valve axis into the panel), given
    the tip's offset ``p (3,)`` [m] from the handle centre and velocity ``v (3,)`` [m/s]: a damped spring
    (``stiffness`` [N/m], ``damping`` [N s/m]) to the grasp point ``(grasp_x, 0, 0)``, saturated at ``force_max``
    (the jaws slip above it). Laterally (y, z) it holds the tip on the valve axis; along x (``axial`` 1) it only
    resists a pull-off (the tip behind the grasp point, the force >= 0): a bar enclosed by the closed jaws cannot
    leave them backwards, while the push into the panel is the contact's."""
    f = -stiffness * (p - jnp.stack([grasp_x, 0.0, 0.0]).astype(p.dtype)) - damping * v
    f_ax = jnp.where(p[0] < grasp_x, jnp.maximum(f[0], 0.0), 0.0) * axial
    f = f.at[0].set(f_ax)
    return f * jnp.minimum(1.0, force_max / (jnp.linalg.norm(f) + 1e-9))
