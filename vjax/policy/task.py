"""The fault-recovery task and its results (Kormushev et al., "Robot Learning for Persistent Autonomy"
§4.5, eq. 8), and the checks every episode entry point runs on its inputs before tracing.

A :class:`RecoveryTask` is static (hashable, a ``jit`` static argument): the target, the horizon and
step, the 0.2 m stop rule, the velocity weight of eq. 8, and the failure time ``failure_time_s``:
the vehicle runs with every thruster healthy (health 1) before it and with the given health vector
from it on. 0 (the default, the chapter's experiments) means broken from the start.
:class:`EpisodeResult` holds what an episode returns, as arrays of one common shape (``()`` for one
episode, ``(P,)`` for P policies).
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import jax
import numpy as np
from flax import struct

from vjax.auv import integrators
from vjax.auv.params import NUM_THRUSTERS, validate_health
from vjax.validation import (check_choice, check_instance, check_real, check_real_array, check_shape, check_shape_in,
                             is_traced)

HORIZONTAL_THRUSTERS = (0, 1, 4)  # surge port, surge starboard, sway


def _pair(name: str, value) -> tuple[float, float]:
    """Two finite numbers (x, y) as a tuple of floats (hashable: the task is a jit static argument)."""
    check_shape(name, value, (2,), what="x, y")
    check_real_array(name, value)
    array = np.asarray(value, dtype=float)
    return float(array[0]), float(array[1])


@dataclasses.dataclass(frozen=True)
class RecoveryTask:
    """Static description of the recovery episode (SI units).

    Attributes:
      target_xy: p_d, the target position (x, y) in NED [m].
      target_velocity: v_d, the desired (north, east) velocity at the end [m/s].
      velocity_weight: w of eq. 8 [s].
      horizon_s: T, the episode length [s].
      dt: the step [s].
      stop_radius_m: reaching within this distance of p_d ends the episode [m].
      depth_m: the depth the original controller holds [m].
      integrator: ``"semi_implicit_euler"`` or ``"rk4"`` (every engine).
      failure_time_s: t_f [s], when the health vector starts to apply: every step that starts at
        ``k dt >= t_f`` uses it, every earlier step has all five thrusters at health 1. 0: broken from
        the start; ``horizon_s``: never during the episode. The controller is the same throughout.
    """

    target_xy: tuple[float, float] = (3.0, 0.0)
    target_velocity: tuple[float, float] = (0.0, 0.0)
    velocity_weight: float = 5.0
    horizon_s: float = 60.0
    dt: float = 0.1
    stop_radius_m: float = 0.2
    depth_m: float = 0.0
    integrator: str = "semi_implicit_euler"
    failure_time_s: float = 0.0

    def __post_init__(self):
        for name in ("target_xy", "target_velocity"):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        for name in ("velocity_weight", "horizon_s", "dt", "stop_radius_m", "depth_m", "failure_time_s"):
            check_real(name, getattr(self, name))
        check_real("dt", self.dt, 0.0, lo_open=True, what="the step [s]")
        check_real("horizon_s", self.horizon_s, self.dt, what="the episode length [s], at least one step dt")
        check_real("stop_radius_m", self.stop_radius_m, 0.0, what="[m]")
        check_real("velocity_weight", self.velocity_weight, 0.0, what="w of eq. 8 [s]")
        check_real("failure_time_s", self.failure_time_s, 0.0, self.horizon_s,
                   what="the failure time [s]: 0 broken from the start, horizon_s never")
        check_choice("integrator", self.integrator, integrators.INTEGRATORS)

    @property
    def num_steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    @property
    def failure_step(self) -> int:
        """The first step k whose start time k dt is >= ``failure_time_s`` (0: broken from the start)."""
        return int(math.ceil(round(self.failure_time_s / self.dt, 9)))

    def simulation_config(self) -> integrators.SimulationConfig:
        return integrators.SimulationConfig(dt=self.dt, num_steps=self.num_steps, integrator=self.integrator)


@struct.dataclass
class EpisodeResult:
    """``cost ()``, ``final_distance ()`` [m], ``reached ()``, ``end_time ()`` [s], ``finite ()`` (no
    NaN), and optionally the trajectory ``positions (T, 2)`` [m], ``velocities (T, 2)`` (NED [m/s]),
    ``commands (T, 5)`` [N] (after each step; a leading ``(P,)`` axis for P policies)."""

    cost: jax.Array
    final_distance: jax.Array
    reached: jax.Array
    end_time: jax.Array
    finite: jax.Array
    positions: jax.Array | None = None
    velocities: jax.Array | None = None
    commands: jax.Array | None = None

    @classmethod
    def from_outputs(cls, outputs, trace=None) -> "EpisodeResult":
        """From an episode's ``(cost, final_distance, reached, end_time, finite)`` and optionally its
        ``(positions, velocities, commands)`` trace (what :func:`vjax.policy.episode.make_episode` gives)."""
        cost, final_distance, reached, end_time, finite = outputs
        result = cls(cost=cost, final_distance=final_distance, reached=reached, end_time=end_time, finite=finite)
        if trace is not None:
            result = result.replace(positions=trace[0], velocities=trace[1], commands=trace[2])
        return result


# ---------------------------------------------------------------- input checks (plain Python, before jit)


def check_task(task) -> RecoveryTask:
    """``task`` must be a :class:`RecoveryTask` (its fields are checked when it is built)."""
    check_instance("task", task, RecoveryTask)
    return task


def check_health(health, batch: int | None = None):
    """``health`` ``(5,)`` (or ``(P, 5)`` / ``(5,)`` where ``batch`` = P) in [0, 1], no NaN; the values
    are checked where they are concrete (under ``vmap``/``jit`` only the shape is: :mod:`vjax.validation`).
    Returns it."""
    allowed = [(NUM_THRUSTERS,)] + ([(batch, NUM_THRUSTERS)] if batch is not None else [])
    check_shape_in("health", health, allowed, "one coefficient per thruster")
    if not is_traced(health):
        validate_health(health)
    return health


def check_target(target_xy, batch: int | None = None):
    """``target_xy`` ``(2,)`` (or ``(P, 2)`` where ``batch`` = P) finite [m], or None; values checked
    where concrete."""
    if target_xy is None:
        return None
    allowed = [(2,)] + ([(batch, 2)] if batch is not None else [])
    check_shape_in("target_xy", target_xy, allowed, "x, y [m]")
    check_real_array("target_xy", target_xy)
    return target_xy


def check_controlled(controlled, num_outputs: int) -> tuple[int, ...]:
    """``controlled``: distinct horizontal thrusters (indices of :data:`HORIZONTAL_THRUSTERS`), one per
    policy output. Returns it as a tuple of ints."""
    try:
        items = tuple(controlled)
    except TypeError:
        raise TypeError(f"controlled: expected a sequence of thruster indices, got {type(controlled).__name__} "
                        f"{controlled!r}") from None
    if any(isinstance(i, bool) or not isinstance(i, numbers.Integral) for i in items):
        raise TypeError(f"controlled: expected integer thruster indices, got {controlled!r}")
    items = tuple(int(i) for i in items)
    for i in items:
        check_choice("controlled", i, HORIZONTAL_THRUSTERS,
                     "the horizontal thrusters: surge port, surge starboard, sway; heave stays with the depth "
                     "controller")
    if len(set(items)) != len(items):
        raise ValueError(f"controlled: expected distinct thrusters (no repeat), got {items}")
    if len(items) != num_outputs:
        raise ValueError(f"controlled: expected {num_outputs} thrusters (the policy has {num_outputs} outputs, one "
                         f"per thruster), got {len(items)} (controlled = {items})")
    return items
