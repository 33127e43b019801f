"""The engines of the fault-recovery episode (eq. 8 of Kormushev et al., "Robot Learning for
Persistent Autonomy" §4): P policies at once, all running the one lane episode of
:mod:`vjax.policy.episode`.

* ``engine="matrix"``: the reference, ``vmap`` over policies of one-lane (scalar) episodes with the
  matrix-form physics (:func:`vjax.policy.episode.matrix_step`): any integrator, parameters may be
  traced, differentiable;
* ``engine="fleet"``: the lanes are ``(P,)`` arrays and the step is
  :func:`vjax.auv.fleet.make_component_step`: XLA runs the episode as a ``fori_loop`` of fused
  elementwise kernels (differentiable: gradient descent through the dynamics can use it);
* ``engine="fused"``: one Pallas kernel runs the *whole* episode in registers
  (:func:`vjax.auv.fused.elementwise_rollout`): one launch per evaluation instead of one or more per
  step, which is what a sequential optimiser (Modified Price's: one trial per iteration) needs on a GPU.
  Differentiable through a hand-written adjoint (:mod:`vjax.auv.fused_adjoint`: a second kernel runs
  the discrete adjoint in reverse from checkpoints, for 8 lanes or more on a GPU in parallel segments of
  the horizon chained by XLA), so gradient descent runs at kernel speed too.

The three agree to rounding, and so do their gradients (tests/test_fused.py, tests/test_fused_adjoint.py),
with either integrator of the task (semi-implicit Euler or RK4: tests/test_fused_rk4.py). The component
engines need concrete parameters; none models a current.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vjax.auv import controller as original
from vjax.auv.fleet import make_component_step
from vjax.auv.fused_adjoint import adjoint_rollout, check_checkpoint_every, check_reverse_segments
from vjax.auv.params import VehicleParams, validate_params
from vjax.policy import episode as lane
from vjax.policy.fourier import FourierPolicy
from vjax.policy.task import EpisodeResult, RecoveryTask, check_controlled, check_health, check_target, check_task
from vjax.validation import is_traced, shape_of

ENGINES = ("matrix", "fleet", "fused")


def choose_engine(requested: str = "auto", differentiable: bool = False) -> str:
    """Resolve an engine name: ``"auto"`` is ``"fused"`` on a GPU and ``"fleet"`` elsewhere (Pallas
    only interprets on a CPU). ``differentiable``: gradients are needed; every engine gives them (the
    fused one through its hand-written adjoint), so it changes nothing and is kept for callers."""
    if requested not in ENGINES + ("auto",):
        raise ValueError(f"unknown engine {requested!r}; expected auto, matrix, fleet or fused")
    if requested == "auto":
        requested = "fused" if jax.default_backend() == "gpu" else "fleet"
    return requested


def check_engine(engine: str, params: VehicleParams, task: RecoveryTask) -> str:
    """``engine`` must be one of :data:`ENGINES`; the component engines need concrete ``params`` (every
    engine runs the task's integrator, semi-implicit Euler or RK4). Concrete ``params`` are validated."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {ENGINES}")
    if not isinstance(params, VehicleParams):
        raise TypeError(f"params must be VehicleParams, got {type(params).__name__}")
    if is_traced(params):
        if engine != "matrix":
            raise ValueError(f"the {engine} engine compiles the vehicle parameters in: params must be concrete, "
                             "not traced (use engine='matrix' to trace them)")
    else:
        try:
            validate_params(params)
        except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
            pass  # called inside a vmap/jit trace: validate_params's jnp mass matrix is traced there
    return engine


def make_episode(params: VehicleParams, policy: FourierPolicy, controlled: tuple[int, ...], task: RecoveryTask,
                 gains: original.PIDGains = original.PIDGains(), unroll: int = 1):
    """The component-form episode (``fleet``/``fused`` engines) as a function of lists of lane arrays:
    ``episode(theta, health, target) -> [cost, final_distance, reached, end_time, finite]`` with
    ``theta`` ``num_parameters`` lanes, ``health`` 5 and ``target`` 2 (x, y [m]). ``params`` must be
    concrete. (:func:`vjax.policy.episode.make_episode` over :func:`make_component_step`.)"""
    check_task(task)
    check_engine("fleet", params, task)
    controlled = check_controlled(controlled, policy.num_outputs)
    episode = lane.make_episode(make_component_step(params, task.dt, integrator=task.integrator),
                                lane.lane_constants(params), task, policy, controlled, gains, unroll=unroll)
    return lambda theta, health, target: episode(theta, health, target)[0]


def _fused_rollout(parts: lane.EpisodeParts, d: int, num_steps: int, block_size, interpret, checkpoint_every,
                   prefetch: bool = True, reverse_segments: int | None = None):
    """The lane episode as one differentiable Pallas rollout over ``(theta d, health 5, target 2)`` lanes."""

    def init(values):
        return parts.initial_carry(values[d + 5:])

    def advance(k, carry, values):
        return parts.advance(k, carry, values[:d], values[d:d + 5], values[d + 5:])[0]

    def finish(carry, values):
        return parts.finish(carry, values[d + 5:])

    return adjoint_rollout(init, advance, finish, num_steps, len(lane.OUTPUTS), checkpoint_every, block_size,
                           interpret, passive=lane.PASSIVE_LEAVES, prefetch=prefetch,
                           reverse_segments=reverse_segments)


def _check_thetas(thetas, policy: FourierPolicy):
    shape = shape_of("thetas", thetas)
    if len(shape) != 2 or shape[1] != policy.num_parameters:
        raise ValueError(f"thetas must be (P, {policy.num_parameters}) (P policies of the {policy.kind} policy's "
                         f"{policy.num_parameters} parameters), got shape {shape}")


def fleet_episodes(params: VehicleParams, health, policy: FourierPolicy, thetas, controlled: tuple[int, ...],
                   task: RecoveryTask, target_xy=None, engine: str = "fleet", unroll: int = 1,
                   block_size: int | None = None, interpret: bool | None = None,
                   checkpoint_every: int | None = None, prefetch: bool = True,
                   reverse_segments: int | None = None) -> EpisodeResult:
    """Episodes of P policies ``thetas (P, D)`` on one vehicle model; ``health (5,)`` or ``(P, 5)`` (the
    health from ``task.failure_time_s`` on), ``target_xy (2,)`` or ``(P, 2)`` (default: the task's).
    Returns an :class:`EpisodeResult` of ``(P,)`` arrays (no trajectories: use
    :func:`vjax.policy.fault_recovery.policy_episode` with ``record=True`` for those).

    ``unroll``: the fleet engine's ``fori_loop`` unroll; ``block_size``/``interpret``: the fused engine's
    Pallas settings (:func:`vjax.auv.fused.elementwise_rollout`); ``checkpoint_every``, ``prefetch``,
    ``reverse_segments``: the fused engine's adjoint segment length, one-step-ahead loads and parallel
    reverse segments (:func:`vjax.auv.fused_adjoint.adjoint_rollout`; default: every state stored while
    that takes at most 256 MiB, else about sqrt(T) steps; on a GPU, for 8 lanes or more while lanes x
    segments x carry leaves stay within 2^17, the reverse sweep in about sqrt(T) parallel segments).
    ``task.integrator`` may be either integrator in every engine.
    Every engine is differentiable in ``thetas``, ``health`` and ``target_xy``: the fused one through its
    hand-written adjoint (a second kernel), the others through XLA."""
    check_task(task)
    engine = check_engine(engine, params, task)
    check_checkpoint_every(checkpoint_every)
    check_reverse_segments(reverse_segments)
    if not isinstance(policy, FourierPolicy):
        raise TypeError(f"policy must be a FourierPolicy, got {type(policy).__name__}")
    _check_thetas(thetas, policy)
    size = shape_of("thetas", thetas)[0]
    check_health(health, size)
    check_target(target_xy, size)
    controlled = check_controlled(controlled, policy.num_outputs)
    thetas = jnp.asarray(thetas)
    dtype = jnp.result_type(thetas.dtype, params.mass_kg.dtype) if engine == "matrix" else thetas.dtype
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    thetas = thetas.astype(dtype)
    health = jnp.broadcast_to(jnp.asarray(health, dtype), (size, 5))
    target = jnp.broadcast_to(jnp.asarray(task.target_xy if target_xy is None else target_xy, dtype), (size, 2))
    d = policy.num_parameters
    if engine == "matrix":
        step, unroll = lane.matrix_step(params, task), 1
    else:
        step = make_component_step(params, task.dt, integrator=task.integrator)
    episode = lane.make_episode(step, lane.lane_constants(params), task, policy, controlled,
                                unroll=unroll if engine == "fleet" else 1)

    def body(values):
        return episode(values[:d], values[d:d + 5], values[d + 5:])[0]

    if engine == "matrix":
        out = jax.vmap(lambda row: tuple(body(list(row))))(jnp.concatenate([thetas, health, target], axis=1))
    elif engine == "fleet":
        out = body([*thetas.T, *health.T, *target.T])
    else:
        out = _fused_rollout(episode.parts, d, task.num_steps, block_size, interpret, checkpoint_every, prefetch,
                             reverse_segments)(
            (*thetas.T, *health.T, *target.T))
    return EpisodeResult(cost=out[0], final_distance=out[1], reached=out[2].astype(bool), end_time=out[3],
                         finite=out[4].astype(bool))
