"""Fault-recovery policy search for the Girona 500 (Kormushev et al., "Robot Learning for Persistent
Autonomy" §4; Ahmadzadeh et al. 2014): model-based direct policy search for a thruster failure.

The on-board model (:mod:`vjax.auv`) is adapted to the failure through the health vector (from the
task's ``failure_time_s`` on; healthy before); the heave thrusters stay under the original controller
(depth hold, as in the chapter: "the heave movement of the AUV is always controlled by its original
controller"), the working horizontal thrusters (surge port, surge starboard, sway) are driven by a
Fourier policy (:mod:`vjax.policy.fourier`) and a broken one receives no command. The cost is eq. 8,

    J(theta) = sum_{t < T} ||p_t - p_d|| dt  +  w ||v_T - v_d||,   T = 60 s,

(the sum is weighted by dt so it does not depend on the step), where reaching within
``stop_radius_m`` = 0.2 m of p_d ends the episode: from then on nothing accumulates, the state freezes
(a mask inside the scan, no Python control flow) and the velocity term is taken at that moment.
``final_distance`` is the distance when the episode ends; success means it is below 0.2 m.

The episode is written once (:mod:`vjax.policy.episode`); this module is its public face: one episode
(:func:`policy_episode`, with the recorded trajectory), the optimisers' objective
(:func:`recovery_objective`, any engine of :mod:`vjax.policy.recovery_fleet`) and the unaware original
controller (:func:`original_controller_episode`). Every entry point checks its input before tracing.
"""

from __future__ import annotations

from collections import OrderedDict

import jax
import jax.numpy as jnp
import numpy as np

from vjax.auv.params import VehicleParams, validate_health
from vjax.policy import episode as lane
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import check_engine, fleet_episodes
from vjax.policy.task import (HORIZONTAL_THRUSTERS, EpisodeResult, RecoveryTask, check_controlled, check_health,
                              check_target, check_task)
from vjax.validation import is_traced, shape_of

__all__ = ["HORIZONTAL_THRUSTERS", "EpisodeResult", "RecoveryTask", "original_controller_episode", "policy_episode",
           "recovery_objective", "working_thrusters"]


def working_thrusters(health) -> tuple[int, ...]:
    """The horizontal thrusters with health > 0 (the policy's outputs), from a concrete health vector."""
    h = validate_health(health)
    if h.shape != (5,):
        raise ValueError(f"health must have shape (5,), got {h.shape}")
    return tuple(int(i) for i in HORIZONTAL_THRUSTERS if h[i] > 0)


def _check_policy(policy) -> FourierPolicy:
    if not isinstance(policy, FourierPolicy):
        raise TypeError(f"policy must be a FourierPolicy, got {type(policy).__name__}")
    return policy


def _rows(name: str, x) -> int | None:
    """The leading size of a per-policy ``(P, n)`` argument (checked against the thetas at the call)."""
    if x is None:
        return None
    shape = shape_of(name, x)
    return shape[0] if len(shape) == 2 else None


def _one_lane(params, health, task, target_xy, theta, policy=None, controlled=(), terminate=True, record=False):
    """One episode on scalar lanes with the matrix-form physics (the reference engine)."""
    dtype = jnp.result_type(params.mass_kg.dtype, *([] if theta is None else [jnp.asarray(theta).dtype]))
    episode = lane.make_episode(lane.matrix_step(params, task), lane.lane_constants(params), task, policy,
                                controlled, terminate=terminate)
    theta = [] if theta is None else list(jnp.asarray(theta, dtype))
    target = jnp.asarray(task.target_xy if target_xy is None else target_xy, dtype)
    outputs, trace = episode(theta, list(jnp.asarray(health, dtype)), list(target), record)
    return EpisodeResult.from_outputs(outputs, trace)


def policy_episode(params: VehicleParams, health, policy: FourierPolicy, theta, controlled, task: RecoveryTask,
                   record: bool = False, target_xy=None) -> EpisodeResult:
    """One episode of the policy ``theta (num_parameters,)`` on the damaged vehicle (matrix engine).

    ``health (5,)`` applies from ``task.failure_time_s`` on; ``controlled``: the horizontal thrusters the
    policy drives (one per output); ``target_xy (2,)`` overrides the task's target (it may be traced,
    so targets can be vmapped); ``record``: also return the trajectory."""
    check_task(task)
    check_engine("matrix", params, task)
    _check_policy(policy)
    if shape_of("theta", theta) != (policy.num_parameters,):
        raise ValueError(f"theta must have shape ({policy.num_parameters},) (the {policy.kind} policy's "
                         f"parameters), got shape {shape_of('theta', theta)}")
    check_health(health)
    check_target(target_xy)
    controlled = check_controlled(controlled, policy.num_outputs)
    return _one_lane(params, health, task, target_xy, theta, policy, controlled, record=record)


