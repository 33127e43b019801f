"""A model-specific step of the MJX I-AUV world's vehicle + actuated arm, with or without the valve panel,
written out component-wise so that a batch of worlds steps in a few fused XLA kernels or in one Pallas
kernel a rollout (:func:`vjax.auv.fused.elementwise_rollout`).

Why: MJX's generic step of this world (8 bodies, nv = 10, 3 joint-limit rows; with the panel 13 bodies,
nv = 14, 31 constraint rows) runs a few hundred small per-world kernels a step (mass matrix, 6-vectors per
body, a Newton solver ``while`` loop that runs until the batch's slowest world converges) and reached
1.47e7 and 3.25e6 world-steps/s on an H100 against issue 11's goals of 4e7 and 1e7 (docs/benchmarks.md:
stock ``mjx.step`` is as slow, so no setting of the world closes the gap). Here every quantity of one
world is a list of scalars, each an array over the worlds (``(N,)``), and every product with a number of
the compiled model (a zero, a one of a rotation by pi) is folded at trace time.

The physics are those of :func:`vjax.sim.hydro.step` followed by ``mjx.euler`` (MuJoCo
documentation, "Computation"; Featherstone, "Rigid Body Dynamics Algorithms", 2008, ch. 5-6 for the
tree's kinematics and bias forces), read from the compiled ``MjModel`` so the two cannot drift:

1. Kinematics: the free joint's pose (its quaternion normalised, as MJX does), each hinge a rotation
   about its axis at its anchor; welded bodies (the arm base, the gripper) merged into their parents
   as one rigid inertia (exact; only the rounding differs). The valves turn about axes fixed on the
   static panel, their centres of mass on the axes (checked): no bias force.
2. Mass matrix M(q) = sum over rigid groups of m Jv^T Jv + Jw^T I Jw at the group's centre of mass,
   plus the dofs' armature, plus the added mass J^T M_A J on the free joint's block
   (:func:`vjax.sim.hydro.added_mass_block`), plus each valve's inertia about its axis.
3. Generalised forces: bias (gravity, Coriolis and centrifugal) from the velocity-product accelerations
   of each group (Jacobian-transpose form of recursive Newton-Euler), the hull's hydrodynamics and
   thrusters (:func:`vjax.sim.hydro.vehicle_force`), buoyancy of hull and links and the links' drag
   (:func:`vjax.sim.hydro.body_wrenches`), the position servos (gain kp, bias -kp q, the control
   clamped to ``ctrlrange``) and the joint and valve damping.
4. Constraints: MuJoCo's soft rows (``solref``, ``solimp``, ``invweight0``, reference safety
   ``timeconst >= 2 h``; MJX constraint.py) and the minimiser of the convex problem MuJoCo's Newton solver
   minimises, 0.5 (a - a0)^T M (a - a0) + sum_rows cost(J a - aref).
   Without the panel: the 3 joint-limit rows; the linear complementarity problem (A + R) f + (J a0 - aref)
   >= 0, f >= 0 is solved exactly by trying all 8 active sets and keeping the one that satisfies it (the
   problem is strictly convex: exactly one does, up to rounding at a boundary, where neighbouring sets
   give the same forces).
   With the panel (31 rows: the valves' friction loss (Huber cost) and limits, a blocked valve's range
   collapsed to [0, 0], the arm's limits, and 5 condim-3 contacts of the end-effector sphere with the 4
   handle capsules and the panel plane, each 4 rows of a pyramidal friction cone in MJX's contact frame:
   ``collision_primitive.sphere_capsule`` / ``plane_sphere``, ``math.make_frame``): a fixed number of Newton
   iterations from a0 with MuJoCo's Hessian M + sum D J J^T over the quadratic rows, each along an exact
   line search of the piecewise-quadratic cost (bracketed Newton steps on its derivative); a world stops
   moving once a step lowers the cost by less than MuJoCo's tolerance x trace(M), as MJX's solver stops.
   Every world runs every iteration (no ``while`` loop), so a batch costs the same whatever its slowest world.
5. Euler, semi-implicit in velocity, with the damping implicit: a = (M + h D)^-1 (qfrc_smooth +
   qfrc_constraint) (``mjx.euler``), then MuJoCo's quaternion integration; the thrusters' exact
   first-order lag (:func:`vjax.auv.thrusters.lag_step`, as :meth:`vjax.sim.env.World.physics_step`).

Use it where speed matters and no gradient is needed (population search, Monte Carlo); the MJX world
stays the reference and the differentiable path.

Not computed: sensors (the force-torque reading does not act on the dynamics; evaluate the MJX world's
forward on a state to read it), MJX's warm start (the Newton iterations start from a0, which changes
only how fast they converge) and the degenerate case of the sphere's centre within 1e-8 m of a handle's
axis (MJX's ``norm`` rounds that distance to 0; 3 cm of penetration). tests/test_sim_fused.py ties the
step to :meth:`vjax.sim.env.World.physics_step` in float64 over random states with active limits, a
current and degraded thrusters; tests/test_sim_fused_panel.py with the end-effector pressed on a locked
and a free valve's handle and on the panel face.

The per-world parameters other than thruster health (added mass, damping, buoyancy, current, arm drag,
the valves' friction, damping and locks) are compiled in as numbers (a :class:`~vjax.sim.hydro.WorldParams`
of one world); health is a lane input, like :mod:`vjax.auv.fused`'s.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from vjax import validation
from vjax.auv import fused as auv_fused
from vjax.auv.fleet import _coriolis_times_velocity  # Fossen's C(nu) nu component-wise: one implementation
from vjax.auv.params import GRAVITY
from vjax.sim import frames, mjcf
from vjax.sim.hydro import WorldParams

NQ, NV, NU, NTHRUST = 11, 10, 4, 5  # vehicle (7 qpos, 6 dofs) + 4 hinges; 4 servos; 5 thrusters
ACTION_SIZE = NTHRUST + NU
_ZERO_TOLERANCE = 1e-12  # constants of the model smaller than this are folded as exact zeros (cos(pi/2))


# -- scalar algebra with trace-time folding of the model's numbers -------------------------------

def _const(x) -> bool:
    return isinstance(x, (int, float))


def _add(a, b):
    if _const(a) and _const(b):
        return a + b
    if _const(a) and a == 0:
        return b
    if _const(b) and b == 0:
        return a
    return a + b


def _sub(a, b):
    if _const(b) and b == 0:
        return a
    if _const(a) and a == 0:
        return -b
    return a - b


def _mul(a, b):
    if _const(a) and _const(b):
        return a * b
    if _const(a):
        a, b = b, a
    if _const(b):
        if b == 0:
            return 0.0
        if b == 1:
            return a
        if b == -1:
            return -a
    return a * b


def _sum(terms):
    out = 0.0
    for t in terms:
        out = _add(out, t)
    return out


def _dot(u, v):
    return _sum(_mul(a, b) for a, b in zip(u, v))


def _cross(u, v):
    return [_sub(_mul(u[1], v[2]), _mul(u[2], v[1])), _sub(_mul(u[2], v[0]), _mul(u[0], v[2])),
            _sub(_mul(u[0], v[1]), _mul(u[1], v[0]))]


def _vadd(u, v):
    return [_add(a, b) for a, b in zip(u, v)]


def _vsub(u, v):
    return [_sub(a, b) for a, b in zip(u, v)]


def _scale(s, u):
    return [_mul(s, a) for a in u]


def _matvec(m, v):
    return [_dot(row, v) for row in m]


def _tmatvec(m, v):
    """m^T v for a 3 x 3 list matrix."""
    return [_dot([m[0][j], m[1][j], m[2][j]], v) for j in range(3)]


def _matmul(a, b):
    return [[_dot(a[i], [b[0][j], b[1][j], b[2][j]]) for j in range(3)] for i in range(3)]


def _numbers(x):
    """A NumPy array as nested Python floats with the tiny entries folded to exact zeros."""
    x = np.where(np.abs(np.asarray(x, dtype=float)) < _ZERO_TOLERANCE, 0.0, np.asarray(x, dtype=float))
    return x.tolist()


def _quat_to_mat(q):
    """MuJoCo's rotation matrix of a unit quaternion (w, x, y, z) given as 4 scalars."""
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def _axis_rotation(axis, angle):
    """Rodrigues' rotation ``(3, 3)`` about the constant unit ``axis`` by the lane ``angle``."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    one_c = 1 - c
    k = [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    return [[_add(_add(_mul(c, float(i == j)), _mul(s, k[i][j])), _mul(one_c, axis[i] * axis[j]))
             for j in range(3)] for i in range(3)]


# -- the model -----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Group:
    """A rigid group: a jointed body and its welded descendants (NumPy numbers, the group's frame)."""

    parent: int  # parent group (-1 for the vehicle)
    pos: list  # (3,) the joint's body origin in the parent group's frame
    rot: list  # (3, 3) its orientation in the parent group's frame (before the hinge turns)
    axis: list  # (3,) hinge axis in the body frame (unused for the vehicle)
    dof: int  # the hinge's dof (the vehicle: -1)
    qpos: int  # the hinge's qpos address (the vehicle: 0)
    mass: float
    com: list  # (3,) centre of mass in the group frame
    inertia: list  # (3, 3) about the centre of mass, group frame


@dataclasses.dataclass(frozen=True)
class _Point:
    """An arm body's centre of mass as a point of a group: buoyancy and drag act there."""

    group: int
    local: list  # (3,) in the group frame
    lift_n: float  # upward buoyancy [N]
    drag: float  # quadratic drag coefficient [N s^2/m^2]


@dataclasses.dataclass(frozen=True)
class _Valve:
    """A valve hinge on the static panel: its axis and anchor are fixed in the world (MuJoCo frame)."""

    dof: int
    qpos: int
    axis: list  # (3,) world
    anchor: list  # (3,) world
    inertia: float  # [kg m^2] about the axis (the armature is added with the other dofs')


@dataclasses.dataclass(frozen=True)
class _Contact:
    """MuJoCo's parameters of one contact pair (condim 3, pyramidal cone; MJX collision_driver.py)."""

    friction: tuple  # (mu1, mu2) tangential
    solref: tuple
    solimp: tuple
    margin: float  # MJX's includemargin (the pair's margin; gap 0: checked)
    invweight: float  # body_invweight0[body1, 0] + body_invweight0[body2, 0]


@dataclasses.dataclass(frozen=True)
class _Handle:
    """A capsule on a valve (geom order: ee sphere first, MJX's sphere_capsule)."""

    valve: int  # index into FusedArmModel.valves
    centre: list  # (3,) the capsule's centre minus the valve's anchor at angle 0 (world)
    direction: list  # (3,) its axis at angle 0 (world)
    half_length: float
    radius: float
    contact: _Contact


@dataclasses.dataclass(frozen=True)
class _Plane:
    """A static plane (geom order: plane first, MJX's plane_sphere)."""

    frame: list  # (3, 3) MJX's contact frame rows: the normal and its two orthogonals
    point: list  # (3,)
    contact: _Contact


@dataclasses.dataclass(frozen=True)
class FusedArmModel:
    """The numbers a fused step needs: the vehicle + arm world's tree and one world's parameters.

    Build it with :func:`fused_arm_model`; it holds Python floats only (compiled into the step)."""

    groups: tuple
    points: tuple
    timestep: float
    gravity: list
    armature: list  # (nv,)
    damping: list  # (nv,)
    servo_kp: list  # (4,)
    ctrl_range: list  # (4,) of (lo, hi) or None
    limits: tuple  # (dof, qpos index, lo, hi, margin, invweight, solref (2,), solimp (5,)) per limited hinge
    added_mass: list  # P M_A P (6, 6) in FLU/z-up axes
    linear_damping: list
    quadratic_damping: list
    configuration: list  # (6, 5) COLA2 B (FRD)
    thrust_min: list
    thrust_max: list
    lag_blend: float
    hull_force_n: float
    hull_centre: list  # (3,) FLU
    current_mj: list  # (3,) MuJoCo world axes
    nq: int = NQ
    nv: int = NV
    valves: tuple = ()  # _Valve per valve hinge (the panel world)
    frictions: tuple = ()  # (dof, frictionloss [N m], invweight, solref (2,), solimp (5,)) per valve
    ee: tuple | None = None  # (group, local (3,), radius [m]) of the end-effector sphere
    handles: tuple = ()  # _Handle per ee-handle contact pair
    planes: tuple = ()  # _Plane per ee-plane contact pair
    solver_iterations: int = 0  # Newton iterations of the panel world's constraint solve (exact line search)
    ls_iterations: int = 0  # bracketed Newton steps of each line search
    unroll_line_search: bool = False  # the line search as straight-line code instead of a loop
    tolerance: float = 1e-8  # the solver's stop (MuJoCo's opt.tolerance, read from the model)

    @property
    def panel(self) -> bool:
        return bool(self.valves)


def _composite(parts):
    """(mass, com (3,), inertia about com (3, 3)) of rigid parts given as (mass, com, inertia) in one frame."""
    mass = sum(p[0] for p in parts)
    com = sum(p[0] * p[1] for p in parts) / mass
    inertia = np.zeros((3, 3))
    for m, c, i in parts:
        r = c - com
        inertia += i + m * (float(r @ r) * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def _check_world(world) -> None:
    from vjax.sim.env import World  # local: env imports the world's modules, not this one

    validation.check_instance("world", world, World)
    config = world.config
    if config.arm != "actuated":
        raise ValueError(f"the fused step is written for the vehicle + actuated arm (WorldConfig(arm='actuated'), "
                         f"with or without the panel); got arm={config.arm!r}")
    m = world.mj_model
    n_valves = len(world.layout.valve_dofs)
    if (m.nq, m.nv, m.nu) != (NQ + n_valves, NV + n_valves, NU):
        raise ValueError(f"expected nq, nv, nu = {(NQ + n_valves, NV + n_valves, NU)}, got {(m.nq, m.nv, m.nu)}")
    if m.opt.disableflags or m.opt.enableflags or m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        raise ValueError("the fused step implements MuJoCo's Euler integrator with the default flags")
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    if m.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or not np.all(m.jnt_type[1:] == hinge):
        raise ValueError("expected a free joint and hinges")
    if np.any(m.jnt_pos[1:] != 0) or np.any(m.qpos0[7:] != 0) or np.any(m.jnt_stiffness != 0):
        raise ValueError("expected hinges at their body origins, with qpos0 = 0 and no springs")
    valve_dofs = set(int(x) for x in world.layout.valve_dofs)
    others = [i for i in range(m.nv) if i not in valve_dofs]
    if np.any(m.dof_frictionloss[others] != 0) or np.any(m.body_gravcomp != 0) or m.neq or m.ntendon:
        raise ValueError("expected friction loss on the valves only, no gravity compensation, equalities or tendons")
    if m.ngeom and np.any((m.geom_contype | m.geom_conaffinity) != 0):
        raise ValueError("expected contacts from explicit <pair>s only (every geom's contype = conaffinity = 0)")
    if config.panel:
        if m.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL or m.opt.noslip_iterations:
            raise ValueError("the fused panel step implements MuJoCo's pyramidal friction cone without noslip")
        if np.any(m.pair_dim != 3) or np.any(m.pair_gap != 0):
            raise ValueError("expected condim-3 contact pairs without gap")
    elif m.npair:
        raise ValueError("expected no contact pairs in the world without the panel")


def _panel_parts(world, leaves, d, body_group, frame):
    """(valves, frictions, valve limits, ee, handles, planes) of the panel world (module docstring)."""
    m = world.mj_model
    valves, frictions, limits = [], [], []
    locked = np.asarray(leaves["valve_locked"], float) > 0.5
    for k, (j, dof) in enumerate(zip(world.layout.valve_joints, world.layout.valve_dofs)):
        j, dof, b = int(j), int(dof), int(m.jnt_bodyid[j])
        axis, anchor = d.xaxis[j].copy(), d.xanchor[j].copy()
        if m.body_weldid[m.body_parentid[b]] != 0 or np.any(m.body_parentid == b):
            raise ValueError("expected each valve body on a static panel, without children")
        if np.linalg.norm(np.cross(axis, d.xipos[b] - anchor)) > 1e-9:
            raise ValueError("expected each valve's centre of mass on its hinge axis (no gravity torque)")
        ri = d.ximat[b].reshape(3, 3)
        inertia = float(axis @ ri @ np.diag(m.body_inertia[b]) @ ri.T @ axis)
        valves.append(_Valve(dof=dof, qpos=int(m.jnt_qposadr[j]), axis=_numbers(axis), anchor=_numbers(anchor),
                             inertia=inertia))
        frictions.append((dof, float(leaves["valve_friction_nm"][k]), float(m.dof_invweight0[dof]),
                          tuple(map(float, m.dof_solref[dof])), tuple(map(float, m.dof_solimp[dof]))))
        lo, hi = (0.0, 0.0) if locked[k] else (-mjcf.VALVE_FREE_RANGE, mjcf.VALVE_FREE_RANGE)
        limits.append((dof, int(m.jnt_qposadr[j]), lo, hi, float(m.jnt_margin[j]), float(m.dof_invweight0[dof]),
                       tuple(map(float, m.jnt_solref[j])), tuple(map(float, m.jnt_solimp[j]))))
    valve_of_body = {int(m.jnt_bodyid[j]): k for k, j in enumerate(world.layout.valve_joints)}
    sphere, capsule, plane = (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_PLANE)
    ee, handles, planes = None, [], []
    for i in range(m.npair):
        g1, g2 = int(m.pair_geom1[i]), int(m.pair_geom2[i])
        if m.geom_type[g1] > m.geom_type[g2]:
            g1, g2 = g2, g1  # MJX orders a pair by geom type (collision_driver.geom_pairs)
        spheres = [g for g in (g1, g2) if m.geom_type[g] == sphere]
        if len(spheres) != 1 or m.geom_bodyid[spheres[0]] not in body_group or (ee is not None and ee[3] != spheres[0]):
            raise ValueError("expected every contact pair between one end-effector sphere on the arm and a handle "
                             "or plane")
        if ee is None:
            g = spheres[0]
            group = body_group[int(m.geom_bodyid[g])]
            gp, gr = frame(group)
            ee = (group, _numbers(gr.T @ (d.geom_xpos[g] - gp)), float(m.geom_size[g, 0]), g)
        mu = np.maximum(m.pair_friction[i, :2], mujoco.mjMINVAL)
        invweight = float(m.body_invweight0[m.geom_bodyid[g1], 0] + m.body_invweight0[m.geom_bodyid[g2], 0])
        contact = _Contact(friction=tuple(map(float, mu)), solref=tuple(map(float, m.pair_solref[i])),
                           solimp=tuple(map(float, m.pair_solimp[i])), margin=float(m.pair_margin[i]),
                           invweight=float(invweight * (1 + mu[0] ** 2) * 2 * mu[0] ** 2 / m.opt.impratio))
        other = g2 if g1 == spheres[0] else g1
        if m.geom_type[other] == capsule and g1 == spheres[0] and int(m.geom_bodyid[other]) in valve_of_body:
            k = valve_of_body[int(m.geom_bodyid[other])]
            anchor = d.xanchor[int(world.layout.valve_joints[k])]
            handles.append(_Handle(valve=k, centre=_numbers(d.geom_xpos[other] - anchor),
                                   direction=_numbers(d.geom_xmat[other].reshape(3, 3)[:, 2]),
                                   half_length=float(m.geom_size[other, 1]), radius=float(m.geom_size[other, 0]),
                                   contact=contact))
        elif m.geom_type[other] == plane and g2 == spheres[0] and m.body_weldid[m.geom_bodyid[other]] == 0:
            normal = [float(x) for x in d.geom_xmat[other].reshape(3, 3)[:, 2]]  # constant: the step's _frame, once
            planes.append(_Plane(frame=_numbers([[float(x) for x in row] for row in _frame(normal)]),
                                 point=_numbers(d.geom_xpos[other]), contact=contact))
        else:
            raise ValueError("expected the end-effector sphere paired with valve handles (capsules) and static planes")
    return tuple(valves), tuple(frictions), limits, ee[:3], tuple(handles), tuple(planes)


def fused_arm_model(world, params: WorldParams | None = None, solver_iterations: int = 8,
                    ls_iterations: int = 8, unroll_line_search: bool = False) -> FusedArmModel:
    """The :class:`FusedArmModel` of ``world`` (a :class:`vjax.sim.env.World` with
    ``WorldConfig(arm="actuated")``, with or without the panel) with the parameters ``params`` of one world
    (default :meth:`~vjax.sim.env.World.default_params`; concrete numbers; ``health`` is ignored here: it is
    a lane input of the step). ``solver_iterations``, ``ls_iterations``: the panel world's Newton
    iterations and the bracketed Newton steps of each exact line search (every world runs them all; the
    world without the panel solves its 3 limit rows exactly and ignores them). ``unroll_line_search``: the
    line search written out as straight-line code rather than a loop (the same arithmetic; on XLA:GPU each
    iteration of a loop is its own kernel launches and a copy of its condition to the host, which bounds the
    step's speed at moderate N). Its compile is far longer: on 2 CPU cores the panel world's rollout did not
    finish compiling in 15 minutes (the loop's: 78 s; 2026-12-25); its GPU speed and compile are unmeasured.
    Raises ``ValueError`` for another world or invalid parameters."""
    _check_world(world)
    solver_iterations = validation.check_int("solver_iterations", solver_iterations, 1)
    ls_iterations = validation.check_int("ls_iterations", ls_iterations, 1)
    if not isinstance(unroll_line_search, bool):
        raise ValueError(f"unroll_line_search: expected True or False, got {unroll_line_search!r}")
    params = world.default_params() if params is None else params
    world._check_single(params)
    leaves = {f.name: validation.concrete(getattr(params, f.name)) for f in dataclasses.fields(params)}
    missing = [k for k, v in leaves.items() if v is None]
    if missing:
        raise ValueError(f"params: expected concrete numbers (they are compiled into the step), got traced {missing}")
    m = world.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    body_group, groups, points = {}, [], []
    joint_of_body = {int(m.jnt_bodyid[j]): j for j in range(m.njnt)}
    # each jointed body starts a group; a welded body joins its parent's (transforms from MuJoCo's data
    # at qpos0, where every hinge angle is 0, so each body's frame relative to its group's is constant)
    def frame(b):
        return d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()

    tree = [b for b in range(1, m.nbody) if m.body_rootid[b] == world.layout.vehicle_body]
    for b in tree:
        if b in joint_of_body:
            j = joint_of_body[b]
            parent = -1 if m.body_parentid[b] == 0 else body_group[int(m.body_parentid[b])]
            if parent >= 0:
                gp, gr = frame(groups[parent]["body"])
                bp, br = frame(b)
                pos, rot = gr.T @ (bp - gp), gr.T @ br
            else:
                pos, rot = np.zeros(3), np.eye(3)
            body_group[b] = len(groups)
            groups.append(dict(body=b, parent=parent, pos=pos, rot=rot, axis=m.jnt_axis[j].copy(),
                               dof=int(m.jnt_dofadr[j]) if j else -1, qpos=int(m.jnt_qposadr[j]), parts=[]))
        else:
            body_group[b] = body_group[int(m.body_parentid[b])]
    for b in tree:
        g = groups[body_group[b]]
        gp, gr = frame(g["body"])
        ri = d.ximat[b].reshape(3, 3)
        com = gr.T @ (d.xipos[b] - gp)
        inertia = gr.T @ ri @ np.diag(m.body_inertia[b]) @ ri.T @ gr
        g["parts"].append((float(m.body_mass[b]), com, inertia))
    arm_ids = [int(i) for i in world.layout.arm_bodies]
    lift = leaves["arm_buoyancy_ratio"] * GRAVITY * np.asarray(world.layout.arm_masses, float)
    for k, b in enumerate(arm_ids):
        g = body_group[b]
        gp, gr = frame(groups[g]["body"])
        points.append(_Point(group=g, local=_numbers(gr.T @ (d.xipos[b] - gp)), lift_n=float(lift[k]),
                             drag=float(leaves["arm_drag"][k])))
    packed = []
    for g in groups:
        mass, com, inertia = _composite(g["parts"])
        packed.append(_Group(parent=g["parent"], pos=_numbers(g["pos"]), rot=_numbers(g["rot"]),
                             axis=_numbers(g["axis"]), dof=g["dof"], qpos=g["qpos"], mass=mass, com=_numbers(com),
                             inertia=_numbers(0.5 * (inertia + inertia.T))))
    limits = []
    for j in range(1, m.njnt):
        if m.jnt_limited[j] and int(m.jnt_bodyid[j]) in body_group:  # the valves' limits: _panel_parts
            limits.append((int(m.jnt_dofadr[j]), int(m.jnt_qposadr[j]), float(m.jnt_range[j, 0]),
                           float(m.jnt_range[j, 1]), float(m.jnt_margin[j]), float(m.dof_invweight0[m.jnt_dofadr[j]]),
                           tuple(map(float, m.jnt_solref[j])), tuple(map(float, m.jnt_solimp[j]))))
    servo_kp, ctrl_range = [], []
    for a in range(m.nu):
        gain, bias = m.actuator_gainprm[a], m.actuator_biasprm[a]
        if (m.actuator_dyntype[a] or m.actuator_gaintype[a] or m.actuator_biastype[a] != 1 or bias[0] or bias[2]
                or bias[1] != -gain[0] or m.actuator_forcelimited[a] or m.actuator_trnid[a, 0] != a + 1):
            raise ValueError("expected position servos (gain kp, bias -kp q) on hinges 1-4, without force limits")
        servo_kp.append(float(gain[0]))
        ctrl_range.append(tuple(map(float, m.actuator_ctrlrange[a])) if m.actuator_ctrllimited[a] else None)
    damping = np.asarray(m.dof_damping, float).copy()
    panel = dict(valves=(), frictions=(), ee=None, handles=(), planes=())
    if world.config.panel:
        valves, frictions, valve_limits, ee, handles, planes = _panel_parts(
            world, leaves, d, body_group, lambda g: frame(groups[g]["body"]))
        limits += valve_limits
        damping[np.asarray(world.layout.valve_dofs)] = leaves["valve_damping_nms"]
        panel = dict(valves=valves, frictions=frictions, ee=ee, handles=handles, planes=planes)
    vehicle = world.vehicle
    flip6 = frames.FLIP6
    hull_centre = frames.FLIP @ leaves["cob_m"]
    link_total = float(np.sum(lift))
    hull_force = float(leaves["buoyancy_n"]) - link_total
    folded = np.asarray(world.layout.arm_folded_com, float)
    hull_centre = (float(leaves["buoyancy_n"]) * hull_centre - lift @ folded) / hull_force
    tau = float(vehicle.thruster_time_constant_s)
    return FusedArmModel(
        groups=tuple(packed), points=tuple(points), timestep=float(m.opt.timestep), gravity=_numbers(m.opt.gravity),
        armature=_numbers(m.dof_armature), damping=_numbers(damping), servo_kp=servo_kp,
        ctrl_range=ctrl_range, limits=tuple(limits), added_mass=_numbers(flip6 @ leaves["added_mass"] @ flip6),
        linear_damping=_numbers(leaves["linear_damping"]), quadratic_damping=_numbers(leaves["quadratic_damping"]),
        configuration=_numbers(np.asarray(vehicle.configuration, float)),
        thrust_min=_numbers(np.asarray(vehicle.thrust_min_n, float)),
        thrust_max=_numbers(np.asarray(vehicle.thrust_max_n, float)),
        lag_blend=float(1.0 - np.exp(-m.opt.timestep / tau)) if tau > 0 else 1.0,
        hull_force_n=hull_force, hull_centre=_numbers(hull_centre),
        current_mj=_numbers(frames.FLIP @ leaves["current_ned"]), nq=int(m.nq), nv=int(m.nv),
        solver_iterations=solver_iterations, ls_iterations=ls_iterations,
        unroll_line_search=unroll_line_search, tolerance=float(m.opt.tolerance), **panel)


# -- the step ------------------------------------------------------------------------------------

def _cholesky(matrix, reuse=None, start: int = 0):
    """Lower Cholesky factor (lists) of the symmetric ``matrix`` (lower triangle read); rows below
    ``start`` are taken from the factor ``reuse`` (equal leading blocks factorise equally)."""
    n = len(matrix)
    low = [[0.0] * n for _ in range(n)]
    inv_diag = [0.0] * n
    for i in range(n):
        if i < start:
            low[i], inv_diag[i] = reuse[0][i], reuse[1][i]
            continue
        for j in range(i + 1):
            s = _sub(matrix[i][j], _sum(_mul(low[i][k], low[j][k]) for k in range(j)))
            if i == j:
                low[i][i] = jnp.sqrt(s)
                inv_diag[i] = 1.0 / low[i][i]
            else:
                low[i][j] = _mul(s, inv_diag[j])
    return low, inv_diag


def _cho_solve(factor, rhs):
    """x with L L^T x = rhs."""
    low, inv_diag = factor
    n = len(rhs)
    y = [0.0] * n
    for i in range(n):
        y[i] = _mul(_sub(rhs[i], _sum(_mul(low[i][k], y[k]) for k in range(i))), inv_diag[i])
    x = [0.0] * n
    for i in reversed(range(n)):
        x[i] = _mul(_sub(y[i], _sum(_mul(low[k][i], x[k]) for k in range(i + 1, n))), inv_diag[i])
    return x


def _solve_small(w, b):
    """Cramer's rule for a 1 x 1, 2 x 2 or 3 x 3 system (lists)."""
    n = len(b)
    if n == 1:
        return [b[0] / w[0][0]]
    if n == 2:
        det = w[0][0] * w[1][1] - w[0][1] * w[1][0]
        return [(b[0] * w[1][1] - w[0][1] * b[1]) / det, (w[0][0] * b[1] - b[0] * w[1][0]) / det]
    cof = [[w[(i + 1) % 3][(j + 1) % 3] * w[(i + 2) % 3][(j + 2) % 3]
            - w[(i + 1) % 3][(j + 2) % 3] * w[(i + 2) % 3][(j + 1) % 3] for j in range(3)] for i in range(3)]
    det = w[0][0] * cof[0][0] + w[0][1] * cof[0][1] + w[0][2] * cof[0][2]
    return [(cof[0][i] * b[0] + cof[1][i] * b[1] + cof[2][i] * b[2]) / det for i in range(3)]


def _limit_constants(h: float, solref, solimp):
    """MJX's ``_kbi`` numbers that do not depend on the distance (constraint.py, 3.17.0)."""
    timeconst, dampratio = solref
    timeconst = max(timeconst, 2 * h)  # reference safety (mjDSBL_REFSAFE not set: checked)
    dmin, dmax, width, mid, power = solimp
    dmin = min(max(dmin, mujoco.mjMINIMP), mujoco.mjMAXIMP)
    dmax = min(max(dmax, mujoco.mjMINIMP), mujoco.mjMAXIMP)
    width = max(mujoco.mjMINVAL, width)
    mid = min(max(mid, mujoco.mjMINIMP), mujoco.mjMAXIMP)
    power = max(1.0, power)
    k = 1 / (dmax * dmax * timeconst * timeconst * dampratio * dampratio)
    b = 2 / (dmax * timeconst)
    if solref[0] <= 0:
        k = -solref[0] / (dmax * dmax)
    if solref[1] <= 0:
        b = -solref[1] / dmax
    return k, b, dmin, dmax, width, mid, power


def _power(x, p: float):
    return x * x if p == 2.0 else (x if p == 1.0 else jnp.power(x, p))


def _impedance(pos, dmin, dmax, width, mid, power):
    x = jnp.abs(pos) / width
    a = _power(x, power) / mid ** (power - 1)
    b = 1 - _power(1 - x, power) / (1 - mid) ** (power - 1)
    imp = jnp.clip(dmin + jnp.where(x < mid, a, b) * (dmax - dmin), dmin, dmax)
    return jnp.where(x > 1.0, dmax, imp)


def _limit_row(qpos, qvel, limit, constants):
    """MJX's row of a limited hinge (constraint.py ``_efc_limit_slide_hinge``): ``(dof, sign, R, aref)``,
    ``sign`` = +-1 when active (the nearer limit's side), 0 when not."""
    dof, qadr, lo, hi, margin, invweight, _, _ = limit
    k, b, dmin, dmax, width, mid, power = constants
    dist_lo, dist_hi = qpos[qadr] - lo, hi - qpos[qadr]
    pos = jnp.minimum(dist_lo, dist_hi) - margin
    active = jnp.where(pos < 0, 1.0, 0.0)
    sign = jnp.where(dist_lo < dist_hi, 1.0, -1.0) * active
    imp = _impedance(pos, dmin, dmax, width, mid, power)
    reg = jnp.maximum(invweight * (1 - imp) / imp, mujoco.mjMINVAL)
    return dof, sign, reg, -b * (sign * qvel[dof]) - k * imp * (pos * active)


def _normalize(v):
    """(v / |v|, |v|) as MJX's ``math.normalize_with_norm`` (a zero vector stays zero)."""
    length = jnp.sqrt(_dot(v, v))
    return [x / (length + 1e-6 * jnp.where(length == 0, 1.0, 0.0)) for x in v], length


def _frame(normal):
    """MJX's contact frame (math.make_frame) of a lane unit vector: rows the normal and its orthogonals."""
    a = _normalize(normal)[0]
    use_y = jnp.where((-0.5 < a[1]) & (a[1] < 0.5), 1.0, 0.0)
    b = [0.0, use_y, 1.0 - use_y]
    b = _normalize(_vsub(b, _scale(_dot(a, b), a)))[0]
    return [a, b, _cross(a, b)]


def _contact_rows(contact: _Contact, h: float, dist, frame, columns, qvel, nv: int):
    """The 4 pyramidal rows ``(J (nv,), aref, D, None)`` of one condim-3 contact (constraint.py
    ``_efc_contact_pyramidal``): J = n + mu_i t_i and n - mu_i t_i with n, t_1, t_2 the frame's rows
    applied to ``columns``, the (dof, linear Jacobian column (3,)) pairs of body2 minus body1 at the point;
    rows of a contact farther than its margin are zero."""
    k, b, dmin, dmax, width, mid, power = _limit_constants(h, contact.solref, contact.solimp)
    pos = _sub(dist, contact.margin)
    active = jnp.where(pos < 0, 1.0, 0.0)
    diff = [[0.0] * nv for _ in range(3)]
    for dof, jv in columns:
        for r in range(3):
            diff[r][dof] = _add(diff[r][dof], _dot(frame[r], jv))
    imp = _impedance(pos, dmin, dmax, width, mid, power)
    d = 1.0 / jnp.maximum(contact.invweight * (1 - imp) / imp, mujoco.mjMINVAL)
    rows = []
    for t, mu in ((1, contact.friction[0]), (2, contact.friction[1])):
        for sign in (1.0, -1.0):
            jac = [_mul(active, _add(n, _mul(sign * mu, x))) for n, x in zip(diff[0], diff[t])]
            rows.append((jac, -b * _dot(jac, qvel) - k * imp * (pos * active), d, None))
    return rows


def _row_force(x, d, friction):
    """(force, quadratic?) of a row at ``x`` = J qacc - aref (solver.py ``_update_constraint``): a limit
    or contact row pushes (-D x) while x < 0; a friction-loss row is quadratic within |x| < R f and gives
    -+f beyond (MJX treats f = 0 as quadratic everywhere)."""
    if friction is None:
        quadratic = jnp.where(x < 0, 1.0, 0.0)
        return -d * x * quadratic, quadratic
    if friction == 0:
        return -d * x, 1.0
    rf = friction / d
    neg, pos = x <= -rf, x >= rf
    quadratic = jnp.where(neg | pos, 0.0, 1.0)
    return jnp.where(neg, friction, jnp.where(pos, -friction, -d * x)), quadratic


def _row_cost(x, d, friction):
    """A row's cost at ``x`` (solver.py ``_update_constraint``): 0.5 D x^2 where it pushes or, for friction
    loss, is quadratic; f |x| - 0.5 R f^2 beyond |x| = R f."""
    quadratic = 0.5 * d * x * x
    if friction is None:
        return jnp.where(x < 0, quadratic, 0.0)
    if friction == 0:
        return quadratic
    rf = friction / d
    return jnp.where(x <= -rf, -0.5 * rf * friction - friction * x,
                     jnp.where(x >= rf, -0.5 * rf * friction + friction * x, quadratic))


def _newton_solve(mass, factor, qfrc, rows, iterations: int, ls_iterations: int, tolerance: float,
                  unroll: bool = False):
    """``qfrc_constraint`` (list of nv lanes) minimising MuJoCo's primal problem
    0.5 (a - a0)^T M (a - a0) + sum_rows cost_r(J_r a - aref_r), a0 = M^-1 qfrc (MuJoCo documentation,
    "Computation: Newton"; MJX solver.py): ``iterations`` Newton steps from a0 with the Hessian
    M + sum_quadratic D J J^T, each along an exact line search of the piecewise-quadratic, convex cost:
    ``ls_iterations`` bracketed Newton steps on its derivative (a bisection wherever a step leaves the
    bracket), the point of least |derivative| kept. A world stops, as MJX's solver does, once a step lowers
    the cost by less than ``tolerance`` trace(M) or the gradient's norm is below it (without the stop, float32
    rounding in the gradient keeps moving the light arm joints after convergence: measured 1e-2 rad/s over 50
    steps). ``mass``: lower triangle; ``rows``: (J, aref, D, friction or None); ``unroll``: the line search's
    loop unrolled (:func:`fused_arm_model`)."""
    nv = len(qfrc)
    scale = 1.0 / _sum(mass[i][i] for i in range(nv))  # MJX's _rescale: 1 / trace(M)

    def m_times(v):
        return [_sum(_mul(mass[max(i, j)][min(i, j)], v[j]) for j in range(nv)) for i in range(nv)]

    def forces(jaref):
        return [_row_force(x, d, f) for x, (_, _, d, f) in zip(jaref, rows)]

    def constraint_force(fq):
        return [_sum(_mul(jac[i], f) for (jac, _, _, _), (f, _) in zip(rows, fq)) for i in range(nv)]

    qacc = _cho_solve(factor, qfrc)
    lane = qacc[0]
    as_lane = lambda x: x + jnp.zeros_like(lane)  # noqa: E731 (loop carries are arrays)
    carry = ([as_lane(x) for x in qacc], [as_lane(x) for x in m_times(qacc)],
             [as_lane(_sub(_dot(jac, qacc), aref)) for jac, aref, _, _ in rows], jnp.zeros_like(lane, bool))

    def newton(_, carry):
        qacc, ma, jaref, done = carry
        fq = forces(jaref)
        qc = constraint_force(fq)
        grad = [_sub(_sub(a, f), c) for a, f, c in zip(ma, qfrc, qc)]
        done = done | (jnp.sqrt(_dot(grad, grad)) * scale < tolerance)
        hess = [row[:i + 1] for i, row in enumerate(mass)]
        for (jac, _, d, _), (_, quadratic) in zip(rows, fq):
            weight = _mul(d, quadratic)
            for i in range(nv):
                if _const(jac[i]) and jac[i] == 0:
                    continue
                wi = _mul(weight, jac[i])
                for j in range(i + 1):
                    hess[i][j] = _add(hess[i][j], _mul(wi, jac[j]))
        search = [-x for x in _cho_solve(_cholesky(hess), grad)]
        mv = m_times(search)
        jv = [_dot(jac, search) for jac, _, _, _ in rows]
        slope = _dot(search, [_sub(a, f) for a, f in zip(ma, qfrc)])
        curvature = _dot(search, mv)

        def derivatives(alpha):
            first, second = _add(slope, _mul(alpha, curvature)), curvature
            for x, v, (_, _, d, f) in zip(jaref, jv, rows):
                force, quadratic = _row_force(_add(x, _mul(alpha, v)), d, f)
                first = _sub(first, _mul(force, v))
                second = _add(second, _mul(_mul(d, quadratic), _mul(v, v)))
            return first, second

        d0, dd0 = derivatives(0.0)
        zero = jnp.zeros_like(d0)
        inf = zero + jnp.inf

        def line(_, state):
            lo, hi, alpha, d, dd, best, best_abs = state
            step = alpha - d / jnp.maximum(dd, mujoco.mjMINVAL)
            step = jnp.where(((step <= lo) | (step >= hi)) & (hi < inf), 0.5 * (lo + hi), step)  # bisect
            d, dd = derivatives(step)
            lo, hi = jnp.where(d < 0, step, lo), jnp.where(d < 0, hi, step)
            better = jnp.abs(d) < best_abs
            return lo, hi, step, d, dd, jnp.where(better, step, best), jnp.where(better, jnp.abs(d), best_abs)

        state = jax.lax.fori_loop(0, ls_iterations, line, (zero, inf, zero, d0, dd0 + zero, zero, jnp.abs(d0)),
                                  unroll=unroll)
        alpha = state[5]
        change = alpha * slope + 0.5 * alpha * alpha * curvature  # the cost's change along the step
        for x, v, (_, _, d, f) in zip(jaref, jv, rows):
            change = change + _row_cost(x + alpha * v, d, f) - _row_cost(x, d, f)
        alpha = jnp.where((d0 < 0) & (change < 0) & ~done, alpha, 0.0)
        done = done | (-change * scale < tolerance)
        return ([a + alpha * s for a, s in zip(qacc, search)], [a + alpha * s for a, s in zip(ma, mv)],
                [a + alpha * s for a, s in zip(jaref, jv)], done)

    _, _, jaref, _ = jax.lax.fori_loop(0, iterations, newton, carry)
    return constraint_force(forces(jaref))


def make_step(model: FusedArmModel):
    """``step(qpos, qvel, thrust, action, health) -> (qpos, qvel, thrust)`` over lists of lanes
    (``model.nq``, ``model.nv``, 5, 9 and 5 scalars, each an array of one shape, e.g. ``(N,)``): one MuJoCo
    step of the vehicle + arm world, with the panel's valves and contacts where the model has them (module
    docstring). ``action``: 5 thruster commands [N], 4 joint targets [rad].
    TypeError unless ``model`` is a :class:`FusedArmModel` (:func:`fused_arm_model`)."""
    validation.check_instance("model", model, FusedArmModel)
    h = model.timestep
    groups = model.groups
    chain = []
    for i, g in enumerate(groups):
        chain.append([i] if g.parent < 0 else chain[g.parent] + [i])
    flip6 = np.asarray(frames.FLIP6)
    thrust_matrix = _numbers(flip6 @ np.asarray(model.configuration))  # P B: FLU body axes
    added = np.asarray(model.added_mass)
    # J^T M_A J on the free joint's block, lower triangle: R Am11 R^T, Am21 R^T, Am22 (Am = P M_A P)
    am11, am21, am22 = _numbers(added[:3, :3]), _numbers(added[3:, :3]), _numbers(added[3:, 3:])
    limits = [(lim, _limit_constants(h, lim[6], lim[7])) for lim in model.limits]
    nv = model.nv
    first_damped = min([i for i, c in enumerate(model.damping) if c != 0] or [nv])
    frictions = []  # (dof, f, b, D): a friction-loss row sits at distance 0, where MJX's impedance is dmin
    for dof, f, invweight, solref, solimp in model.frictions:
        _, b, imp = _limit_constants(h, solref, solimp)[:3]  # (x = 0 < mid in _kbi: dmin + 0 (dmax - dmin))
        frictions.append((dof, f, b, 1.0 / max(invweight * (1 - imp) / imp, mujoco.mjMINVAL)))

    def step(qpos, qvel, thrust, action, health):
        qpos, qvel = list(qpos), list(qvel)
        norm = jnp.sqrt(_sum(_mul(x, x) for x in qpos[3:7]))
        quat = [x / norm for x in qpos[3:7]]  # MJX's kinematics normalises the free joint's quaternion
        r0 = _quat_to_mat(quat)
        rot, origin, omega, alpha, acc, vel, axes = [r0], [qpos[0:3]], [_matvec(r0, qvel[3:6])], [[0.0] * 3], \
            [[0.0] * 3], [qvel[0:3]], [None]
        for g in groups[1:]:
            p = g.parent
            offset = _matvec(rot[p], g.pos)
            pre = _matmul(rot[p], g.rot)
            axis = _matvec(pre, g.axis)
            rate = _scale(qvel[g.dof], axis)
            rot.append(_matmul(pre, _axis_rotation(g.axis, qpos[g.qpos])))
            origin.append(_vadd(origin[p], offset))
            omega.append(_vadd(omega[p], rate))
            alpha.append(_vadd(alpha[p], _cross(omega[p], rate)))
            acc.append(_vadd(acc[p], _vadd(_cross(alpha[p], offset), _cross(omega[p], _cross(omega[p], offset)))))
            vel.append(_vadd(vel[p], _cross(omega[p], offset)))
            axes.append(axis)

        def columns(gi, x):
            """(dof, Jv (3), Jw (3)) of the point ``x`` (world) of group ``gi``."""
            out = [(k, [float(k == i) for i in range(3)], [0.0] * 3) for k in range(3)]
            arm0 = _vsub(x, origin[0])
            for k in range(3):
                jw = [r0[0][k], r0[1][k], r0[2][k]]
                out.append((3 + k, _cross(jw, arm0), jw))
            for hi in chain[gi][1:]:
                out.append((groups[hi].dof, _cross(axes[hi], _vsub(x, origin[hi])), axes[hi]))
            return out

        mass = [[0.0] * nv for _ in range(nv)]
        force = [[0.0] * 3 for _ in groups]  # per group: force (world) and moment about its COM
        moment = [[0.0] * 3 for _ in groups]
        com = []
        for gi, g in enumerate(groups):
            r = rot[gi]
            lever = _matvec(r, g.com)
            c = _vadd(origin[gi], lever)
            com.append(c)
            inertia = _matmul(_matmul(r, g.inertia), [[r[j][i] for j in range(3)] for i in range(3)])
            cols = columns(gi, c)
            for a, (dk, jvk, jwk) in enumerate(cols):
                pk, hk = _scale(g.mass, jvk), _matvec(inertia, jwk)
                for di, jvi, jwi in cols[:a + 1]:
                    mass[dk][di] = _add(mass[dk][di], _add(_dot(jvi, pk), _dot(jwi, hk)))
            w = omega[gi]
            acc_com = _vadd(acc[gi], _vadd(_cross(alpha[gi], lever), _cross(w, _cross(w, lever))))
            force[gi] = [-_mul(g.mass, _sub(a, gv)) for a, gv in zip(acc_com, model.gravity)]
            moment[gi] = [-x for x in _vadd(_matvec(inertia, alpha[gi]), _cross(w, _matvec(inertia, w)))]
        for valve in model.valves:
            mass[valve.dof][valve.dof] = valve.inertia
        for i in range(nv):
            mass[i][i] = _add(mass[i][i], model.armature[i])
        r0t = [[r0[j][i] for j in range(3)] for i in range(3)]
        linear, cross = _matmul(_matmul(r0, am11), r0t), _matmul(am21, r0t)
        for i in range(3):
            for j in range(3):
                mass[3 + i][j] = _add(mass[3 + i][j], cross[i][j])
                if j <= i:
                    mass[i][j] = _add(mass[i][j], linear[i][j])
                    mass[3 + i][3 + j] = _add(mass[3 + i][3 + j], am22[i][j])

        def apply(gi, x, f):
            force[gi] = _vadd(force[gi], f)
            moment[gi] = _vadd(moment[gi], _cross(_vsub(x, com[gi]), f))

        up = [0.0, 0.0, 1.0]
        apply(0, _vadd(origin[0], _matvec(r0, model.hull_centre)), _scale(model.hull_force_n, up))
        for pt in model.points:
            x = _vadd(origin[pt.group], _matvec(rot[pt.group], pt.local))
            relative = _vsub(_vadd(vel[pt.group], _cross(omega[pt.group], _vsub(x, origin[pt.group]))), model.current_mj)
            speed = jnp.sqrt(_dot(relative, relative) + 1e-12)
            apply(pt.group, x, _vadd(_scale(_mul(-pt.drag, speed), relative), _scale(pt.lift_n, up)))

        qfrc = [0.0] * nv
        sub_force, sub_moment = [None] * len(groups), [None] * len(groups)  # moment about the group's origin
        for gi in reversed(range(len(groups))):
            sub_force[gi] = force[gi]
            sub_moment[gi] = _vadd(moment[gi], _cross(_vsub(com[gi], origin[gi]), force[gi]))
            for ci, child in enumerate(groups):
                if child.parent == gi:
                    sub_force[gi] = _vadd(sub_force[gi], sub_force[ci])
                    sub_moment[gi] = _vadd(sub_moment[gi], _vadd(sub_moment[ci], _cross(
                        _vsub(origin[ci], origin[gi]), sub_force[ci])))
            if gi:
                qfrc[groups[gi].dof] = _dot(axes[gi], sub_moment[gi])
        qfrc[0:3] = sub_force[0]
        qfrc[3:6] = _tmatvec(r0, sub_moment[0])

        # the hull's hydrodynamics and thrusters in FLU axes (vjax.sim.hydro.vehicle_force turned by P)
        w_body = qvel[3:6]
        nu_r = _tmatvec(r0, _vsub(qvel[0:3], model.current_mj)) + list(w_body)
        tau = _matvec(thrust_matrix, [_mul(hk, t) for hk, t in zip(health, thrust)])
        coriolis = _coriolis_times_velocity(added, nu_r)
        kappa = [-x for x in _cross(w_body, nu_r[:3])]
        tau = [_sub(_sub(_sub(t, c), _mul(_add(lin, _mul(quad, jnp.abs(v))), v)), _dot(row[:3], kappa))
               for t, c, lin, quad, v, row in zip(tau, coriolis, model.linear_damping, model.quadratic_damping,
                                                  nu_r, model.added_mass)]
        qfrc[0:3] = _vadd(qfrc[0:3], _matvec(r0, tau[:3]))
        qfrc[3:6] = _vadd(qfrc[3:6], tau[3:])
        for a, (kp, bounds) in enumerate(zip(model.servo_kp, model.ctrl_range)):
            dof = 6 + a
            target = action[NTHRUST + a] if bounds is None else jnp.clip(action[NTHRUST + a], bounds[0], bounds[1])
            qfrc[dof] = _add(qfrc[dof], _mul(kp, _sub(target, qpos[1 + dof])))
        for i in range(nv):
            qfrc[i] = _sub(qfrc[i], _mul(model.damping[i], qvel[i]))

        factor = _cholesky(mass)
        qfrc_total = qfrc
        if model.panel:
            rows = []
            for lim, constants in limits:
                dof, sign, reg, aref = _limit_row(qpos, qvel, lim, constants)
                rows.append(([sign if i == dof else 0.0 for i in range(nv)], aref, 1.0 / reg, None))
            for dof, f, b, d in frictions:
                rows.append(([1.0 if i == dof else 0.0 for i in range(nv)], _mul(-b, qvel[dof]), d, f))
            group, local, radius = model.ee
            centre = _vadd(origin[group], _matvec(rot[group], local))
            for handle in model.handles:
                valve = model.valves[handle.valve]
                turn = _axis_rotation(valve.axis, qpos[valve.qpos])
                mid_point = _vadd(valve.anchor, _matvec(turn, handle.centre))
                segment = _scale(handle.half_length, _matvec(turn, handle.direction))
                a, b_end = _vsub(mid_point, segment), _vadd(mid_point, segment)
                ab = _vsub(b_end, a)
                t = jnp.clip(_dot(_vsub(centre, a), ab) / (_dot(ab, ab) + 1e-6), 0.0, 1.0)  # MJX's closest point
                normal, length = _normalize(_vsub(_vadd(a, _scale(t, ab)), centre))  # MJX's _sphere_sphere
                normal = [jnp.where(length == 0, e, x) for x, e in zip(normal, (1.0, 0.0, 0.0))]
                dist = length - (radius + handle.radius)
                point = _vadd(centre, _scale(radius + 0.5 * dist, normal))
                # body2 (the valve) minus body1 (the end-effector's group) at the contact point
                relative = [(dof, _scale(-1.0, jv)) for dof, jv, _ in columns(group, point)]
                relative.append((valve.dof, _cross(valve.axis, _vsub(point, valve.anchor))))
                rows += _contact_rows(handle.contact, h, dist, _frame(normal), relative, qvel, nv)
            for plane in model.planes:
                normal = plane.frame[0]
                dist = _sub(_dot(_vsub(centre, plane.point), normal), radius)
                point = _vsub(centre, _scale(_add(radius, _mul(0.5, dist)), normal))
                tip = [(dof, jv) for dof, jv, _ in columns(group, point)]  # body2; body1 (the panel) is static
                rows += _contact_rows(plane.contact, h, dist, plane.frame, tip, qvel, nv)
            constraint = _newton_solve(mass, factor, qfrc, rows, model.solver_iterations, model.ls_iterations,
                                       model.tolerance, model.unroll_line_search)
            qfrc_total = [_add(a, c) for a, c in zip(qfrc, constraint)]
        elif limits:
            qacc0 = _cho_solve(factor, qfrc)
            rows = []
            for lim, constants in limits:
                dof, sign, reg, aref = _limit_row(qpos, qvel, lim, constants)
                rows.append((dof, sign, reg, sign * qacc0[dof] - aref))
            inverse = [_cho_solve(factor, [float(i == dof) for i in range(nv)]) for dof, *_ in rows]
            n = len(rows)
            delassus = [[rows[r][1] * rows[s][1] * inverse[s][rows[r][0]] for s in range(n)] for r in range(n)]
            best, best_violation = [0.0] * n, None
            for subset in range(1 << n):
                chosen = [r for r in range(n) if subset >> r & 1]
                f = [0.0] * n
                if chosen:
                    w = [[_add(delassus[r][s], rows[r][2] if r == s else 0.0) for s in chosen] for r in chosen]
                    for r, x in zip(chosen, _solve_small(w, [-rows[r][3] for r in chosen])):
                        f[r] = x
                violation = 0.0
                for r in range(n):
                    if r in chosen:
                        violation = jnp.maximum(violation, -f[r])
                    else:
                        jar = _add(rows[r][3], _sum(_mul(delassus[r][s], f[s]) for s in chosen))
                        violation = jnp.maximum(violation, -jar)
                if best_violation is None:
                    best, best_violation = f, violation
                else:
                    better = violation < best_violation
                    best = [jnp.where(better, x, y) for x, y in zip(f, best)]
                    best_violation = jnp.minimum(violation, best_violation)
            qfrc_total = list(qfrc)
            for (dof, sign, _, _), f in zip(rows, best):
                qfrc_total[dof] = _add(qfrc_total[dof], _mul(sign, f))
        damped = [row[:] for row in mass]
        for i in range(nv):
            damped[i][i] = _add(damped[i][i], h * model.damping[i])
        qacc = _cho_solve(_cholesky(damped, factor, first_damped), qfrc_total)

        qvel = [_add(v, _mul(h, a)) for v, a in zip(qvel, qacc)]
        w = qvel[3:6]
        speed = jnp.sqrt(_dot(w, w))
        half = 0.5 * h * speed
        s = jnp.sin(half) / (speed + 1e-6 * jnp.where(speed == 0, 1.0, 0.0))
        turn = [jnp.cos(half), s * w[0], s * w[1], s * w[2]]
        qw, qx, qy, qz = quat
        rw, rx, ry, rz = turn
        new = [qw * rw - qx * rx - qy * ry - qz * rz, qw * rx + qx * rw + qy * rz - qz * ry,
               qw * ry - qx * rz + qy * rw + qz * rx, qw * rz + qx * ry - qy * rx + qz * rw]
        norm = jnp.sqrt(_sum(_mul(x, x) for x in new))
        qpos = [_add(qpos[i], _mul(h, qvel[i])) for i in range(3)] + [x / norm for x in new] + [
            _add(qpos[1 + dof], _mul(h, qvel[dof])) for dof in range(6, nv)]
        thrust = [_add(t, _mul(model.lag_blend, _sub(jnp.clip(c, lo, hi), t)))
                  for t, c, lo, hi in zip(thrust, action[:NTHRUST], model.thrust_min, model.thrust_max)]
        return qpos, qvel, thrust

    return step


# -- batched rollouts ----------------------------------------------------------------------------

BACKENDS = ("xla", "pallas")


class FusedArmWorld:
    """Batched rollouts of :func:`make_step` for one vehicle + arm world's parameters.

    Args:
      world: a :class:`vjax.sim.env.World` with ``WorldConfig(arm="actuated")``, with the panel or without.
      params: one world's :class:`~vjax.sim.hydro.WorldParams` (default the world's defaults); their
        ``health`` is not used (health is an input of every rollout, one row per world).
      solver_iterations, ls_iterations, unroll_line_search: the panel world's constraint solver
        (:func:`fused_arm_model`).
      compiler_options: XLA options for the compilation of the rollouts and episodes (``jax.jit``'s), e.g.
        ``{"xla_backend_optimization_level": 0}``: on the CPU the panel world's step then compiles in about
        60 % of the time (78 s -> 47 s on 2 cores), for runs short enough that compiling dominates.

    The state of N worlds is ``qpos (N, nq)``, ``qvel (N, nv)`` (MuJoCo's, as ``World``'s ``data.qpos`` /
    ``data.qvel``: 11 and 10, with the panel's 4 valves 15 and 14) and ``thrust (N, 5)`` the thrusters' lag
    state [N]; ``action (N, 9)`` 5 thruster commands [N] and 4 arm joint targets [rad]; ``health (N, 5)`` in
    [0, 1].
    """

    def __init__(self, world, params: WorldParams | None = None, solver_iterations: int = 8, ls_iterations: int = 8,
                 unroll_line_search: bool = False, compiler_options: dict | None = None):
        if compiler_options is not None and not isinstance(compiler_options, dict):
            raise ValueError(f"compiler_options: expected a dict of XLA options or None, got {compiler_options!r}")
        self.model = fused_arm_model(world, params, solver_iterations, ls_iterations, unroll_line_search)
        self.nq, self.nv = self.model.nq, self.model.nv
        self.world = world
        self.step_components = make_step(self.model)
        static = ("backend", "block_size", "interpret")
        self._rollout_jit = jax.jit(self._rollout, static_argnames=("num_steps", *static),
                                    compiler_options=compiler_options)
        self._episode_jit = jax.jit(self._episode, static_argnames=("substeps", *static),
                                    compiler_options=compiler_options)

    # -- checks ---------------------------------------------------------------------------------
    def _check(self, qpos, qvel, thrust, health, actions, action_shape):
        n = validation.check_shape("qpos", qpos, (None, self.nq), f"N worlds x {self.nq} (MuJoCo qpos)")[0]
        if n == 0:
            raise ValueError("qpos: expected at least one world, got 0 rows")
        validation.check_shape("qvel", qvel, (n, self.nv), f"N worlds x {self.nv} (MuJoCo qvel)")
        validation.check_shape("thrust", thrust, (n, NTHRUST), "N worlds x 5 thruster lag states [N]")
        validation.check_shape("health", health, (n, NTHRUST), "N worlds x 5 thruster healths in [0, 1]")
        validation.check_shape("action" if len(action_shape) == 1 else "actions", actions, (n, *action_shape),
                               "5 thruster commands [N] + 4 arm joint targets [rad]")
        for name, value in (("qpos", qpos), ("qvel", qvel), ("thrust", thrust), ("health", health),
                            ("actions", actions)):
            validation.check_finite(name, value)
        validation.check_range("health", health, 0.0, 1.0, what="1 healthy, 0 broken")
        quat = validation.concrete(qpos)
        if quat is not None and np.any(np.linalg.norm(np.asarray(quat)[:, 3:7], axis=1) < 1e-9):
            raise ValueError("qpos[:, 3:7]: expected a non-zero quaternion in every world")

    def _checked(self, qpos, qvel, thrust, actions, health, action_shape, backend, block_size, interpret):
        """The inputs checked (:meth:`_check`, :meth:`_check_backend`) and cast to one float dtype."""
        self._check(qpos, qvel, thrust, health, actions, action_shape)
        self._check_backend(backend, block_size, interpret)
        dtype = jnp.result_type(qpos, jnp.float32)
        return [jnp.asarray(x, dtype) for x in (qpos, qvel, thrust, actions, health)]

    @staticmethod
    def _check_backend(backend, block_size, interpret):
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        if block_size is not None and (isinstance(block_size, bool) or not isinstance(block_size, int)):
            raise ValueError(f"block_size: expected a power of two or None, got {block_size!r}")
        if interpret is not None and not isinstance(interpret, bool):
            raise ValueError(f"interpret: expected True, False or None, got {interpret!r}")

    # -- rollouts -------------------------------------------------------------------------------
    def _steps(self, state, held, num_steps, backend, block_size, interpret):
        """``num_steps`` steps of the nq + nv + 5 state lanes with the 14 lanes ``held`` (action, health) fixed."""
        nq, nv = self.nq, self.nv

        def run(lanes, held_lanes):
            def advance(_, s):
                qpos, qvel, thrust = self.step_components(s[:nq], s[nq:nq + nv], s[nq + nv:],
                                                          held_lanes[:ACTION_SIZE], held_lanes[ACTION_SIZE:])
                return [*qpos, *qvel, *thrust]

            return jax.lax.fori_loop(0, num_steps, advance, list(lanes))

        if backend == "xla":
            return run(state, held)
        return auv_fused.elementwise_rollout(lambda inputs: run(inputs[:len(state)], inputs[len(state):]),
                                             list(state) + list(held), len(state), block_size, interpret)

    def _rollout(self, qpos, qvel, thrust, action, health, num_steps, backend, block_size, interpret):
        state = [x for a in (qpos, qvel, thrust) for x in jnp.moveaxis(a, -1, 0)]
        held = [x for a in (action, health) for x in jnp.moveaxis(a, -1, 0)]
        out = self._steps(state, held, num_steps, backend, block_size, interpret)
        out = jnp.stack(out, axis=-1)
        nq, nv = self.nq, self.nv
        return out[:, :nq], out[:, nq:nq + nv], out[:, nq + nv:]

    def rollout(self, qpos, qvel, thrust, action, health, num_steps: int, backend: str = "xla",
                block_size: int | None = None, interpret: bool | None = None):
        """``num_steps`` MuJoCo steps of N worlds with ``action (N, 9)`` held; returns ``(qpos, qvel, thrust)``.

        ``backend``: ``"xla"`` (a ``fori_loop`` of the component step) or ``"pallas"`` (one kernel: each
        program loads a block of worlds, runs every step in registers, writes once; ``block_size``,
        ``interpret`` as :func:`vjax.auv.fused.elementwise_rollout`). With the panel use ``"xla"``: the Pallas
        kernel of the panel world's step (its Newton loops inside) did not finish compiling in 8.5 minutes on an
        H200 (2026-12-25); interpreted, on the CPU, it equals the XLA form (tests/test_sim_fused_panel.py with
        VJAX_SLOW_TESTS=1). ``FloatingPointError`` naming the
        worlds if a state became non-finite (never a NaN world returned silently). Gradients: take them through the
        MJX world (:meth:`vjax.sim.env.World.rollout`); this form is a simulator, not a differentiable
        one (Pallas has no VJP, and XLA's forward- and reverse-mode derivatives of this unrolled step
        did not finish compiling in 2-4 minutes on a 2-core CPU, 2026-12-25)."""
        args = self._checked(qpos, qvel, thrust, action, health, (ACTION_SIZE,), backend, block_size, interpret)
        return _finite(self._rollout_jit(*args, num_steps=validation.check_int("num_steps", num_steps, 1),
                                         backend=backend, block_size=block_size, interpret=interpret))

    def _episode(self, qpos, qvel, thrust, actions, health, substeps, backend, block_size, interpret):
        state = [x for a in (qpos, qvel, thrust) for x in jnp.moveaxis(a, -1, 0)]
        health_lanes = list(jnp.moveaxis(health, -1, 0))

        def control_step(lanes, action):
            out = self._steps(lanes, list(jnp.moveaxis(action, -1, 0)) + health_lanes, substeps, backend,
                              block_size, interpret)
            return out, jnp.stack(out[:self.nq], axis=-1)

        final, qpos_path = jax.lax.scan(control_step, state, jnp.moveaxis(actions, 1, 0))
        final = jnp.stack(final, axis=-1)
        nq, nv = self.nq, self.nv
        return final[:, :nq], final[:, nq:nq + nv], final[:, nq + nv:], jnp.moveaxis(qpos_path, 0, 1)

    def episode(self, qpos, qvel, thrust, actions, health, substeps: int, backend: str = "xla",
                block_size: int | None = None, interpret: bool | None = None):
        """An episode of N worlds: ``actions (N, T, 9)``, each held for ``substeps`` MuJoCo steps (a control
        step), in one ``lax.scan`` over the T control steps. Returns ``(qpos, qvel, thrust)`` at the end and
        ``qpos_path (N, T, 11)`` after each control step. ``FloatingPointError`` as :meth:`rollout`."""
        args = self._checked(qpos, qvel, thrust, actions, health, (None, ACTION_SIZE), backend, block_size, interpret)
        if args[3].shape[1] == 0:
            raise ValueError("actions: expected at least one control step, got T = 0")
        return _finite(self._episode_jit(*args, substeps=validation.check_int("substeps", substeps, 1),
                                         backend=backend, block_size=block_size, interpret=interpret))


def _finite(outputs):
    """``outputs`` (arrays with the worlds on axis 0) unchanged, or ``FloatingPointError`` naming the worlds whose
    state became non-finite (outside a trace only: one reduction and a host read per call)."""
    if validation.is_traced(outputs):
        return outputs
    bad = np.zeros(outputs[0].shape[0], bool)
    for x in outputs:
        bad |= ~np.asarray(jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1))
    if bad.any():
        raise FloatingPointError(f"the state of {int(bad.sum())} world(s) became non-finite (first: world "
                                 f"{int(np.argmax(bad))}); check their inputs (speeds, commands) and the time step")
    return outputs
