"""Perception: from the robot's sensor readings to the RFDM's inputs (what layer 2 sees).

Ahmadzadeh, Kormushev & Caldwell (ICRA 2013) §V: the RFDM takes "the estimated relative movement
between the valve and the end-effector, and the time delay since last sensor update"; it "estimates the
dynamical behavior of the relative movement over a frame of received data" and "evaluates certainty of
the current situation due to the time delay of the sensor". Kormushev et al., "Robot Learning for
Persistent Autonomy" §3.7 adds the gripper-valve distance (the norm of the distance vector) and the
force/torque level gamma = (|F| + beta |T|) / F_max (eq. 3); every input is normalised to [0, 1].

This module is the one implementation of those estimators. It is written as a streaming filter, one
sensor period at a time (:func:`perceive`, pure and ``jit``/``vmap``/``grad``-able), so that a deployed
RFDM, the closed loop of :mod:`vjax.closed_loop` and the recorded sessions of :mod:`vjax.tutor` all
run the same code; :func:`perceive_sequence` is the same filter scanned over a recording.

Per period (sampled every ``dt_s``) the robot gets a :class:`Measurement`:

* whether a sample of the valve arrived (the Optitrack / RGB-D camera loses samples and whole
  intervals) and, if so, its latency [s]: the sample shows the valve ``latency_s`` earlier;
* the valve position it shows, in the robot frame: the sensor measures the valve relative to the
  end-effector and the robot adds its own end-effector position at the sample's time stamp, so the
  arm's planned motion is not mistaken for a disturbance;
* the end-effector position now (forward kinematics) and the wrist F/T reading.

and computes (:class:`Percept`):

* **sensor age** [s]: the age of the newest measurement, (now - its time stamp) = time since it
  arrived + its latency; it grows linearly (slope 1) during a drop-out. Delay input = age /
  ``max_delay_s`` clipped to [0, 1].
* **relative movement**: over the samples received in the last ``window_s`` seconds (the "frame of
  received data"), sqrt(2) x the RMS distance of the measured valve positions from their mean, which
  is the amplitude of a sinusoidal oscillation (for a sine, RMS = amplitude / sqrt 2 over whole
  periods), divided by ``max_amplitude_m`` and clipped to [0, 1]. With fewer than ``min_samples``
  samples in the window the previous estimate is held (during a drop-out the movement input freezes
  while the delay input grows).
* **distance**: |last measured valve position - end-effector now| / ``max_distance_m``, clipped.
* **force level** gamma (eq. 3): from the F/T reading, with a norm whose gradient is defined at 0.

Units: metres, seconds, newtons. Shapes are per robot (scalars and ``(3,)``); ``vmap`` for many.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.fuzzy.rfdm import FORCE_MAX_N, FORCE_TORQUE_BETA, force_torque_level_raw
from vjax.numerics import safe_norm
from vjax.validation import check_array, check_instance, check_shape

RFDM_INPUT_NAMES = {2: ("relative_movement", "sensor_delay"), 3: ("distance", "relative_movement", "force_level")}


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """Static settings of the estimators (SI units).

    Attributes:
      dt_s: sensor period [s] (one :func:`perceive` call per period).
      window_s: length of the movement estimator's frame of received data [s].
      max_amplitude_m: oscillation amplitude that maps to movement input 1 [m].
      max_delay_s: sensor age that maps to delay input 1 [s].
      max_distance_m: gripper-valve distance that maps to distance input 1 [m].
      min_samples: fewest received samples in the window for a new movement estimate.
      force_beta: beta of eq. 3 [m^-1]; force_max_n: F_max of eq. 3 [N].
    """

    dt_s: float = 0.05
    window_s: float = 2.0
    max_amplitude_m: float = 0.1
    max_delay_s: float = 1.5
    max_distance_m: float = 1.0
    min_samples: int = 3
    force_beta: float = FORCE_TORQUE_BETA
    force_max_n: float = FORCE_MAX_N

    def __post_init__(self):
        for name in ("dt_s", "max_amplitude_m", "max_delay_s", "max_distance_m", "force_max_n"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PerceptionConfig.{name} must be a positive finite number, got {value}")
        if not self.window_s >= 2 * self.dt_s:
            raise ValueError(f"PerceptionConfig.window_s must span at least 2 periods (>= {2 * self.dt_s} s), "
                             f"got {self.window_s}")
        if int(self.min_samples) < 2:
            raise ValueError(f"PerceptionConfig.min_samples must be >= 2 (a spread needs two samples), got "
                             f"{self.min_samples}")
        if self.min_samples > self.window_steps:
            raise ValueError(f"PerceptionConfig.min_samples ({self.min_samples}) exceeds the window's "
                             f"{self.window_steps} periods")

    @property
    def window_steps(self) -> int:
        """W, the number of sensor periods in the movement window."""
        return max(2, int(round(self.window_s / self.dt_s)))


@struct.dataclass
class Measurement:
    """One sensor period's readings (leading axes allowed for sequences / batches).

    Attributes:
      time_s: ``()`` now [s].
      received: ``()`` bool, whether a valve sample arrived this period.
      latency_s: ``()`` that sample's latency [s] (ignored when nothing arrived).
      valve_position_m: ``(3,)`` the valve position the sample shows, robot frame [m] (module docstring).
      end_effector_position_m: ``(3,)`` the end-effector now [m].
      force_n: ``(3,)`` wrist force [N]; torque_nm: ``(3,)`` wrist torque [N m].
    """

    time_s: jax.Array
    received: jax.Array
    latency_s: jax.Array
    valve_position_m: jax.Array
    end_effector_position_m: jax.Array
    force_n: jax.Array
    torque_nm: jax.Array


@struct.dataclass
class PerceptionState:
    """Filter memory: newest time stamp ``()`` [s], the window of measured valve positions ``(W, 3)``
    (oldest first) with its mask ``(W,)``, the held movement estimate ``()`` and the newest valve
    measurement ``(3,)``."""

    last_stamp_s: jax.Array
    window_m: jax.Array
    window_mask: jax.Array
    movement: jax.Array
    valve_estimate_m: jax.Array


@struct.dataclass
class Percept:
    """The estimates of one period: ``movement``, ``delay``, ``distance``, ``force_level`` (all in
    [0, 1]) and the raw ``age_s`` [s]."""

    movement: jax.Array
    delay: jax.Array
    distance: jax.Array
    force_level: jax.Array
    age_s: jax.Array


def force_level(force_n, torque_nm, config: PerceptionConfig = PerceptionConfig()):
    """gamma = (|F| + beta |T|) / F_max clipped to [0, 1] (chapter §3.7, eq. 3), ``(...,)`` from
    ``(..., 3)`` readings: :func:`vjax.fuzzy.rfdm.force_torque_level` with the config's beta and F_max (beta
    and F_max unchecked: a traced config passes), differentiable at 0. ValueError naming the argument for
    a last axis other than 3 or a concrete NaN/inf."""
    check_array("force_n", force_n, (..., 3), what="a force vector (Fx, Fy, Fz) [N]")
    check_array("torque_nm", torque_nm, (..., 3), what="a torque vector (Tx, Ty, Tz) [N m]")
    gamma = force_torque_level_raw(jnp.asarray(force_n), jnp.asarray(torque_nm), config.force_beta, config.force_max_n)
    return jnp.clip(gamma, 0.0, 1.0)


def normalise(config: PerceptionConfig, amplitude_m, age_s, distance_m):
    """The normalised estimates ``(movement, delay, distance)``, each in [0, 1] and of the inputs' shape:
    amplitude / ``max_amplitude_m``, sensor age / ``max_delay_s``, distance / ``max_distance_m``, clipped
    (module docstring)."""
    return (jnp.clip(amplitude_m / config.max_amplitude_m, 0.0, 1.0),
            jnp.clip(age_s / config.max_delay_s, 0.0, 1.0),
            jnp.clip(distance_m / config.max_distance_m, 0.0, 1.0))


def init_perception(config: PerceptionConfig, valve_position_m, stamp_s=0.0) -> PerceptionState:
    """The filter at the start: the robot knows the valve ``(3,)`` [m] from a measurement stamped
    ``stamp_s`` [s] (the age counts from there); the movement window starts empty (estimate 0)."""
    valve = jnp.asarray(valve_position_m)
    if valve.shape != (3,):
        raise ValueError(f"valve_position_m must have shape (3,), got {valve.shape}")
    w = config.window_steps
    window = jnp.zeros((w, 3), valve.dtype)
    mask = jnp.zeros((w,), bool)
    return PerceptionState(last_stamp_s=jnp.asarray(stamp_s, valve.dtype), window_m=window, window_mask=mask,
                           movement=jnp.zeros((), valve.dtype), valve_estimate_m=valve)


def window_amplitude(window_m, window_mask):
    """sqrt(2) x RMS distance of the masked positions ``(W, 3)`` from their mean [m], and the count."""
    weight = window_mask.astype(window_m.dtype)
    count = jnp.sum(weight)
    safe = jnp.maximum(count, 1.0)
    mean = jnp.sum(weight[:, None] * window_m, axis=0) / safe
    deviation = (window_m - mean) * weight[:, None]
    mean_square = jnp.sum(jnp.square(deviation)) / safe
    positive = mean_square > 0
    rms = jnp.where(positive, jnp.sqrt(jnp.where(positive, mean_square, 1.0)), 0.0)
    return jnp.sqrt(2.0) * rms, count


def perceive(state: PerceptionState, measurement: Measurement, config: PerceptionConfig):
    """One period of the estimators (module docstring). Returns ``(new_state, percept)``."""
    m = measurement
    dtype = state.window_m.dtype
    received = jnp.asarray(m.received, bool)
    stamp = jnp.asarray(m.time_s, dtype) - jnp.asarray(m.latency_s, dtype)
    newer = received & (stamp >= state.last_stamp_s)  # a late packet never makes the information younger
    last = jnp.where(newer, stamp, state.last_stamp_s)
    age = jnp.maximum(jnp.asarray(m.time_s, dtype) - last, 0.0)
    valve = jnp.asarray(m.valve_position_m, dtype)
    window = jnp.concatenate([state.window_m[1:], valve[None]], axis=0)
    mask = jnp.concatenate([state.window_mask[1:], received[None]], axis=0)
    amplitude, count = window_amplitude(window, mask)
    valve_estimate = jnp.where(newer, valve, state.valve_estimate_m)
    distance = safe_norm(valve_estimate - jnp.asarray(m.end_effector_position_m, dtype))
    estimate, delay, distance = normalise(config, amplitude, age, distance)
    movement = jnp.where(count >= config.min_samples, estimate, state.movement)
    percept = Percept(
        movement=movement,
        delay=delay,
        distance=distance,
        force_level=force_level(m.force_n, m.torque_nm, config).astype(dtype),
        age_s=age,
    )
    new_state = PerceptionState(last_stamp_s=last, window_m=window, window_mask=mask, movement=movement,
                                valve_estimate_m=valve_estimate)
    return new_state, percept


def rfdm_inputs(percept: Percept, num_inputs: int):
    """The RFDM's input vector ``(..., n)``: RFDM-2 (movement, delay) or RFDM-3 (distance, movement,
    force level), in the rule bases' input order (:mod:`vjax.fuzzy.rfdm`)."""
    if num_inputs == 2:
        return jnp.stack([percept.movement, percept.delay], axis=-1)
    if num_inputs == 3:
        return jnp.stack([percept.distance, percept.movement, percept.force_level], axis=-1)
    raise ValueError(f"num_inputs must be 2 (RFDM-2) or 3 (RFDM-3), got {num_inputs}")


