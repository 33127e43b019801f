"""Apprenticeship sessions: a simulated tuning session of the RFDM and the tutors who supervise it.

Ahmadzadeh, Kormushev & Caldwell (ICRA 2013) §VI and Kormushev et al., "Robot Learning for Persistent
Autonomy" §3.7: while the arm follows the reproduced reaching trajectory, one tutor oscillates the valve
in Cartesian directions at chosen times with different amplitudes and frequencies (emulating currents),
and another moves a slider in [-1, 1] (-1: retract at full speed, 0: wait, 1: approach at full speed).
Everything is recorded and the RFDM is tuned offline on it.

The simulation (all pure JAX, deterministic given a PRNG key, sampled every ``dt_s``):

* **Arm**: the end-effector follows a reaching trajectory that approaches the valve and backs off
  again (minimum-jerk profile of the distance between ``max_distance_m`` and ``min_distance_m``, one
  cycle every ``reach_period_s``), along a fixed approach direction.
* **Valve**: ``episodes_per_minute`` oscillation episodes (they may overlap), each with a start
  time, a duration, an amplitude in ``[0, 1.3 max_amplitude_m]`` (the estimate saturates), a
  frequency in ``frequency_range_hz`` and one Cartesian axis (x, y or z), under a smooth sin^2 envelope.
* **Sensor** (the Optitrack / camera of the papers): each sample is lost with ``drop_probability``, and
  ``dropouts_per_minute`` longer drop-outs of ``dropout_range_s`` remove whole intervals (half of them
  start inside an oscillation episode, so every combination of movement and delay is demonstrated);
  every received sample also carries a random latency in ``latency_range_s``.
* **Sensor delay input**: the age of the newest received measurement, (time since it arrived +
  its latency) / ``max_delay_s``, clipped to [0, 1].
* **Relative movement estimator** (the "frame of received data"): the robot knows its own
  end-effector position, so each received measurement of the valve relative to the end-effector gives
  a valve position; over the received samples of the last ``window_s`` seconds, the estimate is
  sqrt(2) x the RMS distance of those positions from their mean (the amplitude of a sinusoidal
  oscillation), divided by ``max_amplitude_m`` and clipped to [0, 1]. The arm's own planned motion
  therefore does not count as disturbance. With fewer than 3 samples in the window the previous
  estimate is held (during a drop-out the movement input freezes while the delay input grows).

Tutors:

* ``"human"``: a smooth policy of the *true* situation (true oscillation amplitude, true sensor age,
  and for RFDM-3 distance and force), with logistic switches, so it is not a TSK system; it acts after
  a reaction lag, its slider moves at most ``slider_rate_per_s`` and carries Gaussian noise.
* ``"tsk"``: a hidden reference TSK (same rules, other parameters,
  :func:`vjax.fuzzy.rfdm.rfdm2_hidden_reference`) applied, noise-free, to the recorded inputs, so that
  parameter recovery can be measured exactly.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.fuzzy import rfdm as rfdm_lib
from vjax.fuzzy.tsk import RuleBase, TSKParams, tsk_output
from vjax.io import atomic_open
from vjax.numerics import matmul

TUTORS = ("human", "tsk")


@dataclasses.dataclass(frozen=True)
class SessionConfig:
    """Static settings of a simulated apprenticeship session (SI units)."""

    duration_s: float = 60.0
    dt_s: float = 0.05
    episodes_per_minute: float = 12.0
    episode_duration_range_s: tuple[float, float] = (3.0, 8.0)
    max_amplitude_m: float = 0.1
    frequency_range_hz: tuple[float, float] = (0.5, 1.5)
    max_distance_m: float = 1.0
    min_distance_m: float = 0.02
    reach_period_s: float = 30.0
    drop_probability: float = 0.1
    dropouts_per_minute: float = 10.0
    dropout_range_s: tuple[float, float] = (0.2, 3.0)
    latency_range_s: tuple[float, float] = (0.03, 0.15)
    max_delay_s: float = 1.5
    window_s: float = 2.0
    reaction_lag_s: float = 0.25
    slider_rate_per_s: float = 4.0
    slider_noise: float = 0.02
    force_events_per_minute: float = 6.0

    def __post_init__(self):
        if not (self.duration_s > 0 and self.dt_s > 0 and self.duration_s >= 10 * self.dt_s):
            raise ValueError(f"need duration_s >= 10 dt_s > 0, got duration {self.duration_s}, dt {self.dt_s}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f"drop_probability must be in [0, 1), got {self.drop_probability}")
        if self.window_s < 2 * self.dt_s:
            raise ValueError(f"window_s must span at least 2 samples (>= {2 * self.dt_s} s), got {self.window_s}")
        for name in ("max_amplitude_m", "max_delay_s", "max_distance_m", "slider_rate_per_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def num_steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    def per_session(self, rate_per_minute: float) -> int:
        return max(1, int(round(rate_per_minute * self.duration_s / 60.0)))

    @property
    def num_episodes(self) -> int:
        return self.per_session(self.episodes_per_minute)

    @property
    def num_dropouts(self) -> int:
        return self.per_session(self.dropouts_per_minute)

    @property
    def num_force_events(self) -> int:
        return self.per_session(self.force_events_per_minute)

    @property
    def window_steps(self) -> int:
        return max(2, int(round(self.window_s / self.dt_s)))


@struct.dataclass
class TutorSession:
    """A recorded session: what the RFDM is tuned on.

    Attributes:
      time_s: ``(T,)``.
      inputs: ``(T, n)`` RFDM inputs in [0, 1] as the robot estimated them.
      command: ``(T,)`` the tutor's slider in [-1, 1].
      valve_position_m: ``(T, 3)`` true valve position.
      end_effector_position_m: ``(T, 3)``.
      received: ``(T,)`` whether a sensor sample arrived at that step.
      true_situation: ``(T, n)`` the noise-free situation the human tutor reacts to.
    """

    time_s: jax.Array
    inputs: jax.Array
    command: jax.Array
    valve_position_m: jax.Array
    end_effector_position_m: jax.Array
    received: jax.Array
    true_situation: jax.Array


def _smooth_step(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)  # minimum-jerk profile


def _reach_distance(t, config: SessionConfig):
    """Distance profile: approach from max to min distance and back, one cycle per reach period."""
    phase = jnp.mod(t / config.reach_period_s, 1.0)
    approach = _smooth_step(2 * phase)
    retreat = _smooth_step(2 * phase - 1)
    fraction = approach - retreat
    return config.max_distance_m - (config.max_distance_m - config.min_distance_m) * fraction


def _episodes(key, config: SessionConfig):
    """Random oscillation episodes: start, duration, amplitude, frequency, axis (``(E,)`` each)."""
    keys = jax.random.split(key, 5)
    e = config.num_episodes
    start = jax.random.uniform(keys[0], (e,), minval=0.0, maxval=config.duration_s)
    duration = jax.random.uniform(keys[1], (e,), minval=config.episode_duration_range_s[0],
                                  maxval=config.episode_duration_range_s[1])
    amplitude = 1.3 * config.max_amplitude_m * jax.random.uniform(keys[2], (e,))
    frequency = jax.random.uniform(keys[3], (e,), minval=config.frequency_range_hz[0],
                                   maxval=config.frequency_range_hz[1])
    axis = jax.random.randint(keys[4], (e,), 0, 3)
    return start, duration, amplitude, frequency, axis


def _valve_motion(t, episodes):
    """Valve displacement ``(T, 3)`` and true oscillation amplitude ``(T,)`` [m]."""
    start, duration, amplitude, frequency, axis = episodes
    local = (t[:, None] - start) / duration
    active = (local >= 0) & (local <= 1)
    envelope = jnp.where(active, jnp.sin(jnp.pi * jnp.clip(local, 0, 1)) ** 2, 0.0)
    wave = amplitude * envelope * jnp.sin(2 * jnp.pi * frequency * (t[:, None] - start))
    displacement = matmul(wave, jax.nn.one_hot(axis, 3))
    true_amplitude = jnp.sqrt(jnp.sum(jnp.square(amplitude * envelope), axis=-1))
    return displacement, true_amplitude


def _sensor(key, t, episodes, config: SessionConfig):
    """Which steps receive a sample ``(T,)`` and each sample's latency ``(T,)`` [s].

    Half of the drop-outs start at a random time, the other half inside a random oscillation episode
    (the experimenter provokes drop-outs during disturbances, so that every combination of movement
    and delay is demonstrated).
    """
    keys = jax.random.split(key, 6)
    n = t.shape[0]
    received = jax.random.uniform(keys[0], (n,)) >= config.drop_probability
    free_starts = jax.random.uniform(keys[1], (config.num_dropouts,), maxval=config.duration_s)
    episode = jax.random.randint(keys[4], (config.num_dropouts,), 0, config.num_episodes)
    episode_start, episode_duration = episodes[0][episode], episodes[1][episode]
    inside_starts = episode_start + episode_duration * jax.random.uniform(keys[5], (config.num_dropouts,))
    starts = jnp.where(jnp.arange(config.num_dropouts) % 2 == 0, free_starts, inside_starts)
    lengths = jax.random.uniform(keys[2], (config.num_dropouts,), minval=config.dropout_range_s[0],
                                 maxval=config.dropout_range_s[1])
    in_dropout = jnp.any((t[:, None] >= starts) & (t[:, None] < starts + lengths), axis=-1)
    received = received & ~in_dropout
    received = received.at[0].set(True)
    latency = jax.random.uniform(keys[3], (n,), minval=config.latency_range_s[0], maxval=config.latency_range_s[1])
    return received, latency


def sensor_age(t, received, latency, config: SessionConfig):
    """Age of the newest received measurement [s] at every step ``(T,)`` (the 'sensor delay')."""

    def step(last, inputs):
        time, got, lat = inputs
        last = jnp.where(got, time - lat, last)
        return last, time - last

    _, age = jax.lax.scan(step, t[0] - latency[0], (t, received, latency))
    return age


def relative_movement_estimate(valve_position_seen, received, config: SessionConfig):
    """The windowed oscillation-amplitude estimator (module docstring), normalised: ``(T,)`` in [0, 1].

    Args:
      valve_position_seen: ``(T, 3)`` valve positions reconstructed from the received relative
        measurements and the known end-effector position [m] (meaningful where ``received``).
      received: ``(T,)`` bool, which samples exist.
    """
    n, w = valve_position_seen.shape[0], config.window_steps
    index = jnp.arange(n)[:, None] - jnp.arange(w)[None, ::-1]  # (T, W), oldest first
    clipped = jnp.clip(index, 0, n - 1)
    mask = ((index >= 0) & received[clipped]).astype(valve_position_seen.dtype)
    y = valve_position_seen[clipped]  # (T, W, 3)
    count = mask.sum(-1)
    safe = jnp.maximum(count, 1.0)
    mean = (mask[..., None] * y).sum(1) / safe[:, None]
    deviation = (y - mean[:, None, :]) * mask[..., None]
    rms = jnp.sqrt((deviation**2).sum((1, 2)) / safe)
    estimate = jnp.clip(jnp.sqrt(2.0) * rms / config.max_amplitude_m, 0.0, 1.0)
    enough = count >= 3

    def hold(previous, inputs):
        value, ok = inputs
        current = jnp.where(ok, value, previous)
        return current, current

    _, held = jax.lax.scan(hold, jnp.zeros((), estimate.dtype), (estimate, enough))
    return held


def _logistic(x, centre, scale):
    return jax.nn.sigmoid((x - centre) / scale)


def human_policy_2(movement, delay):
    """The simulated human's intent for RFDM-2 from the true situation (both in [0, 1]) -> [-1, 1].

    Approach when the valve is calm, stop at medium oscillation, retract at big oscillation; when the
    sensor is stale, slow down and finally back off. Not a TSK system: logistic switches.
    """
    calm = 1.0 - _logistic(movement, 0.22, 0.05)
    wild = _logistic(movement, 0.62, 0.06)
    intent = calm - wild
    stale = _logistic(delay, 0.6, 0.07)
    return jnp.clip(intent - stale * (intent + 0.7), -1.0, 1.0)


def human_policy_3(distance, movement, gamma):
    """The simulated human's intent for RFDM-3 (distance, movement, force level in [0, 1]) -> [-1, 1].

    Far away keep approaching unless the oscillation is big; near the valve react to small oscillations;
    a rising force retracts.
    """
    threshold = 0.12 + 0.5 * distance
    calm = 1.0 - _logistic(movement, threshold, 0.05)
    wild = _logistic(movement, threshold + 0.3, 0.06)
    intent = calm - wild
    pushed = _logistic(gamma, 0.45, 0.08)
    return jnp.clip(intent - pushed * (intent + 1.0), -1.0, 1.0)


def _lag_rate_limit_noise(key, intent, config: SessionConfig):
    """Reaction lag, slider rate limit and noise applied to the human's intent ``(T,)``."""
    lag = int(round(config.reaction_lag_s / config.dt_s))
    lagged = jnp.concatenate([jnp.full((lag,), intent[0]), intent[: intent.shape[0] - lag]]) if lag else intent
    max_step = config.slider_rate_per_s * config.dt_s

    def step(slider, target):
        slider = slider + jnp.clip(target - slider, -max_step, max_step)
        return slider, slider

    _, slider = jax.lax.scan(step, lagged[0], lagged)
    noisy = slider + config.slider_noise * jax.random.normal(key, slider.shape, slider.dtype)
    return jnp.clip(noisy, -1.0, 1.0)


