"""Reproducing a learned skill: the PD-attractor mixture driven by a reversible, decision-modulated phase.

Carrera et al. (2014) eq. 8-10 and Ahmadzadeh et al. (ICRA 2013) eq. 1:

    xdd = sum_i h_i(t) [K_i^P (mu_i - x) - K^V xd],   t = -ln(s) / alpha,   s' = -alpha s.

The decision signal r in [-1, 1] (the RFDM's output; Kormushev et al., "Robot Learning for Persistent
Autonomy" §3.5) scales the phase: s' = -alpha r s. r = 1 runs the skill forward at full speed, 0
waits, -1 runs the phase backward at full speed, which is the chapter's retraction
t = t_final + ln(s') / alpha written on the same s, so switching direction any number of times is
smooth and never resets s. The phase is integrated exactly, s_{k+1} = s_k exp(-alpha r_k dt)
(``phase_clock="exact"``); ``"euler"`` reproduces the papers' s_{k+1} = s_k (1 - alpha r_k dt). The
phase is clamped to [s(t_final), 1] (before the start or after the end the attractors stay put).

The state integrates by semi-implicit Euler (velocity first). The rollout is one ``lax.scan`` and
stops (the state freezes, masked) when the goal is reached within ``goal_tolerance`` with the phase at
its end, or when an external contact flag is raised (the 2014 paper's F/T trigger).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.dmp.model import DMPModel, time_weights, wrap_angle
from vjax.numerics import einsum, matmul
from vjax.validation import check_array, check_finite, check_instance, check_range, check_shape, shape_of

PHASE_CLOCKS = ("exact", "euler")


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static reproduction settings: ``num_steps`` of ``dt`` [s], phase clock, termination tolerance [m]."""

    num_steps: int = 1000
    dt: float = 0.01
    phase_clock: str = "exact"
    goal_tolerance: float = 0.0  # 0 disables goal termination

    def __post_init__(self):
        if int(self.num_steps) < 1:
            raise ValueError(f"num_steps must be >= 1, got {self.num_steps}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {self.dt}")
        if self.phase_clock not in PHASE_CLOCKS:
            raise ValueError(f"unknown phase clock {self.phase_clock!r}; expected one of {PHASE_CLOCKS}")


@struct.dataclass
class RolloutState:
    """Reproduction state: position ``(D,)``, velocity ``(D,)``, phase ``()``, done flag ``()``."""

    position: jax.Array
    velocity: jax.Array
    phase: jax.Array
    done: jax.Array


@struct.dataclass
class Trajectory:
    """A reproduction: ``position (T, D)``, ``velocity (T, D)``, ``phase (T,)``, ``time (T,)`` (implicit
    time t = -ln(s)/alpha), ``decision (T,)`` and ``done (T,)``; row k is the state after step k."""

    position: jax.Array
    velocity: jax.Array
    phase: jax.Array
    time: jax.Array
    decision: jax.Array
    done: jax.Array


def implicit_time(model: DMPModel, phase):
    """t = -ln(s) / alpha (eq. 9)."""
    return -jnp.log(phase) / model.alpha


def attractor_acceleration(model: DMPModel, position, velocity, t):
    """Eq. 8: sum_i h_i(t) [K_i^P (mu_i - x) - K_i^V xd] for ``position, velocity (D,)`` at time ``t``.

    Evaluated in the collapsed form (sum_i h_i K_i mu_i) - (sum_i h_i K_i) x - (sum_i h_i K_i^V) xd, one
    D x D product instead of K. Angle dimensions take the wrapped difference mu_i - x: the correction
    sum_i h_i K_i [wrap(mu_i - x) - (mu_i - x)] only involves the (static) angle columns.
    """
    h = time_weights(t, model.time_centres, model.time_width)  # (K,)
    stiffness_t = einsum("k,kde->de", h, model.stiffness)
    damping_t = einsum("k,kde->de", h, model.damping)
    pull = einsum("k,kde,ke->d", h, model.stiffness, model.attractors)
    acceleration = pull - matmul(stiffness_t, position) - matmul(damping_t, velocity)
    if model.angle_dims:
        idx = np.asarray(model.angle_dims)
        raw = model.attractors[:, idx] - position[idx]  # (K, A)
        correction = (wrap_angle(raw) - raw) * h[:, None]
        acceleration = acceleration + einsum("kda,ka->d", model.stiffness[:, :, idx], correction)
    return acceleration


