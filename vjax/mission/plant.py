"""The robot and its world as the mission sees them: the MJX world of :mod:`vjax.sim.env` (public API:
``reset``, ``step``, ``initial_data``, ``default_params``; ``arm="actuated"``, the panel's 4 valves) and
the readings every level needs, in NED (world) and the valve frame.

The panel is a fixed body of the MJCF (at ``panel_pos_ned``, facing -north), so a panel pose uncertainty
is drawn as the vehicle's start pose relative to it, and the 2013 valve oscillation (a relative motion
between valve and robot) enters as a periodic push on the vehicle (``State.info['qfrc_external']``, the
world's disturbance input) of the force that would move the free vehicle by ``a sin(w t)`` along the
panel normal and across it. The mission's grasp torque on the valve also enters there (:mod:`.mission`).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from vjax.sim import mjcf
from vjax.sim.env import World
from vjax.sim.frames import FLIP

GRASP_ARM = (0.0, 1.0, 0.57, 0.0)  # [rad] joint angles with the gripper axis along body x (forward)


@functools.lru_cache(maxsize=8)
def make_world(timestep: float = 0.01, substeps: int = 5) -> World:
    """The mission's MJX world (cached per ``(timestep, substeps)``): the actuated ECA arm and the panel."""
    return World(config=mjcf.WorldConfig(arm="actuated", panel=True, timestep=timestep), substeps=substeps)


class Indices:
    """Static indices of a world (NumPy ints, read at trace time)."""

    def __init__(self, world: World):
        m = world.mj_model
        self.tip = m.site("ee_tip").id
        self.gripper = m.body("gripper").id
        self.ft = m.site("ft").id
        self.handles = np.array([m.geom(f"handle{i + 1}").id for i in range(world.n_valves)])
        self.valve_dofs = np.asarray(world.layout.valve_dofs)
        self.roll_dof = int(m.jnt_dofadr[m.joint("roll").id])
        self.nv = m.nv
        self.panel_north = float(world.config.panel_pos_ned[0])


def to_ned(v_mj):
    return v_mj * jnp.asarray([1.0, -1.0, -1.0], v_mj.dtype)


def tip_ned(ix: Indices, d: mjx.Data):
    return to_ned(d.site_xpos[ix.tip])


def tip_jacobian(model, ix: Indices, d: mjx.Data):
    """``(nv, 3)`` the translational Jacobian of the tip (MuJoCo world frame): a force F [N] at the tip is the
    generalised force ``J @ F``."""
    return mjx.jac(model, d, d.site_xpos[ix.tip], jnp.asarray(ix.gripper))[0]


def gripper_axis_ned(ix: Indices, d: mjx.Data):
    return to_ned(d.site_xmat[ix.ft].reshape(3, 3)[:, 2])


def handle_ned(ix: Indices, d: mjx.Data, valve):
    return to_ned(d.geom_xpos[jnp.asarray(ix.handles)[valve]])


def ft_ned(ix: Indices, d: mjx.Data, ft_site):
    """The F/T reading ``(6,)`` (site frame) rotated into NED: force, torque."""
    r = jnp.asarray(FLIP, d.qpos.dtype) @ d.site_xmat[ix.ft].reshape(3, 3)
    return jnp.concatenate([r @ ft_site[:3], r @ ft_site[3:]])


def valve_handles_ned(world: World) -> np.ndarray:
    """``(n_valves, 3)`` handle centres in NED at valve angle 0 (from the MJCF layout)."""
    pos = np.asarray(world.config.panel_pos_ned, float)
    return np.array([[pos[0] - z, x, pos[2] - y] for x, y, z in mjcf.VALVE_LAYOUT])


def arm_tip_body(q):
    """The tip in the body frame (FRD) [m]: :mod:`vjax.arm`'s forward kinematics (2014 eq. 11's model)."""
    from vjax import arm
    return arm._kinematics(q, float(arm.GRIPPER_LENGTH))[:3, 3]