def _force_level(key, t, true_distance, true_amplitude, config: SessionConfig):
    """Force/torque level gamma ``(T,)`` (chapter eq. 3): contact near the valve plus collision events."""
    keys = jax.random.split(key, 3)
    contact = jnp.clip(1.0 - true_distance / 0.15, 0.0, 1.0)
    force_n = 30.0 * contact * (0.2 + 4.0 * true_amplitude / config.max_amplitude_m)
    starts = jax.random.uniform(keys[0], (config.num_force_events,), maxval=config.duration_s)
    heights = jax.random.uniform(keys[1], (config.num_force_events,), minval=5.0, maxval=40.0)
    widths = jax.random.uniform(keys[2], (config.num_force_events,), minval=0.5, maxval=2.0)
    events = jnp.sum(heights * jnp.exp(-jnp.square((t[:, None] - starts) / widths)), axis=-1)
    torque_nm = 0.02 * force_n
    vector = jnp.stack([force_n + events, jnp.zeros_like(t), jnp.zeros_like(t)], axis=-1)
    torque = jnp.stack([jnp.zeros_like(t), jnp.zeros_like(t), torque_nm], axis=-1)
    return rfdm_lib.force_torque_level(vector, torque)


def simulate_session(key, config: SessionConfig, tutor: str = "human", num_inputs: int = 2,
                     reference: TSKParams | None = None, rules: RuleBase | None = None) -> TutorSession:
    """Simulate one apprenticeship session.

    Args:
      key: PRNG key; the session is a deterministic function of it.
      config: static session settings.
      tutor: ``"human"`` or ``"tsk"``.
      num_inputs: 2 (RFDM-2: movement, delay) or 3 (RFDM-3: distance, movement, force level).
      reference / rules: the hidden TSK tutor (defaults: the RFDM's hidden reference and rule base).
    Returns:
      a :class:`TutorSession` with ``T = config.num_steps`` samples.
    """
    if tutor not in TUTORS:
        raise ValueError(f"unknown tutor {tutor!r}; expected one of {TUTORS}")
    if num_inputs not in (2, 3):
        raise ValueError(f"num_inputs must be 2 (RFDM-2) or 3 (RFDM-3), got {num_inputs}")
    if reference is None:
        reference = rfdm_lib.rfdm2_hidden_reference() if num_inputs == 2 else rfdm_lib.rfdm3_hidden_reference()
    if rules is None:
        rules = rfdm_lib.RFDM2_RULES if num_inputs == 2 else rfdm_lib.RFDM3_RULES
    if rules.num_inputs != num_inputs:
        raise ValueError(f"the reference rule base has {rules.num_inputs} inputs, the session {num_inputs}")
    return _simulate_session(key, config, tutor, num_inputs, reference, rules)


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 5))
def _simulate_session(key, config, tutor, num_inputs, reference, rules):
    keys = jax.random.split(key, 5)
    t = jnp.arange(config.num_steps) * config.dt_s
    approach_direction = jnp.array([1.0, 0.0, 0.0])
    valve_nominal = jnp.zeros(3)
    distance = _reach_distance(t, config)
    end_effector = valve_nominal - distance[:, None] * approach_direction
    episodes = _episodes(keys[0], config)
    displacement, true_amplitude = _valve_motion(t, episodes)
    valve = valve_nominal + displacement
    received, latency = _sensor(keys[1], t, episodes, config)
    age = sensor_age(t, received, latency, config)
    delay = jnp.clip(age / config.max_delay_s, 0.0, 1.0)
    # the measured relative position: the valve seen `latency` earlier, minus the arm now
    lag_steps = jnp.round(latency / config.dt_s).astype(jnp.int32)
    seen_index = jnp.clip(jnp.arange(t.shape[0]) - lag_steps, 0, t.shape[0] - 1)
    relative = valve[seen_index] - end_effector  # what the sensor reports
    movement = relative_movement_estimate(relative + end_effector, received, config)
    true_movement = jnp.clip(true_amplitude / config.max_amplitude_m, 0.0, 1.0)
    if num_inputs == 2:
        inputs = jnp.stack([movement, delay], axis=-1)
        true_situation = jnp.stack([true_movement, delay], axis=-1)
        intent = human_policy_2(true_movement, delay)
    else:
        true_distance = jnp.linalg.norm(valve - end_effector, axis=-1)
        gamma = _force_level(keys[2], t, true_distance, true_amplitude, config)
        distance_input = jnp.clip(true_distance / config.max_distance_m, 0.0, 1.0)
        inputs = jnp.stack([distance_input, movement, gamma], axis=-1)
        true_situation = jnp.stack([distance_input, true_movement, gamma], axis=-1)
        intent = human_policy_3(distance_input, true_movement, gamma)
    if tutor == "human":
        command = _lag_rate_limit_noise(keys[3], intent, config)
    else:
        command = tsk_output(reference, rules, inputs)
    return TutorSession(
        time_s=t, inputs=inputs, command=command, valve_position_m=valve, end_effector_position_m=end_effector,
        received=received, true_situation=true_situation,
    )


