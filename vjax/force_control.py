"""Hybrid force/motion control of the valve-turning phase: Kormushev et al., "Robot Learning for
Persistent Autonomy" §3.6, eq. 2 (after Raibert & Craig 1981):

    F_con = F_des + k_p (F_des - F_act),   T_con = T_des + k_p (T_des - T_act)

on the force-controlled axes of the task frame, and motion (PD position) control on the others,
selected per axis by a diagonal selection matrix S (here a 0/1 vector ``selection (6,)``, order
(x, y, z, roll, pitch, yaw) of the task frame: 1 force/torque, 0 motion):

    command = S (W_des + k_p (W_des - W_act)) + (I - S) (K_P e + K_D edot + feedforward).

The chapter's task frame is the gripper's initial pose, z normal to the palm (the approach axis):
"Forces and torques are controlled in the 5-axes while motion is controlled around the z-axis in order
to turn the valve" (:func:`turning_selection`); "A desired normal force is set along the z-axis ...
Zero forces and torques are specified along the x- and y-axes". :func:`approach_selection` is the
issue's variant: force along the approach axis only, motion in the other five.

Conventions: ``measured`` is the F/T reading of the contact wrench, the wrench the end-effector exerts
on the environment (positive along the approach axis when pushing); ``command`` is the wrench the arm
and vehicle apply to the end-effector. Errors are ``reference - actual`` [m, rad], rates [m/s, rad/s].

Steady state (documented tolerance): on a static frictionless contact the end-effector comes to rest,
so command = reaction, F_des + k_p (F_des - F_act) = F_act, hence F_act = F_des EXACTLY for any k_p >
-1 (the feedforward F_des removes the steady-state error of a pure P force loop); what remains is the
transient and the sensor noise. On a motion axis at constant reference velocity v under linear drag c
the PD leaves e = c v / K_P unless the drag is fed forward. tests/test_force_control.py checks both
on a mass-spring wall (relative force error < 1e-4 after settling; the position error c v / K_P to
1e-6 m). The law has no damping of its own along the force axes: the contact must be damped by the
environment (water drag here) or by the caller.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vjax.validation import check_array, concrete

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


def approach_selection(axis: int = 2):
    """``(6,)``: force control along the translational ``axis`` (default z, the approach), motion
    elsewhere."""
    if isinstance(axis, bool) or not isinstance(axis, int) or not 0 <= axis <= 2:
        raise ValueError(f"axis: expected 0, 1 or 2 (x, y, z of the task frame), got {axis!r}")
    return jnp.zeros(6).at[axis].set(1.0)


def turning_selection():
    """``(6,)``: the chapter's turning phase: forces and torques on 5 axes, motion about the task
    frame's z axis (the approach axis; index 5 of :data:`AXES`), about which the wrist turns the valve."""
    return jnp.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])


def _law(selection, desired, measured, force_gain, pose_error, velocity_error, kp, kd, feedforward):
    force = desired + force_gain * (desired - measured)
    motion = kp * pose_error + kd * velocity_error + feedforward
    return selection * force + (1.0 - selection) * motion


_law_jit = jax.jit(_law)


def hybrid_force_motion(selection, desired_wrench, measured_wrench, force_gain, pose_error, velocity_error,
                        position_gain, velocity_gain, feedforward=None):
    """Eq. 2 on the selected axes, PD motion control on the others; every argument ``(6,)`` in the task
    frame (forces [N], torques [N m], gains ``force_gain`` k_p [-] (> -1), ``position_gain`` [N/m, N m/rad],
    ``velocity_gain`` [N s/m, N m s/rad], ``feedforward`` [N, N m], zero when None). Returns the
    command wrench ``(6,)``. Validated, then jitted; the core :func:`_law` is pure (vmap it)."""
    check_array("selection", selection, (6,), what="1 force-controlled, 0 motion-controlled, per axis")
    values = concrete(selection)
    if values is not None and not np.all((values == 0) | (values == 1)):
        raise ValueError(f"selection: expected entries 0 (motion) or 1 (force), got {values}")
    names = ("desired_wrench", "measured_wrench", "force_gain", "pose_error", "velocity_error", "position_gain",
             "velocity_gain")
    args = (desired_wrench, measured_wrench, force_gain, pose_error, velocity_error, position_gain, velocity_gain)
    for name, value in zip(names, args):
        check_array(name, value, (6,), what="one entry per task axis (x, y, z, roll, pitch, yaw)")
    k = concrete(force_gain)
    if k is not None and np.any(k <= -1):
        raise ValueError(f"force_gain: expected k_p > -1 (the loop gain 1 + k_p must be positive), got {k}")
    if feedforward is None:
        feedforward = jnp.zeros(6)
    else:
        check_array("feedforward", feedforward, (6,), what="motion-axis feedforward wrench")
    dtype = jnp.result_type(*[jnp.asarray(a).dtype for a in (selection, *args)], jnp.zeros(()).dtype)
    return _law_jit(*(jnp.asarray(a, dtype) for a in (selection, *args, feedforward)))
