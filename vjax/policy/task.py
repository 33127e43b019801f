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
from vjax.validation import is_traced, shape_of

HORIZONTAL_THRUSTERS = (0, 1, 4)  # surge port, surge starboard, sway


def _pair(name: str, value) -> tuple[float, float]:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be two numbers (x, y), got {value!r}") from None
    if array.shape != (2,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be two finite numbers (x, y), got {value!r}")
    return float(array[0]), float(array[1])


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    return float(value)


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
            value = _number(name, getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value}")
        if not self.dt > 0:
            raise ValueError(f"dt must be a positive finite number of seconds, got {self.dt}")
        if not self.horizon_s >= self.dt:
            raise ValueError(f"horizon_s must be >= dt, got {self.horizon_s}")
        if self.stop_radius_m < 0 or self.velocity_weight < 0:
            raise ValueError(f"stop_radius_m and velocity_weight must be >= 0, got {self.stop_radius_m} and "
                             f"{self.velocity_weight}")
        if not 0.0 <= self.failure_time_s <= self.horizon_s:
            raise ValueError(f"failure_time_s must lie in [0, horizon_s = {self.horizon_s}] s, got "
                             f"{self.failure_time_s}")
        if self.integrator not in integrators.INTEGRATORS:
            raise ValueError(f"unknown integrator {self.integrator!r}; expected one of {integrators.INTEGRATORS}")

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


# ---------------------------------------------------------------- input checks (plain Python, before jit)


def check_task(task) -> RecoveryTask:
    """``task`` must be a :class:`RecoveryTask` (its fields are checked when it is built)."""
    if not isinstance(task, RecoveryTask):
        raise TypeError(f"task must be a RecoveryTask, got {type(task).__name__}")
    return task


def check_health(health, batch: int | None = None):
    """``health`` ``(5,)`` (or ``(P, 5)`` / ``(5,)`` where ``batch`` = P) in [0, 1], no NaN; the values
    are checked where they are concrete (under ``vmap``/``jit`` only the shape is: :mod:`vjax.validation`).
    Returns it."""
    shape = shape_of("health", health)
    allowed = [(NUM_THRUSTERS,)] + ([(batch, NUM_THRUSTERS)] if batch is not None else [])
    if shape not in allowed:
        expected = " or ".join(str(s) for s in allowed)
        raise ValueError(f"health must have shape {expected} (one coefficient per thruster), got shape {shape}")
    if not is_traced(health):
        validate_health(health)
    return health


def check_target(target_xy, batch: int | None = None):
    """``target_xy`` ``(2,)`` (or ``(P, 2)`` where ``batch`` = P) finite [m], or None; values checked
    where concrete."""
    if target_xy is None:
        return None
    shape = shape_of("target_xy", target_xy)
    allowed = [(2,)] + ([(batch, 2)] if batch is not None else [])
    if shape not in allowed:
        expected = " or ".join(str(s) for s in allowed)
        raise ValueError(f"target_xy must have shape {expected} (x, y [m]), got shape {shape}")
    if not is_traced(target_xy) and not np.all(np.isfinite(np.asarray(target_xy, dtype=float))):
        raise ValueError(f"target_xy must be finite, got {np.asarray(target_xy).tolist()}")
    return target_xy


def check_controlled(controlled, num_outputs: int) -> tuple[int, ...]:
    """``controlled``: distinct horizontal thrusters (indices of :data:`HORIZONTAL_THRUSTERS`), one per
    policy output. Returns it as a tuple of ints."""
    try:
        items = tuple(controlled)
    except TypeError:
        raise TypeError(f"controlled must be a sequence of thruster indices, got {controlled!r}") from None
    if any(isinstance(i, bool) or not isinstance(i, numbers.Integral) for i in items):
        raise TypeError(f"controlled must hold integer thruster indices, got {controlled!r}")
    items = tuple(int(i) for i in items)
    if any(i not in HORIZONTAL_THRUSTERS for i in items):
        raise ValueError(f"controlled must name horizontal thrusters {HORIZONTAL_THRUSTERS} (surge port, surge "
                         f"starboard, sway; heave stays with the depth controller), got {items}")
    if len(set(items)) != len(items):
        raise ValueError(f"controlled must not repeat a thruster, got {items}")
    if len(items) != num_outputs:
        raise ValueError(f"the policy has {num_outputs} outputs but {len(items)} thrusters are controlled "
                         f"(controlled = {items})")
    return items
