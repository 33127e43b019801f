"""The fault-recovery episode (eq. 8 of Kormushev et al., "Robot Learning for Persistent Autonomy" §4)
for many policies at once, in component (structure-of-arrays) form.

:func:`vjax.policy.fault_recovery.policy_episode` is the reference: one vehicle, matrix form, ``vmap``
over policies. Here every quantity of the episode (vehicle state, the depth PID's integral, the cost
and the termination mask) is one array over the P lanes, and the step is
:func:`vjax.auv.fleet.make_component_step`, so that

* ``engine="fleet"``: XLA runs the episode as a ``fori_loop`` of fused elementwise kernels
  (differentiable: gradient descent through the dynamics can use it);
* ``engine="fused"``: one Pallas kernel runs the *whole* episode in registers
  (:func:`vjax.auv.fused.elementwise_rollout`): one launch per evaluation instead of one or more per
  step, which is what a sequential optimiser (Modified Price's: one trial per iteration) needs on a GPU.
  Not differentiable.

Same results as the reference to rounding (tests/test_fused.py). Semi-implicit Euler only, no current.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vjax.auv import controller as original
from vjax.auv.fleet import body_to_ned_components, fleet_constants, make_component_step
from vjax.auv.fused import elementwise_rollout
from vjax.auv.params import VehicleParams
from vjax.policy.fault_recovery import HORIZONTAL_THRUSTERS, EpisodeResult, RecoveryTask
from vjax.policy.fourier import FourierPolicy, policy_output_components

ENGINES = ("fleet", "fused")
_STATE = 6 + 6 + 5 + 4  # eta, nu, thrust, PID integral


def _ned_velocity(eta, nu):
    """The (north, east) velocity [m/s]: the first two rows of R(eta) nu[:3]."""
    trig = [f(angle) for angle in eta[3:6] for f in (jnp.sin, jnp.cos)]
    return body_to_ned_components(trig, nu[:3])[:2]


def choose_engine(requested: str = "auto", differentiable: bool = False) -> str:
    """Resolve an engine name: ``"auto"`` is ``"fused"`` on a GPU and ``"fleet"`` elsewhere (Pallas
    only interprets on a CPU); where gradients are needed ``"fused"`` becomes ``"fleet"``."""
    if requested not in ENGINES + ("auto", "matrix"):
        raise ValueError(f"unknown engine {requested!r}; expected auto, matrix, fleet or fused")
    if requested == "auto":
        requested = "fused" if jax.default_backend() == "gpu" else "fleet"
    return "fleet" if differentiable and requested == "fused" else requested


def make_episode(params: VehicleParams, policy: FourierPolicy, controlled: tuple[int, ...], task: RecoveryTask,
                 gains: original.PIDGains = original.PIDGains(), unroll: int = 1):
    """Return ``episode(theta, health, target) -> [cost, final_distance, reached, end_time, finite]``
    over lists of lane arrays: ``theta`` ``num_parameters`` arrays, ``health`` 5, ``target`` 2 (x, y [m]).

    The controller is :func:`vjax.policy.fault_recovery.policy_controller`'s: the original PID
    (target ``(0, 0, depth, 0)``, as there) drives the heave thrusters, the policy the ``controlled``
    horizontal thrusters, the other horizontal ones get nothing. ``params`` must be concrete."""
    if task.integrator != "semi_implicit_euler":
        raise ValueError(f"the fleet recovery episode integrates with semi_implicit_euler, got {task.integrator!r}")
    if len(controlled) != policy.num_outputs:
        raise ValueError(f"the policy has {policy.num_outputs} outputs but {len(controlled)} thrusters are controlled")
    original.validate_gains(gains)
    step = make_component_step(params, task.dt)
    p, _, _ = fleet_constants(params)
    # original.allocation_matrix in NumPy: it must be a constant even under a vmap trace
    allocation = np.linalg.pinv(np.asarray(p.configuration)[list(original.CONTROLLED_DOFS)])
    target_pid = (0.0, 0.0, float(task.depth_m), 0.0)
    dt, radius = float(task.dt), float(task.stop_radius_m)

    def pid(integral, eta, nu):
        c, s = jnp.cos(eta[5]), jnp.sin(eta[5])
        dx, dy = target_pid[0] - eta[0], target_pid[1] - eta[1]
        wrapped = target_pid[3] - eta[5] + np.pi
        error = [c * dx + s * dy, -s * dx + c * dy, target_pid[2] - eta[2],
                 wrapped - 2 * np.pi * jnp.floor(wrapped / (2 * np.pi)) - np.pi]
        integral = [jnp.clip(i + dt * e, -gains.integral_limit, gains.integral_limit) for i, e in zip(integral, error)]
        velocity = [nu[0], nu[1], nu[2], nu[5]]
        wrench = [gains.kp[j] * error[j] + gains.ki[j] * integral[j] - gains.kd[j] * velocity[j] for j in range(4)]
        return integral, [sum((float(a) * w for a, w in zip(row, wrench) if a != 0.0), 0.0 * wrench[0])
                          for row in allocation]

    def episode(theta, health, target):
        zero = jnp.zeros_like(theta[0])

        def body(k, carry):
            state, integral, cost, done, end_vx, end_vy, end_time = carry
            eta, nu, thrust = state[:6], state[6:12], state[12:]
            time = k.astype(zero.dtype) * dt
            integral, command = pid(integral, eta, nu)
            setpoints = policy_output_components(policy, theta, [eta[0], eta[1], eta[5], nu[0], nu[1]], time)
            for i in HORIZONTAL_THRUSTERS:
                command[i] = zero
            for i, s in zip(controlled, setpoints):
                command[i] = jnp.where(s >= 0, s * p.thrust_max_n[i], -s * p.thrust_min_n[i])
            e, v, f = step(eta, nu, thrust, command, health)
            new = [jnp.where(done, old, upd) for old, upd in zip(state, e + v + f)]
            distance = jnp.sqrt((new[0] - target[0]) ** 2 + (new[1] - target[1]) ** 2)
            cost = cost + jnp.where(done, 0.0, dt * distance)
            arrived = (~done) & (distance < radius)
            vx, vy = _ned_velocity(new[:6], new[6:12])
            end_vx, end_vy = jnp.where(arrived, vx, end_vx), jnp.where(arrived, vy, end_vy)
            end_time = jnp.where(arrived, (k + 1).astype(zero.dtype) * dt, end_time)
            return new, integral, cost, done | arrived, end_vx, end_vy, end_time

        carry = ([zero] * 17, [zero] * 4, zero, jnp.zeros_like(zero, bool), zero, zero, zero + task.horizon_s)
        state, _, cost, done, end_vx, end_vy, end_time = jax.lax.fori_loop(0, task.num_steps, body, carry,
                                                                           unroll=unroll)
        vx, vy = _ned_velocity(state[:6], state[6:12])
        end_vx, end_vy = jnp.where(done, end_vx, vx), jnp.where(done, end_vy, vy)
        cost = cost + task.velocity_weight * jnp.sqrt((end_vx - task.target_velocity[0]) ** 2
                                                      + (end_vy - task.target_velocity[1]) ** 2)
        final_distance = jnp.sqrt((state[0] - target[0]) ** 2 + (state[1] - target[1]) ** 2)
        finite = jnp.abs(cost) < jnp.inf
        for x in state[:6]:
            finite = finite & (jnp.abs(x) < jnp.inf)
        return [jnp.where(finite, cost, jnp.inf), final_distance, done, end_time, finite]

    return episode


def fleet_episodes(params: VehicleParams, health, policy: FourierPolicy, thetas, controlled: tuple[int, ...],
                   task: RecoveryTask, target_xy=None, engine: str = "fleet", unroll: int = 1,
                   block_size: int | None = None, interpret: bool | None = None) -> EpisodeResult:
    """Episodes of P policies ``thetas (P, D)`` on one vehicle model; ``health (5,)`` or ``(P, 5)``,
    ``target_xy (2,)`` or ``(P, 2)`` (default: the task's). Returns an :class:`EpisodeResult` of ``(P,)``
    arrays (no trajectories: use the reference for those)."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {ENGINES}")
    thetas = jnp.asarray(thetas)
    if thetas.ndim != 2 or thetas.shape[1] != policy.num_parameters:
        raise ValueError(f"thetas must be (P, {policy.num_parameters}), got {thetas.shape}")
    size, dtype = thetas.shape[0], thetas.dtype
    health = jnp.broadcast_to(jnp.asarray(health, dtype), (size, 5))
    target = jnp.broadcast_to(jnp.asarray(task.target_xy if target_xy is None else target_xy, dtype), (size, 2))
    episode = make_episode(params, policy, controlled, task, unroll=unroll if engine == "fleet" else 1)
    lanes = [*thetas.T, *health.T, *target.T]
    d = policy.num_parameters

    def body(values):
        return episode(values[:d], values[d:d + 5], values[d + 5:])

    if engine == "fleet":
        out = body(lanes)
    else:
        out = elementwise_rollout(body, lanes, 5, block_size, interpret)
    return EpisodeResult(cost=out[0], final_distance=out[1], reached=out[2].astype(bool), end_time=out[3],
                         finite=out[4].astype(bool))
