"""Target (valve) frames: demonstrations are learned in the valve frame, so a reproduction follows a
moved valve (Carrera et al. 2012 eq. 1, the valve-frame transform; Carrera et al. 2014 §III-F).

A frame is a position ``(3,)`` [m] and a yaw ``()`` [rad] about the NED z axis (the panel is vertical,
so roll and pitch of the valve frame are zero). The 8-DoF layout of the 2014 paper is
``[auv_x, auv_y, auv_z, auv_yaw, ee_x, ee_y, ee_z, ee_roll]``: both positions rotate and translate,
the AUV yaw shifts by the frame's yaw (wrapped), the end-effector roll is relative to the valve
handle already and is unchanged.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from vjax.dmp.model import wrap_angle
from vjax.numerics import matmul
from vjax.validation import check_array, check_instance

POSE8_NAMES = ("auv_x", "auv_y", "auv_z", "auv_yaw", "ee_x", "ee_y", "ee_z", "ee_roll")
POSE8_ANGLE_DIMS = (3, 7)


@struct.dataclass
class TargetFrame:
    position: jnp.ndarray
    yaw: jnp.ndarray


def validate_frame(frame: TargetFrame, name: str = "frame") -> None:
    """A :class:`TargetFrame`: position ``(3,)`` [m] and yaw ``()`` [rad], finite (values where concrete)."""
    check_instance(name, frame, TargetFrame)
    check_array(f"{name}.position", frame.position, (3,), what="the target's position (x, y, z) [m]")
    check_array(f"{name}.yaw", frame.yaw, (), what="the target's yaw about z [rad]")


def _check_points(name: str, points, width: int, what: str):
    check_array(name, points, (..., width), what=what)
    return jnp.asarray(points)


def yaw_rotation(yaw):
    """Rotation matrix ``(3, 3)`` about z by ``yaw``."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])


def points_to_frame(points, frame: TargetFrame):
    """World points ``(..., 3)`` -> target-frame points: R(yaw)^T (p - position) (validated)."""
    validate_frame(frame)
    points = _check_points("points", points, 3, "points (x, y, z) [m]")
    return matmul(points - frame.position, yaw_rotation(frame.yaw))


def points_from_frame(points, frame: TargetFrame):
    """Target-frame points ``(..., 3)`` -> world points (validated)."""
    validate_frame(frame)
    points = _check_points("points", points, 3, "points (x, y, z) [m]")
    return matmul(points, yaw_rotation(frame.yaw).T) + frame.position


def pose8_to_frame(pose, frame: TargetFrame):
    """World 8-DoF poses ``(..., 8)`` -> target frame (validated)."""
    validate_frame(frame)
    pose = _check_points("pose", pose, 8, "the 8-DoF layout " + ", ".join(POSE8_NAMES))
    auv = points_to_frame(pose[..., 0:3], frame)
    ee = points_to_frame(pose[..., 4:7], frame)
    yaw = wrap_angle(pose[..., 3] - frame.yaw)
    return jnp.concatenate([auv, yaw[..., None], ee, pose[..., 7:8]], axis=-1)


def pose8_from_frame(pose, frame: TargetFrame):
    """Target-frame 8-DoF poses ``(..., 8)`` -> world (validated)."""
    validate_frame(frame)
    pose = _check_points("pose", pose, 8, "the 8-DoF layout " + ", ".join(POSE8_NAMES))
    auv = points_from_frame(pose[..., 0:3], frame)
    ee = points_from_frame(pose[..., 4:7], frame)
    yaw = wrap_angle(pose[..., 3] + frame.yaw)
    return jnp.concatenate([auv, yaw[..., None], ee, pose[..., 7:8]], axis=-1)