def recovery_objective(params: VehicleParams, health, policy: FourierPolicy, controlled, task: RecoveryTask,
                       target_xy=None, engine: str = "matrix"):
    """``objective(thetas (P, D)) -> (P,)`` eq. 8 costs, for the shared optimiser interface.

    ``health (5,)`` (or ``(P, 5)``, one per policy) applies from ``task.failure_time_s`` on;
    ``target_xy (2,)`` or ``(P, 2)`` overrides the task's target; ``controlled``: the horizontal
    thrusters the policy drives.

    ``engine``: ``"matrix"`` (``vmap`` of one-vehicle episodes in matrix form, the reference), or
    ``"fleet"`` / ``"fused"`` (the same episode over lanes in component form: same costs to rounding,
    much faster; ``"fused"`` is one Pallas kernel per evaluation, differentiable through its
    hand-written adjoint; both need a concrete ``params``). See :mod:`vjax.policy.recovery_fleet`.

    The inputs are checked once, here. With concrete ``params`` the objective is a ``jax.jit`` function
    of ``(thetas, health, target)`` shared by every objective of the same static configuration (the
    vehicle's numbers, policy, ``controlled``, task and engine; :func:`_compiled_episodes`): an eager
    call traces and compiles once per shape of ``thetas``, not on every call, and ``health`` and
    ``target_xy`` are arguments (another health vector needs no new compilation)."""
    check_task(task)
    check_engine(engine, params, task)
    _check_policy(policy)
    check_health(health, _rows("health", health))
    check_target(target_xy, _rows("target_xy", target_xy))
    controlled = check_controlled(controlled, policy.num_outputs)
    if is_traced(params):  # the matrix engine under a trace of the vehicle's parameters: nothing to cache
        return lambda thetas: fleet_episodes(params, health, policy, thetas, controlled, task, target_xy, engine).cost
    episodes = _compiled_episodes(params, policy, controlled, task, engine)
    health, target = _argument(health), _argument(task.target_xy if target_xy is None else target_xy)
    return lambda thetas: episodes(thetas, health, target)


def _argument(x):
    """A jit argument: Python sequences become one NumPy array (not a pytree of scalars)."""
    return np.asarray(x) if isinstance(x, (tuple, list)) else x


_CACHE_SIZE = 64
_compiled: OrderedDict = OrderedDict()  # static configuration -> jitted costs, least recently used first


def _params_key(params: VehicleParams) -> tuple:
    """A hashable fingerprint of concrete ``params``: each leaf's dtype, shape and bytes."""
    leaves, tree = jax.tree.flatten(params)
    return (tree, *((str(np.asarray(x).dtype), np.shape(x), np.asarray(x).tobytes()) for x in leaves))


def _compiled_episodes(params: VehicleParams, policy: FourierPolicy, controlled: tuple[int, ...],
                       task: RecoveryTask, engine: str):
    """``costs(thetas (P, D), health (5,)|(P, 5), target (2,)|(P, 2)) -> (P,)``, a ``jax.jit`` function
    cached on the static configuration (``params``' numbers, ``policy``, ``controlled``, ``task``,
    ``engine``; the last :data:`_CACHE_SIZE` configurations are kept)."""
    key = (_params_key(params), policy, tuple(controlled), task, engine)
    if key in _compiled:
        _compiled.move_to_end(key)
        return _compiled[key]

    @jax.jit
    def costs(thetas, health, target):
        return fleet_episodes(params, health, policy, thetas, controlled, task, target, engine).cost

    _compiled[key] = costs
    while len(_compiled) > _CACHE_SIZE:
        _compiled.popitem(last=False)
    return costs


def original_controller_episode(params: VehicleParams, health, task: RecoveryTask,
                                record: bool = True) -> EpisodeResult:
    """The unaware original controller asked to go to the target (no termination: it holds position)."""
    check_task(task)
    check_engine("matrix", params, task)
    check_health(health)
    return _one_lane(params, health, task, None, None, terminate=False, record=record)