def perceive_sequence(measurements: Measurement, config: PerceptionConfig, state: PerceptionState | None = None):
    """:func:`perceive` scanned over a recording (every leaf with a leading axis T).

    Without ``state`` the filter starts (:func:`init_perception`) knowing the valve position of the
    first measurement, stamped ``time_s[0] - latency_s[0]``. Returns ``(final_state, percepts (T,))``.
    """
    check_instance("config", config, PerceptionConfig)
    check_instance("measurements", measurements, Measurement)
    n = check_shape("measurements.time_s", measurements.time_s, (None,), what="one time per sensor period")[0]
    for name, shape in (("received", (n,)), ("latency_s", (n,)), ("valve_position_m", (n, 3)),
                        ("end_effector_position_m", (n, 3)), ("force_n", (n, 3)), ("torque_nm", (n, 3))):
        check_array(f"measurements.{name}", getattr(measurements, name), shape)
    first_valve = jnp.asarray(measurements.valve_position_m)
    if state is None:
        stamp = jnp.asarray(measurements.time_s[0], first_valve.dtype) - jnp.asarray(measurements.latency_s[0],
                                                                                   first_valve.dtype)
        state = init_perception(config, first_valve[0], stamp)
    return jax.lax.scan(lambda s, m: perceive(s, m, config), state, measurements)


