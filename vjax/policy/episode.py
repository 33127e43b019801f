"""The fault-recovery episode of Kormushev et al., "Robot Learning for Persistent Autonomy" §4.5
(eq. 8; Ahmadzadeh et al. 2014), written ONCE, component by component over lanes.

Every quantity of the episode (the pose, velocity and thruster lag state, the depth PID's integral, the
cost and the stop mask) is a list of arrays of one common shape, the *lanes*: a lane may be a scalar
(``()``, one vehicle) or ``(N,)`` (N vehicles). The same code then runs in three engines
(:mod:`vjax.policy.recovery_fleet`), which differ only in how they map it over lanes and in the physics
step they give it:

* ``matrix``: ``vmap`` over policies of one-lane (scalar) episodes, stepping with the matrix form
  (:func:`matrix_step`: :func:`vjax.auv.integrators.step`, Fossen's eq. 6 with 6 x 6 matrices, any
  integrator, parameters may be traced); it alone records trajectories;
* ``fleet``: the lanes are ``(P,)`` arrays in XLA, stepping with the component form
  :func:`vjax.auv.fleet.make_component_step` (concrete parameters compiled in; differentiable);
* ``fused``: the same lanes inside one Pallas kernel (:func:`vjax.auv.fused.elementwise_rollout`).

One step of the episode (:func:`make_episode`):

1. the controller: the original PID (:func:`vjax.auv.controller.pid_components`, the one
   implementation of the control law, which :func:`vjax.auv.controller.pid_controller` also runs) on all five
   thrusters; in a policy episode its horizontal commands are replaced: the ``controlled`` thrusters
   get the Fourier policy's setpoints (:func:`vjax.policy.fourier.policy_output_components`) as forces
   (:func:`vjax.auv.thrusters.setpoint_to_force`), the other horizontal ones nothing (the chapter:
   "the heave movement of the AUV is always controlled by its original controller");
2. the health of the step: all ones before the task's failure step, the given health from it on;
3. the physics step;
4. eq. 8 with its stop rule (:func:`cost_update`):

    J(theta) = sum_{t < T} ||p_t - p_d|| dt  +  w ||v_T - v_d||,   T = 60 s,

   where reaching within ``stop_radius_m`` of p_d ends the episode: from then on nothing accumulates,
   the state freezes (a mask, no Python control flow) and v_T is the NED velocity at that moment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vjax.auv import controller as original, fossen, integrators, thrusters
from vjax.auv.fleet import body_to_ned_components
from vjax.auv.params import VehicleParams
from vjax.policy.fourier import FourierPolicy, policy_output_components
from vjax.policy.task import HORIZONTAL_THRUSTERS, RecoveryTask
from vjax.validation import is_traced

Lanes = list  # a list of arrays of one common shape (one per component)
Step = Callable[[Lanes, Lanes, Lanes, Lanes, Lanes], tuple[Lanes, Lanes, Lanes]]
OUTPUTS = ("cost", "final_distance", "reached", "end_time", "finite")
# the carry's leaves (jax.tree.leaves order: state 0-16, integral 17-20, cost 21, done 22, end_vx 23,
# end_vy 24, end_time 25) whose values reach no other leaf and no derivative of a step: the running
# cost and the values latched at the stop (a hand-written adjoint need not store them per step)
PASSIVE_LEAVES = (21, 23, 24, 25)


class EpisodeParts(NamedTuple):
    """The episode of :func:`make_episode` in pieces (``episode.parts``): ``initial_carry(target)``,
    ``advance(k, carry, theta, health, target) -> (carry, trace_row)`` (step ``k``, an int32 scalar) and
    ``finish(carry, target) -> outputs``; the carry is ``(state 17 lanes, integral 4, cost, done (bool),
    end_vx, end_vy, end_time)``."""

    initial_carry: Callable
    advance: Callable
    finish: Callable


class ThrusterRange(NamedTuple):
    """One thruster's force range [N] (floats or traced scalars), for :func:`thrusters.setpoint_to_force`."""

    thrust_max_n: float | jax.Array
    thrust_min_n: float | jax.Array


