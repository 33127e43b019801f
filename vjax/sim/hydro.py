"""The vehicle's hydrodynamics inside an MJX step, as pure JAX (no MuJoCo fluid model).

Fossen's equation of the vehicle (Fossen 2011, "Handbook of Marine Craft Hydrodynamics and Motion
Control", eq. 6.5 / §10.3; Kormushev et al., "Robot Learning for Persistent Autonomy" §4, eq. 6), in
the relative-motion form that :func:`vjax.auv.fossen.body_acceleration` solves,

    M_RB nu' + C_RB(nu) nu + M_A nu_r' + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = B f,

with nu_r = nu - nu_c, nu_c = [R^T v_c; 0] (current constant in NED). MuJoCo already integrates the
rigid body (M_RB, C_RB, the arm, contacts) in its generalised coordinates q (the free joint's qvel:
world-frame linear, body-frame angular velocity, :mod:`vjax.sim.frames`), where nu = J(q) qvel. The
terms MuJoCo lacks enter as follows (virtual work: a body wrench tau does work tau . nu = (J^T tau) . qvel):

* **Added mass in the mass matrix.** nu_r' = J qacc + kappa with kappa = [-omega x v_r; 0] (the
  derivative of J, J' qvel = [-omega x v; 0], plus -nu_c' = [omega x R^T v_c; 0]). So M_A nu_r' =
  M_A J qacc + M_A kappa: J^T M_A J is added to the free joint's 6 x 6 block of MuJoCo's mass matrix
  between ``crb`` and ``factor_m`` (where MJX adds tendon armature), so the constraint solver and
  ``euler``'s damping refactorisation see it, and -J^T M_A kappa goes into the force. A force lagged by
  a step (-M_A times the last acceleration) would be unstable for Girona 500: its error obeys
  e_k = -(m_A/m) e_(k-1), and the sway/heave estimates (260 kg) exceed the mass (180 kg); Gazebo
  moved added mass into the inertia for that reason (gz-sim issues 1462, 1923; gz-physics PR 384).
  MuJoCo itself applies no acceleration-proportional added mass (``mj_addedMassForces`` is called
  without qacc in engine_passive.c; google-deepmind/mujoco issue 3452).
* **C_A(nu_r) nu_r and D(nu_r) nu_r**: :func:`vjax.auv.fossen.coriolis_matrix` and
  :func:`vjax.auv.fossen.damping_matrix` (one implementation of each), mapped by J^T.
* **Thrusters**: B (health * lagged thrust) from :mod:`vjax.auv.thrusters`, mapped by J^T.
* **Restoring**: weight is MuJoCo's gravity on every body; buoyancy is an upward world-frame force at
  the centre of buoyancy (``xfrc_applied``). The hull's share is B minus the arm links' buoyancy, at
  the point that puts the whole vehicle's centre of buoyancy at ``cob_m`` with the arm folded, so the
  folded vehicle's g(eta) is Fossen's eq. 4.6 exactly.
* **Arm links** (a documented simple model): each link gets buoyancy ``arm_buoyancy_ratio`` times its
  weight at its centre of mass (the ECA links are "close to neutrally buoyant") and a quadratic
  cross-flow drag -c |v_r| v_r at its centre of mass (v_r the link COM's velocity relative to the
  current; c = 1/2 rho C_d L D, :func:`vjax.sim.mjcf.arm_drag_defaults`). Link added mass, link
  rotational drag and the hull-arm flow interaction are neglected.

Pitfalls of MJX 3.17.0 handled here (mujoco/mjx/_src/forward.py, smooth.py): the mass matrix is the
private field ``d._impl.M`` (dense nv x nv, or MuJoCo's sparse M_rowadr/M_colind layout, both
supported); ``mjx.rungekutta4`` calls the stock forward, so only Euler is offered; ``mjx.forward``
skips ``sensor_acc`` without constraint rows (force sensors would read 0), so it is always called.
MJX's own matrix products use JAX's default precision (TensorFloat-32 on NVIDIA GPUs since Ampere;
JAX documentation, "Matmul precision"), so the whole step is traced under
``jax.default_matmul_precision("highest")`` (:mod:`vjax.numerics`).
tests/test_sim.py fails loudly if the private field moves (a body at rest under a wrench must
accelerate at (M_RB + M_A)^-1 tau).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from vjax.auv import fossen, thrusters
from vjax.auv.params import GRAVITY, VehicleParams
from vjax.numerics import matmul
from vjax.sim import frames, mjcf


@struct.dataclass
class WorldParams:
    """The physical parameters of a world that can change per world (pytree leaves; vmap over them).

    The vehicle's mass, CG and inertia are compiled into the MJCF (:mod:`vjax.sim.mjcf`); build a new
    :class:`vjax.sim.env.World` to change them. Frames as vjax.auv: NED world, FRD body.

    Attributes:
      added_mass: ``(6, 6)`` M_A about the body origin (CO), symmetric PSD.
      linear_damping: ``(6,)`` [N s/m, N m s]; quadratic_damping: ``(6,)`` [N s^2/m^2, N m s^2].
      buoyancy_n: ``()`` buoyancy of the whole I-AUV [N]; cob_m: ``(3,)`` its centre with the arm folded.
      current_ned: ``(3,)`` ocean current, constant in NED [m/s].
      health: ``(5,)`` thruster health in [0, 1] (scales each thruster's output).
      valve_friction_nm: ``(n_valves,)`` Coulomb friction (MuJoCo ``frictionloss``) [N m], > 0.
      valve_damping_nms: ``(n_valves,)`` viscous damping [N m s/rad], >= 0.
      valve_locked: ``(n_valves,)`` 1 = blocked (locked at angle 0, its start), 0 = free.
      arm_drag: ``(n_arm_bodies,)`` quadratic drag coefficients of the arm bodies [N s^2/m^2].
      arm_buoyancy_ratio: ``()`` buoyancy / weight of each arm link.
    """

    added_mass: jax.Array
    linear_damping: jax.Array
    quadratic_damping: jax.Array
    buoyancy_n: jax.Array
    cob_m: jax.Array
    current_ned: jax.Array
    health: jax.Array
    valve_friction_nm: jax.Array
    valve_damping_nms: jax.Array
    valve_locked: jax.Array
    arm_drag: jax.Array
    arm_buoyancy_ratio: jax.Array


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static indices and constants of a compiled world (NumPy; read at trace time).

    Attributes:
      vehicle_body: body id of the vehicle (its free joint owns dofs 0-5, qpos 0-6).
      arm_bodies: ``(n,)`` body ids of the arm bodies; arm_masses ``(n,)`` [kg];
      arm_folded_com: ``(n, 3)`` their centres of mass in the vehicle's FLU frame, arm folded.
      valve_dofs, valve_joints: ``(n_valves,)`` dof and joint ids of the valve hinges.
      mass_adr, mass_row, mass_col: entries of the free joint's block in the sparse mass matrix.
    """

    vehicle_body: int
    arm_bodies: np.ndarray
    arm_masses: np.ndarray
    arm_folded_com: np.ndarray
    valve_dofs: np.ndarray
    valve_joints: np.ndarray
    sparse: bool
    mass_adr: np.ndarray
    mass_row: np.ndarray
    mass_col: np.ndarray


def sparse_block_entries(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Addresses, rows and columns of the entries of the first 6 x 6 block (lower triangle) in
    MuJoCo's sparse mass-matrix layout (``M_rowadr``, ``M_rownnz``, ``M_colind``; the same in MJX and C)."""
    rows = np.repeat(np.arange(m.nv), m.M_rownnz)
    cols = np.asarray(m.M_colind)
    keep = (rows < 6) & (cols < 6)
    return np.nonzero(keep)[0], rows[keep], cols[keep]


def vehicle_params(vehicle: VehicleParams, p: WorldParams) -> VehicleParams:
    """The vjax.auv parameters of the vehicle with the world's (possibly vmapped) hydrodynamic leaves."""
    return vehicle.replace(added_mass=p.added_mass, linear_damping=p.linear_damping,
                           quadratic_damping=p.quadratic_damping, buoyancy_n=p.buoyancy_n, cob_m=p.cob_m)


def added_mass_block(quat, added_mass):
    """J^T M_A J ``(6, 6)``: the added mass in the free joint's generalised coordinates."""
    j = frames.velocity_jacobian(quat)
    return matmul(j.T, matmul(added_mass, j))


def add_to_mass_matrix(layout: Layout, mass_matrix, block):
    """MuJoCo's mass matrix (dense ``(nv, nv)`` or sparse ``(nM,)``) plus ``block (6, 6)`` on dofs 0-5."""
    if layout.sparse:
        return mass_matrix.at[layout.mass_adr].add(block[layout.mass_row, layout.mass_col])
    return mass_matrix.at[:6, :6].add(block)


def vehicle_force(vehicle: VehicleParams, qpos, qvel, delivered_n, current_ned):
    """The free joint's generalised force ``(6,)`` of the hull's hydrodynamics and thrusters (module
    docstring): J^T (B f - C_A(nu_r) nu_r - D(nu_r) nu_r - M_A kappa), kappa = [-omega x v_r; 0].

    Args:
      qpos: ``(7,)`` and qvel: ``(6,)`` of the free joint; delivered_n: ``(5,)`` delivered thrust [N];
      current_ned: ``(3,)`` [m/s].
    """
    j = frames.velocity_jacobian(qpos[3:7])
    nu = matmul(j, qvel)
    r_ned = frames.qpos_rotation_ned(qpos)
    zero = jnp.zeros(3, nu.dtype)
    nu_r = nu - jnp.concatenate([matmul(r_ned.T, current_ned), zero])
    kappa = jnp.concatenate([-jnp.cross(nu[3:], nu_r[:3]), zero])
    tau = (thrusters.generalised_force(vehicle, delivered_n)
           - matmul(fossen.coriolis_matrix(vehicle.added_mass, nu_r), nu_r)
           - matmul(fossen.damping_matrix(vehicle, nu_r), nu_r)
           - matmul(vehicle.added_mass, kappa))
    return matmul(j.T, tau)


@struct.dataclass
class StepConstants:
    """What a world's step needs from its parameters and does not change between MuJoCo steps while the
    parameters stay the same (computed once per env step or per rollout by :func:`step_constants`,
    not in every substep).

    Attributes:
      vehicle: the vjax.auv parameters with the world's hydrodynamic leaves (:func:`vehicle_params`).
      model: the MJX model with the valves' friction, damping and lock (:func:`model_with_params`).
      hull_force: ``()`` [N] and hull_centre: ``(3,)`` FLU [m], the hull's share of the buoyancy
        (:func:`hull_buoyancy`); link_lift: ``(n_arm_bodies,)`` [N] each arm body's buoyancy.
      current_mj: ``(3,)`` the current in MuJoCo world axes [m/s].
      lag_blend: ``(5,)`` the fraction of the thrust gap the lag closes in one MuJoCo step
        (:func:`vjax.auv.thrusters.lag_blend`).
    """

    vehicle: VehicleParams
    model: mjx.Model
    hull_force: jax.Array
    hull_centre: jax.Array
    link_lift: jax.Array
    current_mj: jax.Array
    lag_blend: jax.Array


def step_constants(m, layout: Layout, vehicle: VehicleParams, p: WorldParams, timestep: float) -> StepConstants:
    """:class:`StepConstants` of the parameters ``p`` (``vehicle`` the world's compiled vjax.auv
    parameters; ``timestep`` [s] the MuJoCo step)."""
    vehicle = vehicle_params(vehicle, p)
    hull_force, hull_centre = hull_buoyancy(layout, p)
    dtype = hull_centre.dtype
    return StepConstants(vehicle=vehicle, model=model_with_params(m, layout, p), hull_force=hull_force,
                         hull_centre=hull_centre,
                         link_lift=p.arm_buoyancy_ratio * GRAVITY * jnp.asarray(layout.arm_masses, dtype),
                         current_mj=frames.vec_ned_to_mj(p.current_ned),
                         lag_blend=thrusters.lag_blend(vehicle, timestep) * jnp.ones(5, dtype))


def hull_buoyancy(layout: Layout, p: WorldParams):
    """(force [N], centre (3,) in the FLU body frame) of the hull's share of the buoyancy."""
    cob = frames.vec_ned_to_mj(p.cob_m)
    if layout.arm_bodies.size == 0:
        return p.buoyancy_n, cob
    link = p.arm_buoyancy_ratio * GRAVITY * jnp.asarray(layout.arm_masses, cob.dtype)
    hull = p.buoyancy_n - jnp.sum(link)
    centre = (p.buoyancy_n * cob - matmul(link, jnp.asarray(layout.arm_folded_com, cob.dtype))) / hull
    return hull, centre


def body_wrenches(m, d, layout: Layout, p: WorldParams, constants: StepConstants | None = None):
    """``xfrc_applied (nbody, 6)``: buoyancy of hull and arm links, drag of the arm links (world frame,
    [force, torque] with the force at each body's centre of mass, MuJoCo's convention). ``constants``:
    :func:`step_constants` of ``p`` when already computed (else computed here)."""
    dtype = d.qpos.dtype
    xfrc = jnp.zeros((m.nbody, 6), dtype)
    v = layout.vehicle_body
    up = jnp.array([0.0, 0.0, 1.0], dtype)
    if constants is None:
        force_b, centre_b = hull_buoyancy(layout, p)
        current = frames.vec_ned_to_mj(p.current_ned)
        lift_n = p.arm_buoyancy_ratio * GRAVITY * jnp.asarray(layout.arm_masses, dtype)
    else:
        force_b, centre_b, current, lift_n = (constants.hull_force, constants.hull_centre, constants.current_mj,
                                              constants.link_lift)
    point = d.xpos[v] + matmul(d.xmat[v], centre_b)
    hull_force = force_b * up
    xfrc = xfrc.at[v].set(jnp.concatenate([hull_force, jnp.cross(point - d.xipos[v], hull_force)]))
    if layout.arm_bodies.size:
        ids = layout.arm_bodies
        roots = np.asarray(m.body_rootid)[ids]
        offset = d.xipos[ids] - d.subtree_com[roots]
        velocity = d.cvel[ids, 3:] + jnp.cross(d.cvel[ids, :3], offset)  # link COM velocities (world)
        relative = velocity - current[None, :]
        speed = jnp.sqrt(jnp.sum(relative ** 2, axis=-1, keepdims=True) + 1e-12)
        drag = -p.arm_drag[:, None] * speed * relative
        lift = lift_n[:, None] * up[None, :]
        xfrc = xfrc.at[ids, :3].add(drag + lift)
    return xfrc


def model_with_params(m, layout: Layout, p: WorldParams):
    """The MJX model with the valves' friction, damping and lock of ``p`` (traced leaves are fine: MJX
    decides which dofs get friction and limit rows from the compiled model, where every valve has
    frictionloss > 0 and a limited range)."""
    if layout.valve_dofs.size == 0:
        return m
    free = jnp.asarray([-mjcf.VALVE_FREE_RANGE, mjcf.VALVE_FREE_RANGE], m.jnt_range.dtype)
    ranges = jnp.where(p.valve_locked[:, None] > 0.5, jnp.zeros_like(free), free)
    return m.replace(dof_frictionloss=m.dof_frictionloss.at[layout.valve_dofs].set(p.valve_friction_nm),
                     dof_damping=m.dof_damping.at[layout.valve_dofs].set(p.valve_damping_nms),
                     jnt_range=m.jnt_range.at[layout.valve_joints].set(ranges))


def forward(m, d, layout: Layout, vehicle: VehicleParams, p: WorldParams, delivered_n, qfrc_extra=None,
            constants: StepConstants | None = None, sensors=True):
    """MJX's forward dynamics (``mjx.forward``'s stages, 3.17.0) with the hydrodynamics added.

    Args:
      m: MJX model (valve parameters already set, :func:`model_with_params`); d: MJX data.
      vehicle: the vjax.auv parameters (:func:`vehicle_params`); delivered_n: ``(5,)`` [N].
      qfrc_extra: optional ``(nv,)`` further generalised force (tests, disturbances).
      constants: :func:`step_constants` of ``p`` if already computed (the buoyancy terms are read from it).
      sensors: evaluate the acceleration-stage sensors (the force-torque site; ``mjx.sensor_acc``, which
        runs ``rne_postconstraint``): True, False, or a traced boolean scalar (a ``lax.cond``). Nothing
        in the step reads them, so a substep whose data no one observes may skip them.
    Returns:
      the data with ``qacc``, sensors, and ``qfrc_applied``/``xfrc_applied`` set to the forces used.
    """
    with jax.default_matmul_precision("highest"):  # MJX's own products too (TF32 on GPUs otherwise)
        return _forward(m, d, layout, vehicle, p, delivered_n, qfrc_extra, constants, sensors)


def _forward(m, d, layout, vehicle, p, delivered_n, qfrc_extra, constants=None, sensors=True):
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.camlight(m, d)
    d = mjx.tendon(m, d)
    d = mjx.crb(m, d)
    d = mjx.tendon_armature(m, d)
    block = added_mass_block(d.qpos[3:7], vehicle.added_mass)
    d = d.tree_replace({"_impl.M": add_to_mass_matrix(layout, d._impl.M, block)})
    d = mjx.factor_m(m, d)
    d = mjx.collision(m, d)
    d = mjx.make_constraint(m, d)
    d = mjx.transmission(m, d)
    d = mjx.sensor_pos(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.sensor_vel(m, d)
    qfrc = jnp.zeros(m.nv, d.qpos.dtype).at[:6].set(
        vehicle_force(vehicle, d.qpos[:7], d.qvel[:6], delivered_n, p.current_ned))
    if qfrc_extra is not None:
        qfrc = qfrc + qfrc_extra
    d = d.replace(qfrc_applied=qfrc, xfrc_applied=body_wrenches(m, d, layout, p, constants))
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:
        d = d.replace(qacc=d.qacc_smooth)
    else:
        d = mjx.solve(m, d)
    if isinstance(sensors, bool):
        return mjx.sensor_acc(m, d) if sensors else d
    return jax.lax.cond(sensors, lambda x: mjx.sensor_acc(m, x), lambda x: x, d)


def step(m, d, layout: Layout, vehicle: VehicleParams, p: WorldParams, delivered_n, qfrc_extra=None,
         constants: StepConstants | None = None, sensors=True):
    """One MuJoCo Euler step (semi-implicit in velocity) of :func:`forward`."""
    d = forward(m, d, layout, vehicle, p, delivered_n, qfrc_extra, constants, sensors)
    with jax.default_matmul_precision("highest"):
        return mjx.euler(m, d)