def validate_session(session: TutorSession) -> None:
    """Raise ``ValueError`` for inconsistent shapes or non-finite recorded data."""
    inputs, command, time = (np.asarray(a) for a in (session.inputs, session.command, session.time_s))
    if inputs.ndim != 2 or command.shape != (inputs.shape[0],) or time.shape != command.shape:
        raise ValueError(
            f"a session needs inputs (T, n), command (T,) and time (T,); got {inputs.shape}, {command.shape}, "
            f"{time.shape}"
        )
    for name, a in (("inputs", inputs), ("command", command), ("time_s", time)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"session {name} contain NaN or inf; expected finite recorded data")


def save_session(path, session: TutorSession) -> None:
    """Write a session to ``path`` (.npz) atomically (temporary file, then rename)."""
    validate_session(session)
    with atomic_open(path, "wb") as f:
        np.savez(f, **{k: np.asarray(v) for k, v in dataclasses.asdict(session).items()})


def load_session(path) -> TutorSession:
    """Read a session written by :func:`save_session` (or any npz with the same keys)."""
    with np.load(path) as data:
        fields = [f.name for f in dataclasses.fields(TutorSession)]
        missing = [f for f in fields if f not in data]
        if missing:
            raise ValueError(f"{path}: not a tutor session, missing arrays {missing}")
        session = TutorSession(**{f: jnp.asarray(data[f]) for f in fields})
    validate_session(session)
    return session