class LaneConstants(NamedTuple):
    """What the controller needs from the vehicle: the PID's allocation ``(5, 4)`` (NumPy for concrete
    parameters, so that its zero entries are skipped, else a traced array) and each thruster's range."""

    allocation: np.ndarray | jax.Array
    ranges: tuple[ThrusterRange, ...]


def lane_constants(params: VehicleParams) -> LaneConstants:
    """The controller's constants from ``params``: Python numbers when ``params`` is concrete (they are
    compiled in, a Pallas kernel can close over them), traced scalars otherwise (matrix engine only)."""
    if is_traced(params):
        allocation = original.allocation_matrix(params)
        ranges = tuple(ThrusterRange(params.thrust_max_n[i], params.thrust_min_n[i]) for i in range(5))
        return LaneConstants(allocation, ranges)
    # original.allocation_matrix in NumPy: a constant even under a vmap or jit trace
    allocation = np.linalg.pinv(np.asarray(params.configuration, float)[list(original.CONTROLLED_DOFS)])
    high, low = np.asarray(params.thrust_max_n, float), np.asarray(params.thrust_min_n, float)
    return LaneConstants(allocation, tuple(ThrusterRange(float(high[i]), float(low[i])) for i in range(5)))


def ned_velocity(eta: Lanes, nu: Lanes) -> Lanes:
    """The (north, east) velocity [m/s]: the first two rows of R(eta) nu[:3]."""
    trig = [f(angle) for angle in eta[3:6] for f in (jnp.sin, jnp.cos)]
    return body_to_ned_components(trig, nu[:3])[:2]


def distance(position: Lanes, target: Lanes):
    """||p - p_d|| [m] over lanes."""
    return jnp.sqrt((position[0] - target[0]) ** 2 + (position[1] - target[1]) ** 2)


def matrix_step(params: VehicleParams, task: RecoveryTask) -> Step:
    """The matrix-form physics (:func:`vjax.auv.integrators.step`: the task's integrator) as a lane step
    over *scalar* lanes: the components are stacked into one vehicle's ``(6,)``/``(5,)`` vectors."""
    config = task.simulation_config()
    inverse = fossen.mass_inverse(params)

    def step(eta, nu, thrust, command, health):
        state = integrators.VehicleState(eta=jnp.stack(eta), nu=jnp.stack(nu), thrust=jnp.stack(thrust))
        dtype = state.eta.dtype
        new = integrators.step(params, state, jnp.stack(command).astype(dtype), jnp.stack(health).astype(dtype),
                               config, None, inverse)
        return ([x.astype(dtype) for x in new.eta], [x.astype(dtype) for x in new.nu],
                [x.astype(dtype) for x in new.thrust])

    return step


