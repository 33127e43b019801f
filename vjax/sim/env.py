"""The MJX I-AUV world with a mujoco_playground-like interface: ``reset(key, params) -> State``,
``step(state, action) -> State``, episodes as one ``lax.scan``.

The world is the Girona 500 with the ECA 5E Micro arm and the PANDORA valve panel of
:mod:`vjax.sim.mjcf` (Kormushev et al., "Robot Learning for Persistent Autonomy" §4; Carrera et al.,
OCEANS 2014), stepped by MJX with the hydrodynamics of :mod:`vjax.sim.hydro`. Every physical
parameter that may differ between worlds (added mass, damping, buoyancy and its centre, current,
thruster health, valve friction and damping, arm drag and buoyancy) is a leaf of
:class:`vjax.sim.hydro.WorldParams` carried in the :class:`State`, so ``jax.vmap(world.reset)`` over a
batch of parameters gives a batch of different worlds and ``jax.vmap(world.step)`` steps them.

Action ``(5 + n_arm,)``: the 5 thruster force commands [N] (COLA2 order, saturated, lagged and
health-scaled exactly as vjax.auv: :mod:`vjax.auv.thrusters`), then, with ``arm="actuated"``, the 4
arm joint position targets [rad]. The action is held for ``substeps`` MuJoCo steps.

Observation ``(obs_size,)``: eta (6: NED position [m], ZYX Euler angles [rad]), nu (6: FRD body
velocity), arm joint angles and rates (2 n_arm), the force-torque reading (6: force [N] and torque
[N m] in the ``ft`` site frame; only with an arm), valve angles (n_valves), thruster lag state (5) [N].

Reward: minus the distance [m] from the end-effector tip to the handle of valve ``target_valve``
(arm and panel present), else minus the vehicle's distance to the NED origin (the start). ``done``: the state became
non-finite or left a 50 m box; a done world is not stepped again (its data stay at the last finite
state), so a NaN never propagates silently.

Input checks at the boundary (:mod:`vjax.validation`'s rules: shapes always, values on concrete
inputs): unknown parameter names, wrong shapes, negative masses or damping, health outside [0, 1],
a non-physical added mass, wrong action shapes, a non-finite state or action raise ``ValueError``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from vjax import validation
from vjax.auv import thrusters
from vjax.auv.params import GRAVITY, VehicleParams, cola2_params, rigid_body_mass_matrix, validate_params
from vjax.sim import frames, hydro, mjcf
from vjax.sim.hydro import WorldParams

BOX_HALF_SIZE_M = 50.0
VALVE_DAMPING_NMS = 1.0  # [N m s/rad] the valves' default viscous damping [GUESS: no public valve torque]


@struct.dataclass
class State:
    """One world's state (a pytree): MJX data, observation, reward, done, info, and its parameters.

    ``info``: ``thrust_n`` (5,) thruster lag state [N], ``steps`` () env steps taken, ``key`` its PRNG key,
    ``qfrc_external`` (nv,) a further generalised force applied at every step (a disturbance: e.g. a
    torque on a valve, a push on the vehicle; zero after ``reset``).
    """

    data: mjx.Data
    observation: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict
    params: WorldParams


def _param_shapes(n_valves: int, n_arm_bodies: int) -> dict:
    return dict(added_mass=(6, 6), linear_damping=(6,), quadratic_damping=(6,), buoyancy_n=(), cob_m=(3,),
                current_ned=(3,), health=(5,), valve_friction_nm=(n_valves,), valve_damping_nms=(n_valves,),
                valve_locked=(n_valves,),
                arm_drag=(n_arm_bodies,), arm_buoyancy_ratio=())


class World:
    """A compiled I-AUV world (static: the MJCF, the MJX model and the vehicle's rigid-body data).

    Args:
      vehicle: the vjax.auv parameters the MJCF is generated from (default COLA2,
        :func:`vjax.auv.params.cola2_params`); their hydrodynamic entries are the default
        :class:`WorldParams`.
      config: :class:`vjax.sim.mjcf.WorldConfig`.
      substeps: MuJoCo steps per ``step`` (the action is held over them).
      target_valve: index of the valve whose handle the reward measures.
      reset_noise_m: standard deviation [m] of the random start offset drawn from ``reset``'s key.
    """

    def __init__(self, vehicle: VehicleParams | None = None, config: mjcf.WorldConfig | None = None,
                 substeps: int = 1, target_valve: int = 0, reset_noise_m: float = 0.0):
        vehicle = cola2_params() if vehicle is None else vehicle
        validation.check_instance("vehicle", vehicle, VehicleParams)
        validate_params(vehicle)
        config = mjcf.WorldConfig() if config is None else config
        validation.check_instance("config", config, mjcf.WorldConfig)
        self.substeps = validation.check_int("substeps", substeps, 1)
        self.target_valve = validation.check_int("target_valve", target_valve, 0)
        if config.panel and self.target_valve >= len(mjcf.VALVE_LAYOUT):
            raise ValueError(f"target_valve: expected 0-{len(mjcf.VALVE_LAYOUT) - 1}, got {target_valve}")
        self.reset_noise_m = validation.check_real("reset_noise_m", reset_noise_m, 0.0)
        dtype = jnp.zeros(()).dtype  # float64 under jax_enable_x64, else float32
        self.vehicle = jax.tree.map(lambda x: jnp.asarray(np.asarray(x, dtype=float), dtype), vehicle)
        self.config = config
        self.xml = mjcf.build_mjcf(vehicle, config)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        self.model = mjx.put_model(self.mj_model)
        self.layout = self._layout()
        self.n_arm = 4 if config.arm == "actuated" else 0
        self.n_valves = len(mjcf.VALVE_LAYOUT) if config.panel else 0
        self.action_size = 5 + self.n_arm
        self.dt = config.timestep * self.substeps
        self._shapes = _param_shapes(self.n_valves, self.layout.arm_bodies.size)
        self._arm_qpos = np.array([self.mj_model.jnt_qposadr[self.mj_model.joint(n).id]
                                   for n in mjcf.JOINT_NAMES]) if self.n_arm else np.zeros(0, int)
        self._arm_dofs = np.array([self.mj_model.jnt_dofadr[self.mj_model.joint(n).id]
                                   for n in mjcf.JOINT_NAMES]) if self.n_arm else np.zeros(0, int)
        self._valve_qpos = np.array([self.mj_model.jnt_qposadr[self.mj_model.joint(f"valve{i + 1}").id]
                                     for i in range(self.n_valves)], dtype=int)
        self.observation_size = 6 + 6 + 2 * self.n_arm + (6 if config.arm != "none" else 0) + self.n_valves + 5
        self._reset_jit = jax.jit(self._reset)
        self._step_jit = jax.jit(self._step)
        self._rollout_jit = jax.jit(self._rollout)

    # -- construction ---------------------------------------------------------------------------
    def _layout(self) -> hydro.Layout:
        m = self.mj_model
        vehicle = m.body("vehicle").id
        if m.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or m.jnt_bodyid[0] != vehicle or m.jnt_dofadr[0] != 0:
            raise RuntimeError("the vehicle's free joint must be joint 0 with dofs 0-5")
        arm = np.array([m.body(n).id for n in mjcf.ARM_BODIES]) if self.config.arm != "none" else np.zeros(0, int)
        data = mujoco.MjData(m)
        if self.config.arm == "actuated":
            for name, angle in zip(mjcf.JOINT_NAMES, self.config.folded_arm):
                data.qpos[m.jnt_qposadr[m.joint(name).id]] = angle
        mujoco.mj_kinematics(m, data)  # vehicle at the origin, identity: world = FLU body frame
        joints = np.array([m.joint(f"valve{i + 1}").id for i in range(len(mjcf.VALVE_LAYOUT))]
                          ) if self.config.panel else np.zeros(0, int)
        valves = m.jnt_dofadr[joints] if joints.size else np.zeros(0, int)
        adr, row, col = hydro.sparse_block_entries(m)
        return hydro.Layout(vehicle_body=int(vehicle), arm_bodies=arm, arm_masses=m.body_mass[arm].copy(),
                            arm_folded_com=data.xipos[arm].copy(), valve_dofs=valves, valve_joints=joints,
                            sparse=self.config.jacobian == "sparse", mass_adr=adr, mass_row=row, mass_col=col)

    def default_params(self, **overrides) -> WorldParams:
        """The world's parameters: the vehicle's hydrodynamics, still water, healthy thrusters, valves with
        1 N m friction and 1 N m s/rad damping [GUESS: no public valve torque], none locked, the arm drag of
        :func:`vjax.sim.mjcf.arm_drag_defaults` and neutrally buoyant links. ``overrides`` replace fields
        by name (unknown names raise ``ValueError``); the result is validated."""
        unknown = sorted(set(overrides) - set(self._shapes))
        if unknown:
            raise ValueError(f"unknown parameter name(s) {unknown}; expected some of {sorted(self._shapes)}")
        dtype = self.vehicle.mass_kg.dtype
        values = dict(added_mass=self.vehicle.added_mass, linear_damping=self.vehicle.linear_damping,
                      quadratic_damping=self.vehicle.quadratic_damping, buoyancy_n=self.vehicle.buoyancy_n,
                      cob_m=self.vehicle.cob_m, current_ned=jnp.zeros(3, dtype), health=jnp.ones(5, dtype),
                      valve_friction_nm=jnp.ones(self.n_valves, dtype),
                      valve_damping_nms=jnp.full(self.n_valves, VALVE_DAMPING_NMS, dtype),
                      valve_locked=jnp.zeros(self.n_valves, dtype),
                      arm_drag=jnp.asarray(mjcf.arm_drag_defaults(self.config)[:self.layout.arm_bodies.size], dtype),
                      arm_buoyancy_ratio=jnp.asarray(1.0, dtype))
        for name, value in overrides.items():
            validation.shape_of(name, value)
            values[name] = jnp.asarray(value, dtype)
        params = WorldParams(**values)
        self._check_single(params)
        return params

    def validate_params(self, params: WorldParams) -> None:
        """``ValueError`` for a wrong shape (a leading batch is allowed) or a non-physical value; value
        checks only on concrete leaves (:mod:`vjax.validation`)."""
        validation.check_instance("params", params, WorldParams)
        batch = None
        for name, shape in self._shapes.items():
            got = validation.check_shape(f"params.{name}", getattr(params, name), (..., *shape))
            lead = got[:len(got) - len(shape)]
            if batch is None:
                batch = lead
            elif lead != batch:
                raise ValueError(f"params.{name}: expected the batch shape {batch} of the other leaves, got {lead}")
        p = params
        for name in self._shapes:
            validation.check_finite(f"params.{name}", getattr(p, name))
        validation.check_range("params.health", p.health, 0.0, 1.0, what="1 healthy, 0 broken")
        validation.check_range("params.valve_locked", p.valve_locked, 0.0, 1.0, what="1 blocked, 0 free")
        for name in ("linear_damping", "quadratic_damping", "valve_damping_nms", "arm_drag", "arm_buoyancy_ratio",
                     "valve_friction_nm", "buoyancy_n"):
            validation.check_range(f"params.{name}", getattr(p, name), 0.0, what="a magnitude")
        added = validation.concrete(p.added_mass)
        if added is not None:
            added = added.reshape(-1, 6, 6)
            if not np.allclose(added, np.swapaxes(added, -1, -2), atol=1e-8 * max(1.0, np.abs(added).max())):
                raise ValueError("params.added_mass: expected a symmetric matrix")
            eig = np.linalg.eigvalsh(added).min()
            if eig < -1e-9 * max(1.0, np.abs(added).max()):
                raise ValueError(f"params.added_mass: expected a positive semi-definite matrix (no negative "
                                 f"added mass), got smallest eigenvalue {eig:g}")
        buoyancy = validation.concrete(p.buoyancy_n)
        ratio = validation.concrete(p.arm_buoyancy_ratio)
        if buoyancy is not None and ratio is not None and self.layout.arm_bodies.size:
            links = ratio * GRAVITY * float(self.layout.arm_masses.sum())
            if np.any(buoyancy <= links):
                raise ValueError(f"params.buoyancy_n: expected more than the arm links' buoyancy {np.max(links):.4g} N "
                                 f"(the hull's share must be positive), got {buoyancy}")

    # -- state ----------------------------------------------------------------------------------
    def initial_data(self, eta=None, nu=None, arm_qpos=None) -> mjx.Data:
        """MJX data at NED pose ``eta (6,)`` with body velocity ``nu (6,)`` (default: origin, at rest), the
        arm at ``arm_qpos (4,)`` (default folded), valves at 0."""
        d = mjx.make_data(self.model)
        dtype = d.qpos.dtype
        eta = jnp.zeros(6, dtype) if eta is None else jnp.asarray(eta, dtype)
        nu = jnp.zeros(6, dtype) if nu is None else jnp.asarray(nu, dtype)
        qpos = d.qpos.at[:7].set(frames.eta_to_qpos(eta))
        if self.n_arm:
            arm = jnp.asarray(self.config.folded_arm if arm_qpos is None else arm_qpos, dtype)
            qpos = qpos.at[self._arm_qpos].set(arm)
        qvel = d.qvel.at[:6].set(frames.nu_to_qvel(qpos[:7], nu))
        ctrl = d.ctrl
        if self.n_arm:
            ctrl = ctrl.at[:].set(qpos[self._arm_qpos])
        return _uncommitted(d.replace(qpos=qpos, qvel=qvel, ctrl=ctrl))

    def _observe(self, d: mjx.Data, thrust):
        parts = [frames.qpos_to_eta(d.qpos[:7]), frames.qvel_to_nu(d.qpos[:7], d.qvel[:6])]
        if self.n_arm:
            parts += [d.qpos[self._arm_qpos], d.qvel[self._arm_dofs]]
        if self.config.arm != "none":
            parts.append(self.ft_reading(d))
        if self.n_valves:
            parts.append(d.qpos[self._valve_qpos])
        parts.append(thrust)
        return jnp.concatenate(parts)

    def ft_reading(self, d: mjx.Data):
        """The force-torque sensor ``(6,)``: force [N] and torque [N m] in the ``ft`` site frame (MuJoCo's
        force/torque sensors: the wrench that the wrist exerts on the gripper subtree)."""
        m = self.mj_model
        f = m.sensor("ft_force")
        t = m.sensor("ft_torque")
        return jnp.concatenate([d.sensordata[f.adr[0]:f.adr[0] + 3], d.sensordata[t.adr[0]:t.adr[0] + 3]])

    def _reward(self, d: mjx.Data):
        if self.config.arm != "none" and self.config.panel:
            tip = d.site_xpos[self.mj_model.site("ee_tip").id]
            handle = d.geom_xpos[self.mj_model.geom(f"handle{self.target_valve + 1}").id]
            return -jnp.linalg.norm(tip - handle)
        return -jnp.linalg.norm(d.qpos[:3])

    def reset(self, key, params: WorldParams | None = None) -> State:
        """A world at the start: vehicle at the NED origin (plus ``reset_noise_m`` Gaussian noise from
        ``key``), at rest, arm folded, valves at 0, thrusters off. ``params`` default: :meth:`default_params`.
        Only the kinematics are evaluated (no forward dynamics: cheap to compile), so the force-torque
        part of the first observation is 0; every later observation reads the sensor after the step."""
        params = self.default_params() if params is None else params
        validation.check_shape("key", key, (2,), "a jax.random.PRNGKey")
        if validation.is_traced((key, params)):
            return self._reset(key, params)
        self._check_single(params)
        return self._reset_jit(key, params)

    def _reset(self, key, params: WorldParams) -> State:
        key, sub = jax.random.split(key)
        dtype = self.vehicle.mass_kg.dtype
        offset = self.reset_noise_m * jax.random.normal(sub, (3,), dtype)
        d = mjx.kinematics(self.model, self.initial_data(eta=jnp.concatenate([offset, jnp.zeros(3, dtype)])))
        thrust = jnp.zeros(5, dtype)
        return State(data=d, observation=self._observe(d, thrust), reward=self._reward(d),
                     done=jnp.asarray(False), params=params,
                     info={"thrust_n": thrust, "steps": jnp.asarray(0, jnp.int32), "key": key,
                           "qfrc_external": jnp.zeros(self.mj_model.nv, dtype)})

    def _check_single(self, params):
        self.validate_params(params)
        for name, shape in self._shapes.items():
            validation.check_shape(f"params.{name}", getattr(params, name), shape,
                                   "one world; vmap reset/step for a batch")

    def _check_state(self, state: State):
        validation.check_instance("state", state, State)
        if not validation.is_traced(state.data.qpos):
            validation.check_finite("state.data.qpos", state.data.qpos)
            validation.check_finite("state.data.qvel", state.data.qvel)
            validation.check_finite("state.info['thrust_n']", state.info["thrust_n"])
            validation.check_finite("state.info['qfrc_external']", state.info["qfrc_external"])
        validation.check_shape("state.info['qfrc_external']", state.info["qfrc_external"], (self.mj_model.nv,))

    def _check_action(self, action, leading=()):
        what = f"{self.action_size} = 5 thruster forces [N]" + (" + 4 arm joint targets [rad]" if self.n_arm else "")
        validation.check_shape("action", action, (*leading, self.action_size), what)
        validation.check_finite("action", action)

    # -- dynamics -------------------------------------------------------------------------------
    def step_constants(self, params: WorldParams) -> hydro.StepConstants:
        """What :meth:`physics_step` derives from ``params`` alone (:func:`vjax.sim.hydro.step_constants`):
        compute it once while the parameters stay the same (:meth:`step` does so once per control step,
        :meth:`rollout` once per episode), not in every MuJoCo step."""
        return hydro.step_constants(self.model, self.layout, self.vehicle, params, self.config.timestep)

    def physics_step(self, d: mjx.Data, thrust, params: WorldParams, action, qfrc_extra=None,
                     constants: hydro.StepConstants | None = None, sensors=True):
        """One MuJoCo step: hydrodynamic forward with the delivered thrust health * thrust, Euler, then
        the thrusters' exact lag (:func:`vjax.auv.thrusters.lag_step`), as vjax.auv's semi-implicit Euler.
        ``constants``: :meth:`step_constants` of ``params`` if already computed (the same numbers; saves
        rebuilding the model and the vehicle's parameters in every MuJoCo step). ``sensors``: evaluate the
        force-torque sensor (:func:`vjax.sim.hydro.forward`; the dynamics do not depend on it).
        Returns ``(data, thrust)``."""
        c = self.step_constants(params) if constants is None else constants
        if self.n_arm:
            d = d.replace(ctrl=action[5:])
        d = hydro.step(c.model, d, self.layout, c.vehicle, params, thrusters.delivered_thrust(thrust, params.health),
                       qfrc_extra, c, sensors)
        return d, thrust + c.lag_blend * (thrusters.saturate(c.vehicle, action[:5]) - thrust)

    def _step(self, state: State, action, constants: hydro.StepConstants | None = None) -> State:
        action = jnp.asarray(action, state.data.qpos.dtype)
        constants = self.step_constants(state.params) if constants is None else constants

        def body(carry, k):
            d, thrust = carry
            # The force-torque sensor is observed after the last substep only: the others skip it.
            sensors = True if k is None else k == self.substeps - 1
            return self.physics_step(d, thrust, state.params, action, state.info["qfrc_external"], constants,
                                     sensors), None

        if self.substeps == 1:
            d, thrust = body((state.data, state.info["thrust_n"]), None)[0]
        else:
            (d, thrust), _ = jax.lax.scan(body, (state.data, state.info["thrust_n"]), jnp.arange(self.substeps))
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)) & jnp.all(jnp.isfinite(thrust))
        inside = jnp.all(jnp.abs(d.qpos[:3]) < BOX_HALF_SIZE_M)
        keep = state.done | ~finite
        d = jax.tree.map(lambda new, old: jnp.where(keep, old, new), d, state.data)
        thrust = jnp.where(keep, state.info["thrust_n"], thrust)
        done = state.done | ~finite | ~inside
        info = dict(state.info, thrust_n=thrust, steps=state.info["steps"] + jnp.where(keep, 0, 1).astype(jnp.int32))
        return state.replace(data=d, observation=self._observe(d, thrust), reward=self._reward(d), done=done,
                             info=info)

    def step(self, state: State, action, constants: hydro.StepConstants | None = None) -> State:
        """Advance one control step (``substeps`` MuJoCo steps) with ``action (action_size,)`` held.

        ``constants``: :meth:`step_constants` of ``state.params``, to pass in when a caller steps many
        times with the same parameters (else computed here)."""
        self._check_state(state)
        self._check_action(action)
        if constants is not None or validation.is_traced((state, action)):
            return self._step(state, action, constants)
        return self._step_jit(state, action)

    def _rollout(self, state: State, actions):
        constants = self.step_constants(state.params)  # the parameters are fixed over an episode

        def body(s, a):
            s = self._step(s, a, constants)
            return s, (s.observation, s.reward, s.done, s.data.qpos)

        final, (obs, reward, done, qpos) = jax.lax.scan(body, state, actions)
        return final, {"observation": obs, "reward": reward, "done": done, "qpos": qpos}

    def rollout(self, state: State, actions):
        """An episode in one ``lax.scan``: ``actions (T, action_size)``. Returns ``(final_state, trajectory)``
        with ``trajectory`` a dict of ``observation (T, obs)``, ``reward (T,)``, ``done (T,)``, ``qpos (T, nq)``
        after each step."""
        self._check_state(state)
        self._check_action(actions, (None,))
        if validation.is_traced((state, actions)):
            return self._rollout(state, actions)
        return self._rollout_jit(state, actions)

    def mass_matrix_rigid(self) -> np.ndarray:
        """M_RB ``(6, 6)`` of the vjax.auv parameters (FRD, about CO)."""
        return np.asarray(rigid_body_mass_matrix(self.vehicle))


def _uncommitted(tree):
    """Concrete leaves as uncommitted device arrays. ``mjx.make_data`` commits some leaves to a device and
    not others; a jitted step called on such a mix compiles again for its own (uniform) outputs, a
    minute of compile time for the whole world on a CPU. Traced leaves are left as they are."""
    return jax.tree.map(lambda x: x if validation.is_traced(x) else jnp.asarray(np.asarray(x)), tree)


def make_params_batch(world: World, n: int, **overrides) -> WorldParams:
    """``n`` copies of the world's parameters stacked on a leading axis, with ``overrides`` (arrays with
    the leading axis ``n``, or one world's value to broadcast) replacing fields."""
    n = validation.check_int("n", n, 1)
    base = world.default_params()
    stacked = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), base)
    unknown = sorted(set(overrides) - set(world._shapes))
    if unknown:
        raise ValueError(f"unknown parameter name(s) {unknown}; expected some of {sorted(world._shapes)}")
    values = {}
    for name, value in overrides.items():
        shape = world._shapes[name]
        got = validation.shape_of(name, value)
        if got not in (shape, (n, *shape)):
            raise ValueError(f"{name}: expected shape {shape} or {(n, *shape)}, got shape {got}")
        values[name] = jnp.broadcast_to(jnp.asarray(value, base.added_mass.dtype), (n, *shape))
    params = stacked.replace(**values)
    world.validate_params(params)
    return params
