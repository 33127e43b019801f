"""Fault-recovery policy search for the Girona 500 (Kormushev et al., "Robot Learning for Persistent
Autonomy" §4; Ahmadzadeh et al. 2014): model-based direct policy search for a thruster failure.

The on-board model (:mod:`vjax.auv`) is adapted to the failure through the health vector; the heave
thrusters stay under the original controller (depth hold, as in the chapter: "the heave movement of
the AUV is always controlled by its original controller"), the working horizontal thrusters (surge
port, surge starboard, sway) are driven by a Fourier policy (:mod:`vjax.policy.fourier`) and a broken
one receives no command. The cost is eq. 8,

    J(theta) = sum_{t < T} ||p_t - p_d|| dt  +  w ||v_T - v_d||,   T = 60 s,

(the sum is weighted by dt so it does not depend on the step), where reaching within
``stop_radius_m`` = 0.2 m of p_d ends the episode: from then on nothing accumulates, the state freezes
(a mask inside the scan, no Python control flow) and the velocity term is taken at that moment.
``final_distance`` is the distance when the episode ends; success means it is below 0.2 m.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.auv import controller as original, fossen, integrators, thrusters
from vjax.auv.params import VehicleParams, validate_health
from vjax.numerics import matmul
from vjax.policy.fourier import FourierPolicy, horizontal_observation, policy_output

HORIZONTAL_THRUSTERS = (0, 1, 4)  # surge port, surge starboard, sway


@dataclasses.dataclass(frozen=True)
class RecoveryTask:
    """Static description of the recovery episode (SI units)."""

    target_xy: tuple[float, float] = (3.0, 0.0)
    target_velocity: tuple[float, float] = (0.0, 0.0)
    velocity_weight: float = 5.0
    horizon_s: float = 60.0
    dt: float = 0.1
    stop_radius_m: float = 0.2
    depth_m: float = 0.0
    integrator: str = "semi_implicit_euler"

    def __post_init__(self):
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite number of seconds, got {self.dt}")
        if not self.horizon_s >= self.dt:
            raise ValueError(f"horizon_s must be >= dt, got {self.horizon_s}")
        if self.stop_radius_m < 0 or self.velocity_weight < 0:
            raise ValueError("stop_radius_m and velocity_weight must be >= 0")

    @property
    def num_steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    def simulation_config(self) -> integrators.SimulationConfig:
        return integrators.SimulationConfig(dt=self.dt, num_steps=self.num_steps, integrator=self.integrator)


@struct.dataclass
class EpisodeResult:
    """``cost ()``, ``final_distance ()`` [m], ``reached ()``, ``end_time ()`` [s], ``finite ()`` (no
    NaN), and optionally the trajectory ``positions (T, 2)``, ``velocities (T, 2)``, ``commands (T, 5)``."""

    cost: jax.Array
    final_distance: jax.Array
    reached: jax.Array
    end_time: jax.Array
    finite: jax.Array
    positions: jax.Array | None = None
    velocities: jax.Array | None = None
    commands: jax.Array | None = None


def working_thrusters(health) -> tuple[int, ...]:
    """The horizontal thrusters with health > 0 (the policy's outputs), from a concrete health vector."""
    h = validate_health(health)
    return tuple(int(i) for i in HORIZONTAL_THRUSTERS if h[i] > 0)


def policy_controller(params: VehicleParams, policy: FourierPolicy, theta, controlled: tuple[int, ...],
                      task: RecoveryTask):
    """The recovery controller: original PID on depth (heave thrusters), the policy on ``controlled``."""
    if len(controlled) != policy.num_outputs:
        raise ValueError(f"the policy has {policy.num_outputs} outputs but {len(controlled)} thrusters are controlled")
    pid, memory = original.pid_controller(params, jnp.array([0.0, 0.0, task.depth_m, 0.0], theta.dtype), dt=task.dt)
    index = jnp.asarray(controlled)
    horizontal = jnp.asarray(HORIZONTAL_THRUSTERS)

    def controller(memory, vehicle, time):
        memory, command = pid(memory, vehicle, time)
        command = command.at[horizontal].set(0.0)
        setpoints = policy_output(policy, theta, horizontal_observation(vehicle.eta, vehicle.nu), time)
        forces = thrusters.setpoint_to_force(params, jnp.zeros(5, theta.dtype).at[index].set(setpoints))
        return memory, command.at[index].set(forces[index])

    return controller, memory


def run_episode(params: VehicleParams, health, controller, memory, task: RecoveryTask, record: bool = False,
                start: integrators.VehicleState | None = None, terminate: bool = True,
                target_xy=None) -> EpisodeResult:
    """Simulate ``task.horizon_s`` seconds with ``controller`` and evaluate eq. 8 inside the scan.

    ``target_xy`` (traced, ``(2,)``) overrides the task's target, so targets can be vmapped."""
    dtype = params.mass_kg.dtype
    config = task.simulation_config()
    target = jnp.asarray(task.target_xy if target_xy is None else target_xy, dtype)
    target_velocity = jnp.asarray(task.target_velocity, dtype)
    inverse = fossen.mass_inverse(params)
    vehicle = integrators.initial_state(dtype=dtype) if start is None else start

    def ned_velocity(state):
        r = fossen.rotation_matrix(state.eta[3], state.eta[4], state.eta[5])
        return matmul(r, state.nu[:3])[:2]

    def body(carry, k):
        vehicle, memory, cost, done, end_velocity, end_time = carry
        memory, command = controller(memory, vehicle, k.astype(dtype) * task.dt)
        new = integrators.step(params, vehicle, command, health, config, None, inverse)
        if terminate:
            new = jax.tree.map(lambda old, upd: jnp.where(done, old, upd), vehicle, new)
        distance = jnp.linalg.norm(new.eta[:2] - target)
        cost = cost + jnp.where(done, 0.0, task.dt * distance)
        arrived = (~done) & (distance < task.stop_radius_m) if terminate else jnp.zeros((), bool)
        end_velocity = jnp.where(arrived, ned_velocity(new), end_velocity)
        end_time = jnp.where(arrived, (k + 1).astype(dtype) * task.dt, end_time)
        done = done | arrived
        out = (new.eta[:2], ned_velocity(new), command) if record else None
        return (new, memory, cost, done, end_velocity, end_time), out

    carry = (vehicle, memory, jnp.zeros((), dtype), jnp.zeros((), bool), jnp.zeros(2, dtype),
             jnp.asarray(task.horizon_s, dtype))
    (final, _, cost, done, end_velocity, end_time), trace = jax.lax.scan(body, carry, jnp.arange(config.num_steps))
    end_velocity = jnp.where(done, end_velocity, ned_velocity(final))
    cost = cost + task.velocity_weight * jnp.linalg.norm(end_velocity - target_velocity)
    final_distance = jnp.linalg.norm(final.eta[:2] - target)
    finite = jnp.all(jnp.isfinite(final.eta)) & jnp.isfinite(cost)
    result = EpisodeResult(cost=jnp.where(finite, cost, jnp.inf), final_distance=final_distance, reached=done,
                           end_time=end_time, finite=finite)
    if record:
        result = result.replace(positions=trace[0], velocities=trace[1], commands=trace[2])
    return result


def policy_episode(params, health, policy: FourierPolicy, theta, controlled, task: RecoveryTask, record=False,
                   target_xy=None):
    """One episode of the policy ``theta`` on the damaged vehicle."""
    controller, memory = policy_controller(params, policy, theta, controlled, task)
    return run_episode(params, health, controller, memory, task, record, target_xy=target_xy)


def recovery_objective(params: VehicleParams, health, policy: FourierPolicy, controlled, task: RecoveryTask,
                       target_xy=None, engine: str = "matrix"):
    """``objective(thetas (P, D)) -> (P,)`` eq. 8 costs, for the shared optimiser interface.

    ``engine``: ``"matrix"`` (``vmap`` of :func:`policy_episode`), or ``"fleet"`` / ``"fused"`` (the
    component form of :mod:`vjax.policy.recovery_fleet`: same costs to rounding, much faster; ``"fused"``
    is one Pallas kernel per evaluation, not differentiable; both need a concrete ``params``)."""
    if engine != "matrix":
        from vjax.policy.recovery_fleet import fleet_episodes  # it builds on this module

        return lambda thetas: fleet_episodes(params, health, policy, thetas, controlled, task, target_xy,
                                             engine).cost

    def single(theta):
        return policy_episode(params, health, policy, theta, controlled, task, target_xy=target_xy).cost

    return lambda thetas: jax.vmap(single)(thetas)


def original_controller_episode(params, health, task: RecoveryTask, record: bool = True) -> EpisodeResult:
    """The unaware original controller asked to go to the target (no termination: it holds position)."""
    target = jnp.array([task.target_xy[0], task.target_xy[1], task.depth_m, 0.0], params.mass_kg.dtype)
    controller, memory = original.pid_controller(params, target, dt=task.dt)
    return run_episode(params, health, controller, memory, task, record, terminate=False)