def make_episode(step: Step, constants: LaneConstants, task: RecoveryTask, policy: FourierPolicy | None = None,
                 controlled: Sequence[int] = (), gains: original.PIDGains = original.PIDGains(),
                 terminate: bool = True, unroll: int = 1):
    """Return ``episode(theta, health, target, record=False) -> (outputs, trace)`` over lanes.

    Args:
      step: the physics, ``step(eta, nu, thrust, command, health) -> (eta, nu, thrust)`` over lanes
        (:func:`matrix_step` or :func:`vjax.auv.fleet.make_component_step`).
      constants: :func:`lane_constants` of the vehicle.
      policy: a Fourier policy on the ``controlled`` horizontal thrusters, the PID holding
        ``(0, 0, depth, 0)`` on the heave thrusters; or None: the original controller alone, asked to
        go to the target ``(x_d, y_d, depth, 0)``.
      terminate: apply the stop rule (off for the original controller: it holds position).
    The episode takes ``theta`` (``policy.num_parameters`` lanes; ``[]`` without a policy),
    ``health`` (5 lanes or floats, the failure's health: it applies from ``task.failure_step`` on, health
    1 before) and ``target`` (2 lanes, p_d [m]). ``outputs``: the lanes ``cost``, ``final_distance``,
    ``reached`` (bool), ``end_time`` [s], ``finite`` (bool), in the order of :data:`OUTPUTS`;
    ``trace`` with ``record`` (``lax.scan`` outputs, one per step): ``(positions (T, 2), velocities
    (T, 2), commands (T, 5))`` over scalar lanes, else None. The loop is a ``fori_loop`` without
    ``record`` (the form a Pallas kernel runs)."""
    controlled = tuple(controlled)
    pid = original.pid_components(gains, constants.allocation, task.dt)
    dt, radius, failure_step = float(task.dt), float(task.stop_radius_m), task.failure_step
    depth = float(task.depth_m)

    def controller(integral, eta, nu, theta, target, time):
        if policy is None:
            return pid(integral, eta, nu, [target[0], target[1], depth, 0.0])
        integral, command = pid(integral, eta, nu, [0.0, 0.0, depth, 0.0])
        zero = 0.0 * eta[0]
        for i in HORIZONTAL_THRUSTERS:
            command[i] = zero
        setpoints = policy_output_components(policy, theta, [eta[0], eta[1], eta[5], nu[0], nu[1]], time)
        for i, s in zip(controlled, setpoints):
            command[i] = thrusters.setpoint_to_force(constants.ranges[i], s)
        return integral, command

    def initial_carry(target: Lanes):
        zero = jnp.zeros_like(target[0])
        return ([zero] * 17, [zero] * 4, zero, jnp.zeros_like(zero, bool), zero, zero, zero + task.horizon_s)

    def advance(k, carry, theta: Lanes, health: Lanes, target: Lanes):
        dtype = carry[2].dtype
        state, integral, cost, done, end_vx, end_vy, end_time = carry
        eta, nu, thrust = state[:6], state[6:12], state[12:]
        integral, command = controller(integral, eta, nu, theta, target, k.astype(dtype) * dt)
        if failure_step == 0:
            current_health = list(health)
        else:  # healthy before the failure
            current_health = [jnp.where(k >= failure_step, h, 1.0) for h in health]
        e, v, f = step(eta, nu, thrust, command, current_health)
        new = e + v + f
        if terminate:
            new = [jnp.where(done, old, upd) for old, upd in zip(state, new)]
        gap = distance(new[:2], target)
        cost = cost + jnp.where(done, 0.0, dt * gap)
        arrived = (~done) & (gap < radius) if terminate else jnp.zeros_like(done)
        vx, vy = ned_velocity(new[:6], new[6:12])
        end_vx, end_vy = jnp.where(arrived, vx, end_vx), jnp.where(arrived, vy, end_vy)
        end_time = jnp.where(arrived, (k + 1).astype(dtype) * dt, end_time)
        carry = (new, integral, cost, done | arrived, end_vx, end_vy, end_time)
        return carry, (new[:2], [vx, vy], command)

    def finish(carry, target: Lanes):
        state, _, cost, done, end_vx, end_vy, end_time = carry
        vx, vy = ned_velocity(state[:6], state[6:12])
        end_vx, end_vy = jnp.where(done, end_vx, vx), jnp.where(done, end_vy, vy)
        cost = cost + task.velocity_weight * distance([end_vx, end_vy], list(task.target_velocity))
        finite = jnp.abs(cost) < jnp.inf
        for x in state[:6]:
            finite = finite & (jnp.abs(x) < jnp.inf)
        return [jnp.where(finite, cost, jnp.inf), distance(state[:2], target), done, end_time, finite]

    def episode(theta: Lanes, health: Lanes, target: Lanes, record: bool = False):
        carry = initial_carry(target)

        def one(k, c):
            return advance(k, c, theta, health, target)

        if record:
            carry, trace = jax.lax.scan(lambda c, k: one(k, c), carry, jnp.arange(task.num_steps))
            trace = tuple(jnp.stack(jnp.broadcast_arrays(*values), axis=-1) for values in trace)
        else:
            carry = jax.lax.fori_loop(0, task.num_steps, lambda k, c: one(k, c)[0], carry, unroll=unroll)
            trace = None
        return finish(carry, target), trace

    # the pieces, for a hand-written adjoint (vjax.auv.fused_adjoint): the carry is
    # (state 17 lanes, integral 4, cost, done (bool), end_vx, end_vy, end_time)
    episode.parts = EpisodeParts(initial_carry, advance, finish)
    return episode