def _sequence(time_s, received, latency_s, valve_position_m, end_effector_position_m=None):
    n = check_array("time_s", time_s, (None,), what="one time per sensor period [s]")[0]
    check_shape("received", received, (n,), what="one flag per period")
    if jnp.ndim(latency_s):
        check_array("latency_s", latency_s, (n,), what="one latency per period [s]")
    if valve_position_m is not None:
        check_array("valve_position_m", valve_position_m, (n, 3), what="one measured valve position per period [m]")
    time_s = jnp.asarray(time_s)
    zeros3 = jnp.zeros((n, 3), time_s.dtype)
    return Measurement(
        time_s=time_s, received=jnp.asarray(received, bool), latency_s=jnp.broadcast_to(jnp.asarray(latency_s, time_s.dtype), (n,)),
        valve_position_m=zeros3 if valve_position_m is None else jnp.asarray(valve_position_m, time_s.dtype),
        end_effector_position_m=zeros3 if end_effector_position_m is None else jnp.asarray(end_effector_position_m),
        force_n=zeros3, torque_nm=zeros3,
    )


def sensor_age(time_s, received, latency_s, config: PerceptionConfig = PerceptionConfig()):
    """The sensor age [s] ``(T,)`` of a recording (times ``(T,)``, received ``(T,)`` bool, latencies
    ``(T,)`` or scalar [s]); the filter starts from a sample at ``time_s[0] - latency_s[0]``."""
    _, percepts = perceive_sequence(_sequence(time_s, received, latency_s, None), config)
    return percepts.age_s


def movement_estimate(valve_position_m, received, config: PerceptionConfig = PerceptionConfig()):
    """The normalised relative-movement input ``(T,)`` of measured valve positions ``(T, 3)`` [m]
    (meaningful where ``received (T,)``), one per sensor period of ``config.dt_s``."""
    check_array("valve_position_m", valve_position_m, (None, 3), what="one measured valve position per period [m]")
    valve = jnp.asarray(valve_position_m)
    time_s = jnp.arange(valve.shape[0], dtype=valve.dtype) * config.dt_s
    _, percepts = perceive_sequence(_sequence(time_s, received, 0.0, valve), config)
    return percepts.movement
