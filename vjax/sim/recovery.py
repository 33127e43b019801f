"""The chapter's fault-recovery episode stepped in the MJX I-AUV world (Kormushev et al., "Robot
Learning for Persistent Autonomy" §4.5, eq. 8; Ahmadzadeh et al. 2014).

The right surge thruster is broken and the Girona 500, its ECA arm folded and locked
(:class:`vjax.sim.mjcf.WorldConfig` ``arm="locked"``, no panel), must reach p_d = (3, 0) m. The task,
the policy and the cost are those of the pure-JAX engines, and so is the code: the episode is
:func:`vjax.policy.episode.make_episode` (the depth PID :func:`vjax.auv.controller.pid_components`,
the Fourier policy :func:`vjax.policy.fourier.policy_output_components` with
:func:`vjax.auv.thrusters.setpoint_to_force`, the health switch at ``task.failure_time_s``, eq. 8

    J(theta) = sum_{t < T} ||p_t - p_d|| dt  +  w ||v_T - v_d||,   T = 60 s,

and its 0.2 m stop rule); only the physics step differs. :func:`mjx_lane_step` is that step: the
episode's lanes (eta, nu, thrust lag state) become the free joint's ``qpos``/``qvel``
(:mod:`vjax.sim.frames`, the one place NED meets MuJoCo), ``world.substeps`` MJX steps
(:meth:`vjax.sim.env.World.physics_step`: added mass in the mass matrix, Fossen damping and
restoring, the thrusters' lag and health, a current if the world has one) advance them with the
command held, and they go back to lanes. With the arm locked and no panel the vehicle's ``qpos (7,)``,
``qvel (6,)`` and the thrust lag are the whole state of the world (no contacts, no actuators, so no
solver warm start), so nothing is lost between steps; the integrated yaw is kept continuous (as
vjax.auv integrates it) by unwrapping MuJoCo's quaternion yaw against the previous one.

Physics: with the default :func:`recovery_params` (the vjax.auv hydrodynamics, still water, no arm
link drag: vjax.auv has none) the MJX vehicle is the vjax.auv vehicle, and the two differ only in how
they integrate the kinematics at the step (MuJoCo: world-frame linear velocity and the quaternion
exponential; vjax.auv: eta' = J(eta) nu with Euler angles), a first-order difference in dt
(tests/test_sim_recovery.py). ``world.default_params()`` adds the arm links' drag; a current or other
hydrodynamics are :class:`vjax.sim.hydro.WorldParams` leaves.

Public functions: :func:`recovery_world`, :func:`recovery_params`, :func:`mjx_recovery_episode` (one
episode; ``jax.vmap`` it over policies: one generation = one vmapped batch of MJX episodes),
:func:`mjx_recovery_episodes` (that vmap), :func:`mjx_recovery_objective` (mirrors
:func:`vjax.policy.fault_recovery.recovery_objective`: ``objective(thetas (P, D)) -> (P,)`` costs for
the optimisers of :mod:`vjax.optim`), :func:`mjx_recovery_rollout` and :func:`lane_rollout` (the
episode with its NED pose after every step, for 3-D trajectories). Every entry point validates its
inputs before tracing (``ValueError`` naming the argument).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from vjax import validation
from vjax.auv.params import VehicleParams
from vjax.policy import episode as lane
from vjax.policy.fault_recovery import working_thrusters
from vjax.policy.fourier import FourierPolicy
from vjax.policy.task import EpisodeResult, RecoveryTask, check_controlled, check_target, check_task
from vjax.sim import frames, mjcf
from vjax.sim.env import World
from vjax.sim.hydro import WorldParams

__all__ = ["lane_rollout", "mjx_lane_step", "mjx_recovery_episode", "mjx_recovery_episodes",
           "mjx_recovery_objective", "mjx_recovery_rollout", "recovery_params", "recovery_world"]


def recovery_world(task: RecoveryTask | None = None, substeps: int = 1, vehicle: VehicleParams | None = None,
                   arm: str = "locked") -> World:
    """The cheapest world that has the vehicle of the task: the Girona 500 with its arm folded and
    locked (``arm="locked"``; ``"none"`` leaves the arm's bodies out, the same physics with zero arm
    drag), no panel, MuJoCo time step ``task.dt / substeps`` [s] and ``substeps`` MJX steps per
    episode step (the command held over them)."""
    task = RecoveryTask() if task is None else check_task(task)
    substeps = validation.check_int("substeps", substeps, 1)
    if arm not in ("locked", "none"):
        raise ValueError(f"arm: expected 'locked' (folded, the task's vehicle) or 'none' (no arm bodies), got {arm!r}")
    config = mjcf.WorldConfig(arm=arm, panel=False, timestep=task.dt / substeps)
    return World(vehicle, config, substeps=substeps)


def recovery_params(world: World, health=None, **overrides) -> WorldParams:
    """The world's parameters for the task: ``health (5,)`` (default: the right surge thruster broken,
    ``[1, 0, 1, 1, 1]``) and no arm link drag (the vjax.auv vehicle has none, so MJX and the pure-JAX
    engines simulate the same vehicle); ``overrides`` replace other fields by name
    (:meth:`vjax.sim.env.World.default_params`)."""
    _check_world(world)
    health = np.array([1.0, 0.0, 1.0, 1.0, 1.0]) if health is None else health
    overrides.setdefault("arm_drag", np.zeros(world.layout.arm_bodies.size))
    return world.default_params(health=health, **overrides)


def _check_world(world) -> World:
    validation.check_instance("world", world, World)
    m = world.mj_model
    if world.config.panel or m.nq != 7 or m.nv != 6:
        raise ValueError(f"world: expected a world whose only joint is the vehicle's free joint (arm 'locked' or "
                         f"'none', no panel: nq = 7, nv = 6; vjax.sim.recovery.recovery_world), got arm "
                         f"{world.config.arm!r}, panel {world.config.panel}, nq = {m.nq}, nv = {m.nv}")
    return world


def _check_world_task(world, task) -> None:
    _check_world(world)
    check_task(task)
    if not math.isclose(world.dt, task.dt, rel_tol=1e-9):
        raise ValueError(f"world: its step timestep x substeps = {world.dt:g} s must equal task.dt = {task.dt:g} s "
                         f"(build it with recovery_world(task, substeps))")
    if task.integrator != "semi_implicit_euler":
        raise ValueError(f"task.integrator: MJX integrates with MuJoCo's Euler (semi-implicit in velocity), expected "
                         f"'semi_implicit_euler', got {task.integrator!r}")


def _check_policy(policy) -> FourierPolicy:
    validation.check_instance("policy", policy, FourierPolicy)
    return policy


def _controlled(controlled, policy: FourierPolicy, health) -> tuple[int, ...]:
    if controlled is None:
        concrete = validation.concrete(health)
        if concrete is None:
            raise ValueError("controlled: required when world_params.health is traced (the working thrusters "
                             "cannot be read from it)")
        concrete = np.asarray(concrete).reshape(-1, 5)
        rows = {working_thrusters(h) for h in concrete}
        if len(rows) != 1:
            raise ValueError(f"controlled: the worlds' health vectors have different working thrusters {sorted(rows)}; "
                             "pass controlled")
        controlled = rows.pop()
    return check_controlled(controlled, policy.num_outputs)


def _check_params(world: World, world_params, batch: int | None) -> None:
    world.validate_params(world_params)
    lead = validation.shape_of("world_params.health", world_params.health)[:-1]
    allowed = [()] + ([(batch,)] if batch is not None else [])
    if lead not in allowed:
        raise ValueError("world_params: expected one world's parameters" + (f" or a batch of {batch}" if batch else "")
                         + f", got leading shape {lead}")


def mjx_lane_step(world: World, world_params: WorldParams) -> lane.Step:
    """The MJX physics as the lane step of :func:`vjax.policy.episode.make_episode` over *scalar* lanes:
    ``step(eta 6, nu 6, thrust 5, command 5, health 5) -> (eta, nu, thrust)`` [NED m, rad; FRD m/s, rad/s;
    N]. ``health`` (the episode's, healthy before the failure) replaces ``world_params.health``; the
    other parameters (a current, the hydrodynamics) are ``world_params``'."""
    template = world.initial_data()
    substeps = world.substeps

    def step(eta, nu, thrust, command, health):
        dtype = template.qpos.dtype
        qpos = frames.eta_to_qpos(jnp.stack(eta).astype(dtype))
        qvel = frames.nu_to_qvel(qpos, jnp.stack(nu).astype(dtype))
        d = template.replace(qpos=qpos, qvel=qvel)
        params = world_params.replace(health=jnp.stack(health).astype(dtype))
        action = jnp.stack(command).astype(dtype)

        def body(carry, _):
            return world.physics_step(*carry, params, action), None

        (d, force), _ = jax.lax.scan(body, (d, jnp.stack(thrust).astype(dtype)), None, length=substeps)
        new_eta = frames.qpos_to_eta(d.qpos)
        psi = eta[5] + jnp.remainder(new_eta[5] - eta[5] + np.pi, 2 * np.pi) - np.pi  # the integrated yaw
        new_eta = new_eta.at[5].set(psi)
        new_nu = frames.qvel_to_nu(d.qpos, d.qvel)
        return list(new_eta), list(new_nu), list(force)

    return step


def _episode(world, task, policy, controlled, world_params):
    return lane.make_episode(mjx_lane_step(world, world_params), lane.lane_constants(world.vehicle), task, policy,
                             controlled)


def _lanes(world, theta, target_xy, task):
    dtype = world.vehicle.mass_kg.dtype
    target = jnp.asarray(task.target_xy if target_xy is None else target_xy, dtype)
    return list(jnp.asarray(theta, dtype)), list(target)


def _health_lanes(world_params, dtype):
    return list(jnp.asarray(world_params.health, dtype))


def _check_theta(theta, policy: FourierPolicy, batch: bool = False) -> None:
    name = "thetas" if batch else "theta"
    validation.check_shape(name, theta, (None, policy.num_parameters) if batch else (policy.num_parameters,),
                           f"the {policy.kind} policy's {policy.num_parameters} parameters"
                           + (", one row per policy" if batch else ""))
    validation.check_finite(name, theta)


def _check_episode_args(world, task, policy, theta, world_params, controlled, target_xy):
    _check_world_task(world, task)
    _check_policy(policy)
    _check_theta(theta, policy)
    _check_params(world, world_params, None)
    check_target(target_xy)
    return _controlled(controlled, policy, world_params.health)


def mjx_recovery_episode(world: World, task: RecoveryTask, policy: FourierPolicy, theta, world_params: WorldParams,
                         controlled=None, target_xy=None, record: bool = False) -> EpisodeResult:
    """One fault-recovery episode of the policy ``theta (num_parameters,)`` in the MJX world.

    Args:
      world: :func:`recovery_world` (its step ``world.dt`` must equal ``task.dt``).
      task: :class:`vjax.policy.task.RecoveryTask` (semi-implicit Euler).
      policy: the Fourier policy's structure; ``theta`` its parameters (may be traced: ``jax.vmap`` over
        policies).
      world_params: one world's :class:`vjax.sim.hydro.WorldParams` (:func:`recovery_params`); its
        ``health (5,)`` is the failure's, applied from ``task.failure_time_s`` on (health 1 before).
      controlled: the horizontal thrusters the policy drives (default: those with health > 0, read from
        a concrete ``world_params.health``).
      target_xy: ``(2,)`` [m] overrides the task's target.
      record: also return the trajectory (``positions (T, 2)``, ``velocities (T, 2)``, ``commands (T, 5)``).
    Returns an :class:`vjax.policy.task.EpisodeResult` of scalars, as the pure-JAX
    :func:`vjax.policy.fault_recovery.policy_episode`."""
    controlled = _check_episode_args(world, task, policy, theta, world_params, controlled, target_xy)
    episode = _episode(world, task, policy, controlled, world_params)
    theta_l, target_l = _lanes(world, theta, target_xy, task)
    outputs, trace = episode(theta_l, _health_lanes(world_params, theta_l[0].dtype), target_l, record)
    return EpisodeResult.from_outputs(outputs, trace)


def lane_rollout(episode, num_steps: int, theta: list, health: list, target: list):
    """Run a :func:`vjax.policy.episode.make_episode` episode through its parts (``episode.parts``),
    recording the NED pose after every step (scalar lanes; any lane step: MJX's or
    :func:`vjax.policy.episode.matrix_step`). Returns ``(result, eta (T, 6))``: the
    :class:`vjax.policy.task.EpisodeResult` with the trajectory, as ``episode(..., record=True)`` gives it,
    and the pose [m, rad] after each step."""
    parts = episode.parts

    def body(carry, k):
        carry, row = parts.advance(k, carry, theta, health, target)
        return carry, (row, jnp.stack(carry[0][:6]))

    carry, (trace, eta) = jax.lax.scan(body, parts.initial_carry(target), jnp.arange(num_steps))
    trace = tuple(jnp.stack(jnp.broadcast_arrays(*values), axis=-1) for values in trace)
    return EpisodeResult.from_outputs(parts.finish(carry, target), trace), eta


def mjx_recovery_rollout(world: World, task: RecoveryTask, policy: FourierPolicy, theta, world_params: WorldParams,
                         controlled=None, target_xy=None) -> tuple[EpisodeResult, jax.Array]:
    """:func:`mjx_recovery_episode` with ``record=True`` and the NED pose ``eta (T, 6)`` [m, rad] after every
    step (for 3-D trajectories: x north, y east, z down)."""
    controlled = _check_episode_args(world, task, policy, theta, world_params, controlled, target_xy)
    episode = _episode(world, task, policy, controlled, world_params)
    theta_l, target_l = _lanes(world, theta, target_xy, task)
    return lane_rollout(episode, task.num_steps, theta_l, _health_lanes(world_params, theta_l[0].dtype), target_l)


def _check_batch(world, task, policy, thetas, world_params, controlled, target_xy):
    _check_world_task(world, task)
    _check_policy(policy)
    _check_theta(thetas, policy, batch=True)
    size = validation.shape_of("thetas", thetas)[0]
    _check_params(world, world_params, size)
    check_target(target_xy, size)
    return _controlled(controlled, policy, world_params.health), size


def _vmapped(world, task, policy, controlled, batched_params: bool, batched_target: bool):
    """``run(thetas (P, D), world_params, target) -> outputs`` (P,) each: the episode vmapped over policies
    (and over worlds / targets where they are batched)."""
    dtype = world.vehicle.mass_kg.dtype

    def one(theta, params, target):
        episode = _episode(world, task, policy, controlled, params)
        theta_l, target_l = _lanes(world, theta, target, task)
        return tuple(episode(theta_l, _health_lanes(params, dtype), target_l)[0])

    return jax.vmap(one, in_axes=(0, 0 if batched_params else None, 0 if batched_target else None))


def mjx_recovery_episodes(world: World, task: RecoveryTask, policy: FourierPolicy, thetas, world_params: WorldParams,
                          controlled=None, target_xy=None) -> EpisodeResult:
    """P episodes, ``thetas (P, D)``, in one ``jax.vmap`` of :func:`mjx_recovery_episode` (P parallel MJX
    worlds); ``world_params`` one world's (shared) or a batch of P (one world each: domain randomisation);
    ``target_xy (2,)`` or ``(P, 2)``. Returns an :class:`EpisodeResult` of ``(P,)`` arrays."""
    controlled, size = _check_batch(world, task, policy, thetas, world_params, controlled, target_xy)
    batched_params = validation.shape_of("world_params.health", world_params.health) == (size, 5)
    batched_target = target_xy is not None and validation.shape_of("target_xy", target_xy) == (size, 2)
    run = _vmapped(world, task, policy, controlled, batched_params, batched_target)
    dtype = world.vehicle.mass_kg.dtype
    target = jnp.asarray(task.target_xy if target_xy is None else target_xy, dtype)
    out = run(jnp.asarray(thetas, dtype), world_params, target)
    return EpisodeResult(cost=out[0], final_distance=out[1], reached=out[2].astype(bool), end_time=out[3],
                         finite=out[4].astype(bool))


def mjx_recovery_objective(world: World, task: RecoveryTask, policy: FourierPolicy, world_params: WorldParams,
                           controlled=None, target_xy=None):
    """``objective(thetas (P, D)) -> (P,)`` eq. 8 costs of P MJX episodes (one vmapped batch), for the
    shared optimiser interface (:mod:`vjax.optim`), as :func:`vjax.policy.fault_recovery.recovery_objective`
    is for the pure-JAX engines. ``world_params``: one world's (the failure's health inside); ``target_xy``
    ``(2,)`` overrides the task's target. The costs have ``thetas``' dtype (the optimisers require it)."""
    _check_world_task(world, task)
    _check_policy(policy)
    _check_params(world, world_params, None)
    check_target(target_xy)
    controlled = _controlled(controlled, policy, world_params.health)
    dtype = world.vehicle.mass_kg.dtype
    target = jnp.asarray(task.target_xy if target_xy is None else target_xy, dtype)
    # one jitted function per objective: every call of one shape (an optimiser's population, its single
    # trials) reuses its trace, however many optimisers call it
    run = jax.jit(_vmapped(world, task, policy, controlled, False, False))

    def objective(thetas):
        _check_theta(thetas, policy, batch=True)
        return run(jnp.asarray(thetas, dtype), world_params, target)[0].astype(jnp.asarray(thetas).dtype)

    return objective
