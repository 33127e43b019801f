"""The one place where vjax.auv's NED frames meet MuJoCo's z-up frames.

vjax.auv (Fossen 2011, "Handbook of Marine Craft Hydrodynamics and Motion Control", §2.1) uses a
North-East-Down world frame and a body frame x forward, y starboard, z down (FRD). MuJoCo's viewer
and gravity assume z up, so the MJX world uses

    world:  x_mj = x_N,   y_mj = -y_E,   z_mj = -z_D      (x north, y west, z up)
    body:   x_mj = x_F,   y_mj = -y_R,   z_mj = -z_D      (x forward, y port, z up: FLU)

i.e. both frames are turned by pi about their x axis: p_mj = P p_ned with P = diag(1, -1, -1). P is a
proper rotation (det P = +1), so it maps cross products to cross products and angular velocities,
forces and moments transform exactly like positions. A rotation R_b^n of vjax.auv becomes
R_mj = P R_b^n P (body FLU -> world z-up).

MuJoCo's free joint (MuJoCo documentation, "Floating objects"): ``qpos[0:3]`` is the body-frame
origin in the world frame, ``qpos[3:7]`` the body orientation quaternion (w, x, y, z),
``qvel[0:3]`` the origin's linear velocity IN THE WORLD FRAME and ``qvel[3:6]`` the angular velocity
IN THE BODY FRAME. Fossen's nu is body-frame linear and angular velocity, so

    nu = J(q) qvel[0:6],   J(q) = blockdiag(P R_mj^T, P)   (6 x 6)

is the Jacobian every vehicle term of :mod:`vjax.sim.hydro` maps through (forces: Q = J^T tau;
added mass: J^T M_A J). Every conversion in vjax.sim calls the functions below; nothing else knows P.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from vjax.numerics import matmul

# diag(1, -1, -1): NED <-> MuJoCo world, FRD <-> FLU body (a rotation by pi about x).
FLIP = np.diag([1.0, -1.0, -1.0])
FLIP6 = np.diag([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])


def vec_ned_to_mj(v):
    """A vector ``(..., 3)`` (position, velocity, force, moment) from NED/FRD to MuJoCo world/body axes."""
    return v * jnp.asarray([1.0, -1.0, -1.0], dtype=jnp.result_type(v, jnp.float32))


vec_mj_to_ned = vec_ned_to_mj  # P is its own inverse


def quat_to_mat(quat):
    """Rotation matrix ``(3, 3)`` of a unit quaternion (w, x, y, z) (MuJoCo's convention)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def mat_to_quat(r):
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix ``(3, 3)`` (NumPy; Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = np.zeros(4)
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_ned_to_mj(r_ned):
    """R_mj = P R_b^n P ``(3, 3)``."""
    p = jnp.asarray(FLIP, r_ned.dtype)
    return matmul(p, matmul(r_ned, p))


def eta_to_qpos(eta):
    """vjax.auv pose ``eta (6,)`` [m, rad] (NED, ZYX Euler) -> free-joint ``qpos (7,)`` (JAX, differentiable)."""
    eta = jnp.asarray(eta)
    return jnp.concatenate([vec_ned_to_mj(eta[:3]), _euler_to_quat_mj(eta[3], eta[4], eta[5])])


def _euler_to_quat_mj(phi, theta, psi):
    """The free joint's quaternion (w, x, y, z) of the ZYX Euler angles, JAX, valid at every angle
    (yaw = +-pi included, where a trace-based matrix-to-quaternion formula breaks down).

    q_ned = q_z(psi) q_y(theta) q_x(phi) is the quaternion of R_b^n
    (:func:`vjax.auv.fossen.rotation_matrix`); the MuJoCo rotation P R_b^n P, with P = FLIP the
    rotation by pi about x (quaternion p = (0, 1, 0, 0)), is p q_ned p^-1 = (w, x, -y, -z)."""
    cf, sf = jnp.cos(phi / 2), jnp.sin(phi / 2)
    ct, st = jnp.cos(theta / 2), jnp.sin(theta / 2)
    cp, sp = jnp.cos(psi / 2), jnp.sin(psi / 2)
    w = cp * ct * cf + sp * st * sf
    x = cp * ct * sf - sp * st * cf
    y = cp * st * cf + sp * ct * sf
    z = sp * ct * cf - cp * st * sf
    return jnp.stack([w, x, -y, -z])


def qpos_rotation_ned(qpos):
    """R_b^n ``(3, 3)`` (FRD body -> NED) of the free joint's quaternion ``qpos[3:7]``."""
    p = jnp.asarray(FLIP, qpos.dtype)
    return matmul(p, matmul(quat_to_mat(qpos[3:7]), p))


def qpos_to_eta(qpos):
    """Free-joint ``qpos (7,)`` -> vjax.auv pose ``eta (6,)`` (NED position, ZYX Euler angles [rad])."""
    r = qpos_rotation_ned(qpos)
    phi = jnp.arctan2(r[2, 1], r[2, 2])
    theta = -jnp.arcsin(jnp.clip(r[2, 0], -1.0, 1.0))
    psi = jnp.arctan2(r[1, 0], r[0, 0])
    return jnp.concatenate([vec_mj_to_ned(qpos[:3]), jnp.stack([phi, theta, psi])])


def velocity_jacobian(quat):
    """J ``(6, 6)`` with nu (FRD body velocity at the body origin) = J qvel[0:6] (module docstring)."""
    r = quat_to_mat(quat)
    p = jnp.asarray(FLIP, r.dtype)
    zero = jnp.zeros((3, 3), r.dtype)
    return jnp.block([[matmul(p, r.T), zero], [zero, p]])


def qvel_to_nu(qpos, qvel):
    """Free-joint ``qpos (7,)``, ``qvel (6,)`` -> Fossen's body velocity ``nu (6,)`` (FRD) [m/s, rad/s]."""
    return matmul(velocity_jacobian(qpos[3:7]), qvel[:6])


def nu_to_qvel(qpos, nu):
    """Inverse of :func:`qvel_to_nu` (J is orthogonal: J^-1 = J^T)."""
    return matmul(velocity_jacobian(qpos[3:7]).T, nu)
