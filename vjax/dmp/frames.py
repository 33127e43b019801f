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

POSE8_NAMES = ("auv_x", "auv_y", "auv_z", "auv_yaw", "ee_x", "ee_y", "ee_z", "ee_roll")
POSE8_ANGLE_DIMS = (3, 7)


@struct.dataclass
class TargetFrame:
    position: jnp.ndarray
    yaw: jnp.ndarray


def yaw_rotation(yaw):
    """Rotation matrix ``(3, 3)`` about z by ``yaw``."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])


def points_to_frame(points, frame: TargetFrame):
    """World points ``(..., 3)`` -> target-frame points: R(yaw)^T (p - position)."""
    return matmul(jnp.asarray(points) - frame.position, yaw_rotation(frame.yaw))


def points_from_frame(points, frame: TargetFrame):
    """Target-frame points ``(..., 3)`` -> world points."""
    return matmul(jnp.asarray(points), yaw_rotation(frame.yaw).T) + frame.position


def pose8_to_frame(pose, frame: TargetFrame):
    """World 8-DoF poses ``(..., 8)`` -> target frame."""
    pose = jnp.asarray(pose)
    auv = points_to_frame(pose[..., 0:3], frame)
    ee = points_to_frame(pose[..., 4:7], frame)
    yaw = wrap_angle(pose[..., 3] - frame.yaw)
    return jnp.concatenate([auv, yaw[..., None], ee, pose[..., 7:8]], axis=-1)


def pose8_from_frame(pose, frame: TargetFrame):
    """Target-frame 8-DoF poses ``(..., 8)`` -> world."""
    pose = jnp.asarray(pose)
    auv = points_from_frame(pose[..., 0:3], frame)
    ee = points_from_frame(pose[..., 4:7], frame)
    yaw = wrap_angle(pose[..., 3] + frame.yaw)
    return jnp.concatenate([auv, yaw[..., None], ee, pose[..., 7:8]], axis=-1)
