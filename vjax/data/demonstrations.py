"""Synthetic, human-like demonstrations of the valve-reaching task (deterministic given a PRNG key).

Modelled on the demonstrations of Ahmadzadeh et al. (ICRA 2013, Fig. 2: several demonstrations from
different initial positions to a T-bar valve) and Carrera et al. (2014, §IV: 3 demonstrations, 8 DoF in
the valve frame). Everything is expressed in the valve frame (valve at the origin, approach along +x
from x < 0). Each demonstration:

* starts at a random initial position (and, for 8 DoF, AUV yaw and end-effector roll),
* follows a minimum-jerk profile through a pre-grasp via point 0.1 m in front of the valve,
* carries a human-like lateral deviation (a smooth bump of a few cm in a random direction that
  vanishes at both ends), a random duration (different lengths) and 1 mm measurement noise,
* aligns the end-effector roll with the T-bar handle (``handle_roll``) by the end, possibly crossing
  +-pi on the way (the roll is reported wrapped to [-pi, pi)).

For 8 DoF the AUV moves from a random start to a station-keeping pose 0.9 m in front of the valve
while the arm reaches, its motion starting later than the AUV's.
"""

from __future__ import annotations

import jax
import numpy as np

from vjax.dmp.model import wrap_angle

PRE_GRASP = np.array([-0.1, 0.0, 0.0])
AUV_STATION = np.array([-0.9, 0.0, 0.0])


def _minimum_jerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def _reach_path(start, u, bump):
    """Start -> pre-grasp (first 80 % of the profile) -> valve, plus a lateral bump ``(3,)``."""
    first = _minimum_jerk(u / 0.8)
    second = _minimum_jerk((u - 0.8) / 0.2)
    path = start + (PRE_GRASP - start) * first[:, None] + (0.0 - PRE_GRASP) * second[:, None]
    return path + np.sin(np.pi * np.clip(u / 0.8, 0, 1))[:, None] ** 2 * bump


def valve_reaching_demonstrations(key, num_demos: int = 3, num_dofs: int = 3, dt: float = 0.05,
                                  duration_range_s=(8.0, 12.0), handle_roll: float = 0.0,
                                  noise_m: float = 0.001):
    """M demonstrations ``(times, positions)``: lists of ``(T_m,)`` and ``(T_m, D)``, D = 3 or 8."""
    if num_dofs not in (3, 8):
        raise ValueError(f"num_dofs must be 3 (end-effector position) or 8 (AUV + end-effector), got {num_dofs}")
    if num_demos < 1:
        raise ValueError(f"num_demos must be >= 1, got {num_demos}")
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())
    times, positions = [], []
    for _ in range(num_demos):
        duration = rng.uniform(*duration_range_s)
        t = np.arange(0.0, duration + 1e-9, dt)
        u = t / t[-1]
        start = np.array([-0.6, 0.0, 0.0]) + rng.uniform([-0.15, -0.25, -0.2], [0.15, 0.25, 0.2])
        direction = rng.standard_normal(3)
        direction[0] = 0.0
        bump = 0.03 * rng.uniform(0.5, 1.5) * direction / np.linalg.norm(direction)
        if num_dofs == 3:
            ee_local = _reach_path(start, u, bump)
            pose = ee_local
        else:
            auv_start = AUV_STATION + np.array([-0.8, 0.0, 0.0]) + rng.uniform([-0.3, -0.3, -0.2], [0.3, 0.3, 0.2])
            auv_yaw0 = rng.uniform(-0.4, 0.4)
            auv_profile = _minimum_jerk(u / 0.7)
            auv = auv_start + (AUV_STATION - auv_start) * auv_profile[:, None]
            auv_yaw = auv_yaw0 * (1 - auv_profile)
            arm_u = np.clip((u - 0.2) / 0.8, 0, 1)  # the arm starts after the vehicle
            ee_start = auv_start + np.array([0.5, 0.0, 0.3])
            ee = _reach_path(ee_start, arm_u, bump)
            ee = np.where(arm_u[:, None] > 0, ee, ee_start + (auv - auv_start))  # carried by the AUV before
            roll0 = handle_roll + rng.choice([-1.0, 1.0]) * rng.uniform(2.4, 3.0)  # may start across +-pi
            roll = roll0 + (handle_roll - roll0) * _minimum_jerk(arm_u)[:]
            pose = np.concatenate([auv, auv_yaw[:, None], ee, roll[:, None]], axis=1)
        pose = pose + noise_m * rng.standard_normal(pose.shape)
        if num_dofs == 8:
            pose[:, 3] = np.asarray(wrap_angle(pose[:, 3]))
            pose[:, 7] = np.asarray(wrap_angle(pose[:, 7]))
        times.append(t)
        positions.append(pose)
    return times, positions


def mean_demonstration(positions, num_points: int = 200):
    """The mean of M demonstrations after resampling each to ``num_points`` in normalised time ``(P, D)``."""
    resampled = []
    for p in positions:
        t_old = np.linspace(0.0, 1.0, p.shape[0])
        t_new = np.linspace(0.0, 1.0, num_points)
        resampled.append(np.stack([np.interp(t_new, t_old, p[:, d]) for d in range(p.shape[1])], axis=1))
    return np.mean(resampled, axis=0)