def advance_phase(model: DMPModel, phase, decision, dt: float, clock: str = "exact"):
    """One phase step of s' = -alpha r s, clamped to [s(t_final), 1]."""
    if clock == "exact":
        new = phase * jnp.exp(-model.alpha * decision * dt)
    else:
        new = phase * (1.0 - model.alpha * decision * dt)
    final = jnp.exp(-model.alpha * model.duration)
    return jnp.clip(new, final, 1.0)


def validate_model(model: DMPModel, name: str = "model") -> None:
    """Shapes of a :class:`DMPModel` (K attractors in D dimensions) and, where concrete, finite values with
    width, alpha and duration > 0."""
    check_instance(name, model, DMPModel)
    k = check_shape(f"{name}.time_centres", model.time_centres, (None,), what="K Gaussian centres [s]")[0]
    d = check_shape(f"{name}.attractors", model.attractors, (k, None), what="K attractors x D")[1]
    for part in ("stiffness", "damping"):
        check_array(f"{name}.{part}", getattr(model, part), (k, d, d), what="one D x D matrix per attractor")
    check_array(f"{name}.attractors", model.attractors, (k, d))
    check_finite(f"{name}.time_centres", model.time_centres)
    for part in ("time_width", "alpha", "duration"):
        check_shape(f"{name}.{part}", getattr(model, part), ())
        check_range(f"{name}.{part}", getattr(model, part), 0.0, None, lo_open=True)


def validate_state(model: DMPModel, state: RolloutState, name: str = "state") -> None:
    """A :class:`RolloutState` for ``model``: position and velocity ``(D,)``, phase ``()`` in (0, 1], done
    ``()``; finite where concrete."""
    check_instance(name, state, RolloutState)
    d = model.num_dims
    check_array(f"{name}.position", state.position, (d,), what=f"the skill's {d} dimensions")
    check_array(f"{name}.velocity", state.velocity, (d,), what=f"the skill's {d} dimensions")
    check_shape(f"{name}.phase", state.phase, ())
    check_range(f"{name}.phase", state.phase, 0.0, 1.0, lo_open=True, what="s = exp(-alpha t), 1 at the start")
    check_shape(f"{name}.done", state.done, ())


def initial_state(model: DMPModel, position, velocity=None, phase=None) -> RolloutState:
    """The reproduction state at ``position (D,)`` with ``velocity (D,)`` (zero when None) and ``phase``
    s in (0, 1] (1, the start, when None); validated (shapes always, values where concrete)."""
    validate_model(model)
    check_array("position", position, (model.num_dims,), what=f"the skill's {model.num_dims} dimensions")
    if velocity is not None:
        check_array("velocity", velocity, (model.num_dims,), what=f"the skill's {model.num_dims} dimensions")
    if phase is not None:
        check_shape("phase", phase, ())
        check_range("phase", phase, 0.0, 1.0, lo_open=True, what="s = exp(-alpha t), 1 at the start")
    position = jnp.asarray(position)
    return RolloutState(
        position=position,
        velocity=jnp.zeros_like(position) if velocity is None else jnp.asarray(velocity),
        phase=jnp.ones((), position.dtype) if phase is None else jnp.asarray(phase, position.dtype),
        done=jnp.zeros((), bool),
    )


def step(model: DMPModel, state: RolloutState, decision, config: RolloutConfig, contact=False) -> RolloutState:
    """One reproduction step (semi-implicit Euler); a finished state stays frozen."""
    t = implicit_time(model, state.phase)
    acceleration = attractor_acceleration(model, state.position, state.velocity, t)
    velocity = state.velocity + config.dt * acceleration
    position = state.position + config.dt * velocity
    phase = advance_phase(model, state.phase, decision, config.dt, config.phase_clock)
    done = state.done | jnp.asarray(contact)
    if config.goal_tolerance > 0:
        error = model.goal - position
        if model.angle_dims:
            error = jnp.where(model.angle_mask > 0, wrap_angle(error), error)
        at_end = phase <= jnp.exp(-model.alpha * model.duration) * (1 + 1e-6)
        done = done | (at_end & (jnp.linalg.norm(error) <= config.goal_tolerance))
    new = RolloutState(position=position, velocity=velocity, phase=phase, done=done)
    return jax.tree.map(lambda old, upd: jnp.where(state.done, old, upd), state, new)


Decision = float | jax.Array | Callable[[RolloutState, jax.Array], jax.Array]


