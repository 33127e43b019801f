"""MJCF of the I-AUV world, generated from the same :class:`vjax.auv.params.VehicleParams` as vjax.auv.

The world (Kormushev et al., "Robot Learning for Persistent Autonomy" §4; Carrera et al., "An
intervention-AUV learns how to perform an underwater valve turning", OCEANS 2014: a Girona 500 with
an ECA 5E Micro arm turning T-handle valves on a panel):

* **Vehicle**: one free body whose inertial properties are those of the ``VehicleParams`` (COLA2
  ``sim_config/dynamics.yaml``: 180 kg, I = diag(34.2, 48.1, 40.7) kg m^2, CG at ``cog_m``). The
  mass, CG and inertia describe the WHOLE I-AUV with its arm folded (:attr:`WorldConfig.folded_arm`):
  the hull body gets the remainder after the arm links (:func:`hull_inertial`), so that with the arm
  folded the composite body is exactly the vjax.auv vehicle. The body frame origin is Fossen's CO
  (the free joint sits there), axes FLU (:mod:`vjax.sim.frames`).
* **Thrusters**: 5 sites on the lines of action of the COLA2 configuration matrix B: column i is a
  unit force f_i with moment m_i = p_i x f_i, so the site is at p_i = f_i x m_i / |f_i|^2 (the point of
  the line closest to CO) with its z axis along f_i. The force enters the step as B f through
  :func:`vjax.auv.thrusters.generalised_force` (:mod:`vjax.sim.hydro`), so MJX and vjax.auv share one
  implementation; the sites show where it acts (tests/test_sim.py checks sum_i (p_i x f_i, f_i) = B).
  Stonefish's mesh positions of the thrusters (docs/reference/girona500_parameters.md) differ by up to 3 cm from
  these lines; the matrix is the truth used by the controller, so it is used here.
* **ECA 5E Micro arm** (udg_cirs ``girona500_eca5emicro_gripper.scn``; Stonefish
  ``UnderwaterTestManager.cpp``): mounted at (0.74, -0.011, 0.386) m (FRD) from the body origin
  (taken as Stonefish's vehicle origin), slew axis pointing down; standard DH a = [0.1065, 0.23332,
  0.103, 0] m, alpha = [-pi/2, 0, pi/2, 0], d = [0, 0, 0, 0.201] m, joint limits slew [-0.43, 1.54],
  shoulder [-0.10, 1.45], elbow [-1.22, 0.645] rad, wrist roll continuous; link masses 3.8 (base),
  0.85, 5.7, 1.5, 0.9 kg. Not public, so chosen here [EST]: DH zero offsets 0; each link a solid
  cylinder of radius 0.04 m along its DH segment (COM at the middle); a 0.1 kg gripper beyond the
  wrist with the force-torque site at the wrist flange and the tip 0.086 m further. ``arm="locked"``
  welds the links at the folded pose (no joints: exactly rigid); ``"actuated"`` gives 4 hinges with
  position actuators; ``"none"`` leaves the arm out (the vehicle alone).
* **End-effector**: the ``ft`` site (MuJoCo ``force``/``torque`` sensors ``ft_force``/``ft_torque``:
  the wrench of the gripper subtree at the site, in the site frame), a contact sphere ``ee`` of radius
  2 cm at the tip, the ``in_hand`` camera looking along the gripper axis.
* **Panel** (udg_pandora ``valve_tracker.yaml`` / ``valvePanel.urdf``): 4 T-handle valves at (-0.25,
  -0.125), (0, -0.125), (0, 0.125), (0.25, -0.125) m from the panel centre, 0.11 m out of the panel,
  each on a hinge about the panel normal with ``frictionloss`` and ``damping`` (vmapped parameters,
  :class:`vjax.sim.hydro.WorldParams`). The handle bar (a capsule 0.12 m long, radius 1.2 cm) and the
  panel face (a plane: an infinite wall) are the only geoms the end-effector touches: the only contact
  pairs are ``ee``-handle and ``ee``-panel; every other geom is visual (contype = conaffinity = 0).
  A blocked valve is locked: its joint range collapses to [0, 0] (``WorldParams.valve_locked`` = 1), a
  position constraint that holds it within about R tau / k (5e-5 rad at 3 N m here). A high friction
  alone does not hold a valve still: MuJoCo's friction loss is a soft constraint, and below the friction
  torque a valve creeps at about R tau / b (R = (1 - d)/d / J the regulariser, b = 2/(d t_c) the
  reference damping; MuJoCo documentation, "Solver parameters"), about 1e-3 rad/s per N m with the
  valves' solref (t_c = 2 time steps) and solimp (d = 0.99) and 0.01 kg m^2 armature.
* MuJoCo's fluid model is off (density = viscosity = 0); the hydrodynamics are :mod:`vjax.sim.hydro`.

Open the model in MuJoCo's viewer: ``python -m vjax.sim --out world.xml && python -m
mujoco.viewer --mjcf=world.xml`` (docs/reference/mjx_hydrodynamics.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from vjax.auv.params import GRAVITY, VehicleParams, cola2_params
from vjax.sim.frames import FLIP, mat_to_quat

ARM_MODES = ("none", "locked", "actuated")
JACOBIANS = ("dense", "sparse")
SOLVERS = ("Newton", "CG")  # MuJoCo's (and MJX's) constraint solvers; PGS is MuJoCo C only

# ECA 5E Micro, standard DH (udg_cirs iauv_simulation scenario; Stonefish UnderwaterTestManager.cpp) [GEOM].
DH_A = (0.1065, 0.23332, 0.103, 0.0)
DH_ALPHA = (-np.pi / 2, 0.0, np.pi / 2, 0.0)
DH_D = (0.0, 0.0, 0.0, 0.201)
JOINT_NAMES = ("slew", "shoulder", "elbow", "roll")
JOINT_LIMITS = ((-0.43, 1.54), (-0.10, 1.45), (-1.22, 0.645), None)  # roll continuous [GEOM]
ARM_MOUNT_FRD = (0.74, -0.011, 0.386)  # [m] from the vehicle origin [GEOM]
BASE_MASS = 3.8  # [kg] [GEOM]
LINK_MASSES = (0.85, 5.7, 1.5, 0.9)  # [kg] [GEOM]
GRIPPER_MASS = 0.1  # [kg] [EST] the jaw beyond the force-torque sensor
GRIPPER_LENGTH = 0.086  # [m] wrist flange to tip [GEOM]
LINK_RADIUS = 0.04  # [m] [EST]
# Valve layout on the panel [m] (udg_pandora valve_tracker.yaml) [public].
VALVE_LAYOUT = ((-0.25, -0.125, 0.11), (0.0, -0.125, 0.11), (0.0, 0.125, 0.11), (0.25, -0.125, 0.11))
HANDLE_HALF_LENGTH = 0.06  # [m] [EST]
HANDLE_RADIUS = 0.012  # [m] [EST]
EE_RADIUS = 0.02  # [m] [EST]
VALVE_FREE_RANGE = 1000.0  # [rad] joint range of a valve that is not locked (about 160 turns: no limit in practice)
ARM_BODIES = ("arm_base", "link1", "link2", "link3", "link4", "gripper")


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Static settings of the generated world.

    Attributes:
      arm: ``"none"``, ``"locked"`` (links welded at ``folded_arm``) or ``"actuated"`` (4 hinges).
      panel: include the valve panel.
      timestep: MuJoCo time step [s] (Euler, semi-implicit in velocity).
      jacobian: MuJoCo's mass-matrix storage, ``"dense"`` or ``"sparse"`` (both supported by hydro).
      folded_arm: the 4 joint angles [rad] of the folded (stowed) arm; the vehicle's inertial
        parameters describe the whole I-AUV in this pose.
      panel_pos_ned: panel centre in NED [m]; the panel faces south (its normal points to -north).
      servo_kp, servo_kv: position-actuator stiffness [N m/rad] and joint damping [N m s/rad].
      valve_armature: rotor inertia of each valve [kg m^2] [EST].
      arm_drag_diameter, arm_drag_coefficient: link width [m] and drag coefficient of the arm drag
        model (:func:`arm_drag_defaults`).
      solver_iterations, ls_iterations: the most iterations of MuJoCo's (and MJX's) Newton constraint
        solver and of its line search per step (MuJoCo's defaults 100 and 50; here 100 and 8). The
        solver stops earlier at its tolerance; under ``vmap`` MJX runs its ``while`` loop until the
        slowest world has converged, so a small cap (mujoco_playground's environments use 4-10 and 8-20)
        bounds the cost of a batch of worlds with contacts or joint limits, at a looser constraint
        solution. MJX's line search does not stop early at all: it is a ``lax.scan`` of exactly
        ``ls_iterations`` steps whose finished steps are a ``lax.cond`` no-op (mujoco/mjx/_src/solver.py,
        ``_while_loop_scan``, 3.17.0, kept for reverse-mode autodiff), and under ``vmap`` a ``cond``
        becomes a ``select`` that evaluates the step anyway: every solver iteration of every world pays
        for all ``ls_iterations`` steps. Hence the default 8 (measured, 2026-12-22: on the CPU the
        panel world pressed on a handle stepped 3.3x faster than at 50, its states after 25 steps of 64
        worlds bit-identical; 8 + 8 randomised missions of :mod:`vjax.mission` gave the same outcomes,
        mission times and retries, the EKF's recorded errors equal to 1e-6 relative); ``ls_iterations=50`` gives
        MuJoCo's.
      solver: MuJoCo's constraint solver, ``"Newton"`` (MuJoCo's default: a Cholesky factorisation of the
        nv x nv Hessian every iteration) or ``"CG"`` (nonlinear conjugate gradient: no factorisation, more
        iterations; MuJoCo documentation, "Computation: solver"). Both minimise the same convex problem, so
        at convergence they give the same constraint forces; they differ in cost and at a capped iteration
        count.
    """

    arm: str = "actuated"
    panel: bool = True
    timestep: float = 0.002
    jacobian: str = "dense"
    folded_arm: tuple = (0.0, 1.45, -1.22, 0.0)
    panel_pos_ned: tuple = (2.0, 0.0, 0.6)
    servo_kp: float = 200.0
    servo_kv: float = 20.0
    valve_armature: float = 0.01
    arm_drag_diameter: float = 0.08
    arm_drag_coefficient: float = 1.0
    solver_iterations: int = 100
    ls_iterations: int = 8
    solver: str = "Newton"

    def __post_init__(self):
        if self.arm not in ARM_MODES:
            raise ValueError(f"arm: expected one of {ARM_MODES}, got {self.arm!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver: expected one of {SOLVERS}, got {self.solver!r}")
        if self.jacobian not in JACOBIANS:
            raise ValueError(f"jacobian: expected one of {JACOBIANS}, got {self.jacobian!r}")
        if not (np.isfinite(self.timestep) and self.timestep > 0):
            raise ValueError(f"timestep: expected a positive number of seconds, got {self.timestep!r}")
        folded = np.asarray(self.folded_arm, dtype=float)
        if folded.shape != (4,) or not np.all(np.isfinite(folded)):
            raise ValueError(f"folded_arm: expected 4 finite joint angles [rad], got {self.folded_arm!r}")
        for name, value, limits in zip(JOINT_NAMES, folded, JOINT_LIMITS):
            if limits is not None and not limits[0] - 1e-9 <= value <= limits[1] + 1e-9:
                raise ValueError(f"folded_arm: {name} = {value} outside its limits {limits} [rad]")
        if np.asarray(self.panel_pos_ned, dtype=float).shape != (3,):
            raise ValueError(f"panel_pos_ned: expected 3 coordinates [m], got {self.panel_pos_ned!r}")
        for name in ("solver_iterations", "ls_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        for name in ("servo_kp", "servo_kv", "valve_armature", "arm_drag_diameter", "arm_drag_coefficient"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.ravel(values))


def _rot_x_quat(angle: float) -> np.ndarray:
    return np.array([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0])


def _rot_z_quat(angle: float) -> np.ndarray:
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def _quat_mul(a, b) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _cylinder_inertia(mass: float, length: float, axis: int) -> np.ndarray:
    """Principal inertia ``(3,)`` of a solid cylinder of radius LINK_RADIUS along ``axis`` (0 = x, 2 = z)."""
    axial = 0.5 * mass * LINK_RADIUS ** 2
    perp = mass * (3 * LINK_RADIUS ** 2 + length ** 2) / 12
    out = np.full(3, perp)
    out[axis] = axial
    return out


def thruster_sites(configuration) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(5, 3)`` and unit directions ``(5, 3)`` (FRD body frame) of the thrusters' lines of action.

    Column i of B = [f_i; m_i] is a force along f_i whose moment about CO is m_i = p_i x f_i; the point of
    that line closest to CO is p_i = f_i x m_i / |f_i|^2. Raises ``ValueError`` for a column with a moment
    along its own force (f . m != 0: a pure torque no point force can give) or a zero force."""
    b = np.asarray(configuration, dtype=float)
    points, directions = [], []
    for i in range(b.shape[1]):
        f, m = b[:3, i], b[3:, i]
        norm2 = float(f @ f)
        if norm2 == 0 or abs(float(f @ m)) > 1e-9 * max(1.0, np.linalg.norm(m)) * np.sqrt(norm2):
            raise ValueError(f"configuration: column {i} = {b[:, i]} is not a point force (f x m form)")
        points.append(np.cross(f, m) / norm2)
        directions.append(f / np.sqrt(norm2))
    return np.array(points), np.array(directions)


def arm_drag_defaults(config: WorldConfig, density: float = 1030.0) -> np.ndarray:
    """Quadratic drag coefficients ``(6,)`` [N s^2/m^2] of the arm bodies (:data:`ARM_BODIES`):
    1/2 rho C_d L D per link (Morison cross-flow drag of a cylinder of length L and diameter D, C_d about
    1 at Re ~ 1e4-1e5; Hoerner, "Fluid-Dynamic Drag", 1965, ch. 3), rho = 1030 kg/m^3 (COLA2 sim)."""
    lengths = np.array([0.12, *(max(a, d) for a, d in zip(DH_A, DH_D)), GRIPPER_LENGTH])
    return 0.5 * density * config.arm_drag_coefficient * lengths * config.arm_drag_diameter


def _vehicle_flu(params: VehicleParams) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, CG (3,), inertia about the CG (3, 3)) of the whole vehicle in the FLU body frame."""
    mass = float(params.mass_kg)
    cg = FLIP @ np.asarray(params.cog_m, dtype=float)
    inertia = FLIP @ np.asarray(params.inertia_kgm2, dtype=float) @ FLIP
    return mass, cg, inertia


def _parallel_axis(mass: float, r: np.ndarray) -> np.ndarray:
    return mass * (float(r @ r) * np.eye(3) - np.outer(r, r))


def _build(params: VehicleParams, config: WorldConfig, hull: tuple | None) -> str:
    """The MJCF text; ``hull = (mass, com (3,), inertia (3, 3))`` in FLU, or None for the whole vehicle."""
    mass, cg, inertia = _vehicle_flu(params) if hull is None else hull
    root = ET.Element("mujoco", model="girona500_eca5e_micro_valve_panel")
    ET.SubElement(root, "compiler", angle="radian", inertiafromgeom="false", autolimits="true")
    ET.SubElement(root, "option", timestep=f"{config.timestep:.12g}", gravity=f"0 0 {-GRAVITY:.12g}", density="0",
                  viscosity="0", integrator="Euler", jacobian=config.jacobian, solver=config.solver,
                  iterations=str(int(config.solver_iterations)), ls_iterations=str(int(config.ls_iterations)))
    ET.SubElement(ET.SubElement(root, "visual"), "global", offwidth="640", offheight="480")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", contype="0", conaffinity="0", rgba="0.8 0.8 0.2 1")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", name="grid", type="2d", builtin="checker", width="256", height="256",
                  rgb1="0.1 0.2 0.3", rgb2="0.2 0.3 0.4")
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="8 8")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", pos="0 0 10", dir="0 0 -1", directional="true")
    ET.SubElement(world, "geom", name="seabed", type="plane", pos="0 0 -5", size="20 20 0.1", material="grid")

    vehicle = ET.SubElement(world, "body", name="vehicle", pos="0 0 0")
    ET.SubElement(vehicle, "freejoint", name="vehicle")
    ET.SubElement(vehicle, "inertial", pos=_fmt(cg), mass=f"{mass:.12g}",
                  fullinertia=_fmt([inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2],
                                    inertia[1, 2]]))
    # Visual hulls [GEOM, approximate]: two upper floats and a lower pressure hull, 1.507 m x 0.307 m.
    for name, pos in (("hull_port", (0.0, 0.3, 0.25)), ("hull_starboard", (0.0, -0.3, 0.25)),
                      ("hull_lower", (0.0, 0.0, -0.2))):
        ET.SubElement(vehicle, "geom", name=name, type="capsule", size="0.1535 0.6", pos=_fmt(pos),
                      zaxis="1 0 0", rgba="0.9 0.6 0.1 1")
    points, directions = thruster_sites(params.configuration)
    for i, (p, f) in enumerate(zip(points, directions)):
        ET.SubElement(vehicle, "site", name=f"thruster{i + 1}", pos=_fmt(FLIP @ p), zaxis=_fmt(FLIP @ f),
                      type="cylinder", size="0.05 0.04", rgba="0.2 0.2 0.2 1")
    ET.SubElement(vehicle, "site", name="cob", pos=_fmt(FLIP @ np.asarray(params.cob_m, float)), size="0.02",
                  rgba="0 0 1 1")

    if config.arm != "none":
        base = ET.SubElement(vehicle, "body", name="arm_base", pos=_fmt(FLIP @ np.asarray(ARM_MOUNT_FRD)),
                             quat="0 1 0 0")  # slew axis (DH z0) points down: the base frame is FRD-aligned
        ET.SubElement(base, "inertial", pos="0 0 0.06", mass=f"{BASE_MASS}",
                      diaginertia=_fmt(_cylinder_inertia(BASE_MASS, 0.12, 2)))
        ET.SubElement(base, "geom", type="cylinder", size=f"{LINK_RADIUS + 0.01} 0.06", pos="0 0 0.06",
                      rgba="0.3 0.3 0.3 1")
        parent = base
        for i in range(4):
            quat = np.array([1.0, 0.0, 0.0, 0.0]) if i == 0 else _rot_x_quat(DH_ALPHA[i - 1])
            pos = np.zeros(3) if i == 0 else np.array([DH_A[i - 1], 0.0, DH_D[i - 1]])
            if config.arm == "locked":
                quat = _quat_mul(quat, _rot_z_quat(config.folded_arm[i]))
            link = ET.SubElement(parent, "body", name=f"link{i + 1}", pos=_fmt(pos), quat=_fmt(quat))
            if config.arm == "actuated":
                joint = dict(name=JOINT_NAMES[i], type="hinge", axis="0 0 1", damping=f"{config.servo_kv:.12g}",
                             armature="0.01")
                if JOINT_LIMITS[i] is not None:
                    joint["range"] = _fmt(JOINT_LIMITS[i])
                ET.SubElement(link, "joint", **joint)
            a, d = DH_A[i], DH_D[i]
            length, axis = (a, 0) if a > 0 else (d, 2)
            end = np.array([a, 0.0, d])
            ET.SubElement(link, "inertial", pos=_fmt(end / 2), mass=f"{LINK_MASSES[i]}",
                          diaginertia=_fmt(_cylinder_inertia(LINK_MASSES[i], length, axis)))
            ET.SubElement(link, "geom", type="capsule", fromto=_fmt(np.concatenate([np.zeros(3), end])),
                          size=f"{LINK_RADIUS}", rgba="0.5 0.5 0.5 1")
            parent = link
        gripper = ET.SubElement(parent, "body", name="gripper", pos=_fmt([0.0, 0.0, DH_D[3]]))
        ET.SubElement(gripper, "inertial", pos=_fmt([0, 0, GRIPPER_LENGTH / 2]), mass=f"{GRIPPER_MASS}",
                      diaginertia=_fmt(_cylinder_inertia(GRIPPER_MASS, GRIPPER_LENGTH, 2)))
        ET.SubElement(gripper, "site", name="ft", pos="0 0 0", size="0.015", rgba="1 0 0 1")
        ET.SubElement(gripper, "geom", type="box", size=f"0.01 0.03 {GRIPPER_LENGTH / 2}",
                      pos=_fmt([0, 0, GRIPPER_LENGTH / 2]), rgba="0.2 0.2 0.8 1")
        ET.SubElement(gripper, "geom", name="ee", type="sphere", size=f"{EE_RADIUS}",
                      pos=_fmt([0, 0, GRIPPER_LENGTH]), rgba="1 0.2 0.2 1")
        ET.SubElement(gripper, "site", name="ee_tip", pos=_fmt([0, 0, GRIPPER_LENGTH]), size="0.005")
        # In-hand camera [EST]: 4 cm off the gripper axis, looking along it (MuJoCo cameras look along -z).
        ET.SubElement(gripper, "site", name="camera", pos="0.04 0 0.02", size="0.008", rgba="0 1 0 1")
        ET.SubElement(gripper, "camera", name="in_hand", pos="0.04 0 0.02", xyaxes="0 1 0 1 0 0", fovy="60")

    if config.panel:
        rotation = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # columns: panel x, y, z
        panel = ET.SubElement(world, "body", name="panel", pos=_fmt(FLIP @ np.asarray(config.panel_pos_ned, float)),
                              quat=_fmt(mat_to_quat(rotation)))
        ET.SubElement(panel, "geom", name="panel_face", type="plane", size="0.5 0.3 0.01", rgba="0.7 0.7 0.7 1")
        for i, (x, y, z) in enumerate(VALVE_LAYOUT):
            valve = ET.SubElement(panel, "body", name=f"valve{i + 1}", pos=_fmt([x, y, 0.0]))
            # frictionloss > 0 and limited so that MJX makes friction and limit rows for every valve (their
            # values are parameters); stiff solref/solimp (timeconst 2 steps, d = 0.99) limit the creep of
            # MuJoCo's soft friction below the friction torque (module docstring).
            stiff = f"{2 * config.timestep:.12g} 1"
            ET.SubElement(valve, "joint", name=f"valve{i + 1}", type="hinge", axis="0 0 1", damping="1",
                          frictionloss="1", armature=f"{config.valve_armature:.12g}", limited="true",
                          range=_fmt([-VALVE_FREE_RANGE, VALVE_FREE_RANGE]), solreffriction=stiff,
                          solimpfriction="0.99 0.99 0.001", solreflimit=stiff, solimplimit="0.99 0.99 0.001")
            ET.SubElement(valve, "inertial", pos=_fmt([0, 0, z]), mass="0.2", diaginertia="1e-4 1e-4 1e-4")
            ET.SubElement(valve, "geom", type="cylinder", size=f"0.01 {z / 2}", pos=_fmt([0, 0, z / 2]),
                          rgba="0.4 0.4 0.4 1")
            ET.SubElement(valve, "geom", name=f"handle{i + 1}", type="capsule",
                          fromto=_fmt([-HANDLE_HALF_LENGTH, 0, z, HANDLE_HALF_LENGTH, 0, z]),
                          size=f"{HANDLE_RADIUS}", rgba="0.8 0.1 0.1 1")
    if config.arm != "none" and config.panel:
        contact = ET.SubElement(root, "contact")
        for i in range(len(VALVE_LAYOUT)):
            ET.SubElement(contact, "pair", geom1="ee", geom2=f"handle{i + 1}", condim="3")
        ET.SubElement(contact, "pair", geom1="ee", geom2="panel_face", condim="3")
    if config.arm == "actuated":
        actuator = ET.SubElement(root, "actuator")
        for name, limits in zip(JOINT_NAMES, JOINT_LIMITS):
            ET.SubElement(actuator, "position", name=name, joint=name, kp=f"{config.servo_kp:.12g}",
                          **({"ctrlrange": _fmt(limits)} if limits is not None else {}))
    if config.arm != "none":
        sensor = ET.SubElement(root, "sensor")
        ET.SubElement(sensor, "force", name="ft_force", site="ft")
        ET.SubElement(sensor, "torque", name="ft_torque", site="ft")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def hull_inertial(params: VehicleParams, config: WorldConfig) -> tuple[float, np.ndarray, np.ndarray]:
    """The hull's (mass, COM (3,), inertia about its COM (3, 3)) in FLU such that hull + arm (folded) has
    the ``VehicleParams``' mass, CG and inertia exactly (the arm's share computed by MuJoCo's own kinematics
    on a first compile of the model). Raises ``ValueError`` if the remainder is not a physical body."""
    mass, cg, inertia = _vehicle_flu(params)
    if config.arm == "none":
        return mass, cg, inertia
    model = mujoco.MjModel.from_xml_string(_build(params, config, None))
    data = mujoco.MjData(model)
    if config.arm == "actuated":
        for name, angle in zip(JOINT_NAMES, config.folded_arm):
            data.qpos[model.jnt_qposadr[model.joint(name).id]] = angle
    mujoco.mj_kinematics(model, data)
    arm_mass, arm_first, arm_inertia = 0.0, np.zeros(3), np.zeros((3, 3))
    bodies = []
    for name in ARM_BODIES:
        b = model.body(name).id
        rot = data.ximat[b].reshape(3, 3)
        bodies.append((float(model.body_mass[b]), data.xipos[b].copy(), rot @ np.diag(model.body_inertia[b]) @ rot.T))
    for m_i, c_i, _ in bodies:
        arm_mass += m_i
        arm_first += m_i * c_i
    hull_mass = mass - arm_mass
    if hull_mass <= 0:
        raise ValueError(f"mass_kg: expected more than the arm's {arm_mass:.3f} kg, got {mass}")
    hull_com = (mass * cg - arm_first) / hull_mass
    for m_i, c_i, i_i in bodies:  # arm inertia about the whole vehicle's CG
        arm_inertia += i_i + _parallel_axis(m_i, c_i - cg)
    hull_inertia = inertia - arm_inertia - _parallel_axis(hull_mass, hull_com - cg)
    eig = np.linalg.eigvalsh(hull_inertia)
    if eig.min() <= 0 or eig.max() > eig.sum() - eig.max() + 1e-9:
        raise ValueError(f"inertia_kgm2: the hull's remainder after the folded arm is not a physical inertia "
                         f"(principal moments {eig}); the vehicle's inertia must include the arm's")
    return hull_mass, hull_com, 0.5 * (hull_inertia + hull_inertia.T)


def build_mjcf(params: VehicleParams | None = None, config: WorldConfig | None = None) -> str:
    """The world's MJCF text for ``params`` (default: :func:`vjax.auv.params.cola2_params`) and ``config``."""
    params = cola2_params() if params is None else params
    config = WorldConfig() if config is None else config
    return _build(params, config, hull_inertial(params, config))


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description="Write the I-AUV world's MJCF (open it with "
                                                 "`python -m mujoco.viewer --mjcf=FILE`).")
    parser.add_argument("--out", default="vjax_iauv_world.xml")
    parser.add_argument("--arm", default="actuated", choices=ARM_MODES)
    parser.add_argument("--no-panel", action="store_true")
    args = parser.parse_args(argv)
    text = build_mjcf(config=WorldConfig(arm=args.arm, panel=not args.no_panel))
    with open(args.out, "w") as handle:
        handle.write(text)
    return args.out


if __name__ == "__main__":
    main()