def rollout(model: DMPModel, state: RolloutState, config: RolloutConfig, decision: Decision = 1.0,
            contact=None) -> Trajectory:
    """Reproduce the skill for ``config.num_steps`` steps from ``state``.

    Args:
      decision: a constant in [-1, 1], a sequence ``(num_steps,)``, or a function
        ``(state, step_index) -> r`` (e.g. an RFDM evaluated on the state); clipped to [-1, 1].
      contact: optional ``(num_steps,)`` bool, an external stop trigger (F/T contact).
    Returns:
      :class:`Trajectory` with ``num_steps`` rows.
    Raises:
      ValueError / TypeError for a state or model of the wrong shape, a NaN state, a decision sequence
      of the wrong length or outside [-1, 1], a contact of the wrong shape (shapes always; values where
      concrete, :mod:`vjax.validation`: inside the caller's ``jit``/``grad`` only shapes are checked).
    """
    validate_model(model)
    validate_state(model, state)
    check_instance("config", config, RolloutConfig)
    validate_decision(decision, config.num_steps)
    _check_contact(contact, config.num_steps)
    if contact is None:
        contact = jnp.zeros(config.num_steps, bool)
    if callable(decision):
        decide = decision
        sequence = jnp.zeros(config.num_steps, state.position.dtype)
    else:
        sequence = jnp.broadcast_to(jnp.asarray(decision, state.position.dtype), (config.num_steps,))
        decide = None

    def body(state, inputs):
        index, r_given, touched = inputs
        r = decide(state, index) if decide is not None else r_given
        r = jnp.clip(r, -1.0, 1.0)
        new = step(model, state, r, config, touched)
        return new, (new, r)

    _, (states, decisions) = jax.lax.scan(body, state, (jnp.arange(config.num_steps), sequence, contact))
    return Trajectory(position=states.position, velocity=states.velocity, phase=states.phase,
                      time=implicit_time(model, states.phase), decision=decisions, done=states.done)


def validate_decision(decision, num_steps: int) -> None:
    """Raise ``ValueError`` for a decision signal of the wrong shape (a constant ``()`` or a sequence
    ``(num_steps,)``) or, where concrete, outside [-1, 1] or NaN (public boundary). A callable is
    checked when it is traced, by the scan."""
    if callable(decision):
        return
    shape = shape_of("decision", decision)
    if shape not in ((), (num_steps,)):
        raise ValueError(f"decision: expected a constant or a sequence of shape ({num_steps},) (one per step), "
                         f"got shape {shape}")
    check_range("decision", decision, -1.0, 1.0, what="1 approach, 0 wait, -1 retract")


def _check_contact(contact, num_steps: int) -> None:
    if contact is not None:
        check_shape("contact", contact, (num_steps,), what="one stop flag per step")


def reproduce(model: DMPModel, start, config: RolloutConfig | None = None, decision: Decision = 1.0,
              contact=None, start_velocity=None) -> Trajectory:
    """Public entry: validate the inputs, then :func:`rollout` from ``start (D,)`` at s = 1 with
    ``start_velocity (D,)`` (zero when None); ``ValueError``/``TypeError`` for bad input (finite start
    and velocity, decision, contact, model)."""
    config = RolloutConfig() if config is None else config
    check_instance("config", config, RolloutConfig)
    validate_model(model)
    check_array("start", start, (model.num_dims,), what=f"the skill's {model.num_dims} dimensions")
    if start_velocity is not None:
        check_array("start_velocity", start_velocity, (model.num_dims,),
                    what=f"the skill's {model.num_dims} dimensions")
    validate_decision(decision, config.num_steps)
    _check_contact(contact, config.num_steps)
    dtype = model.attractors.dtype
    state = initial_state(model, jnp.asarray(start, dtype), None if start_velocity is None else jnp.asarray(start_velocity, dtype))
    return _rollout_jit(model, state, config, decision, contact) if not callable(decision) else rollout(
        model, state, config, decision, contact)


_rollout_jit = jax.jit(rollout, static_argnums=2)


def manipulator_command(end_effector_velocity, vehicle_velocity):
    """Manipulator velocity command = end-effector velocity minus AUV velocity (Carrera et al. 2014 §III-F),
    both ``(..., 3)`` in the same frame (validated: shape, finite where concrete)."""
    check_array("end_effector_velocity", end_effector_velocity, (..., 3), what="a velocity (x, y, z) [m/s]")
    check_array("vehicle_velocity", vehicle_velocity, (..., 3), what="a velocity (x, y, z) [m/s]")
    return jnp.asarray(end_effector_velocity) - jnp.asarray(vehicle_velocity)
