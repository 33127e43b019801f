"""The 2013 valve-reaching experiment as a closed loop: a DMP reproduction whose phase rate and direction
are the decision on the robot's perceived inputs, while the valve oscillates.

Ahmadzadeh, Kormushev & Caldwell (ICRA 2013) §III: the middle layer "reacts to the relative movement
between the AUV and the valve dynamically and alters the generated trajectory in the lower layer"; §VI:
while the arm follows the reproduced trajectory a tutor oscillates the valve "in different Cartesian
directions in specific times" and the decision (the tutor's slider while recording, the tuned RFDM
after tuning) says how fast, and in which direction, the arm moves along the trajectory. Kormushev et
al., "Robot Learning for Persistent Autonomy" §3.5: the decision reverses the implicit time, so the arm
retracts along the learned path and resumes (Fig. 5); §3.7: the 3-input RFDM adds distance and force.

Where the layers meet (all pure functions of arrays):

* layer 1, :mod:`vjax.dmp`: the reaching skill (a DMP fitted to demonstrations, :func:`reaching_skill`)
  stepped by :func:`vjax.dmp.rollout.step`, phase rate s' = -alpha r s with r the decision;
* layer 2, :mod:`vjax.perception` (the robot's estimates of the valve's movement, the sensor age,
  the distance and the force level) feeding a policy (a pytree with ``init`` and ``act``, below):
  :class:`RFDMPolicy` (the TSK of :mod:`vjax.fuzzy`), :class:`ConstantPolicy` (r = 1 is "no RFDM"),
  :class:`SequencePolicy` (a scripted r), :class:`SwitchPolicy` (one of several, chosen by a traced
  index, so that many decision makers run as one compiled program) or a tutor of :mod:`vjax.tutor`;
* layer 3 (:mod:`vjax.tutor` records sessions of this loop with a tutor's slider as the decision;
  :mod:`vjax.apprenticeship` is the tuning objective) is built on top and not imported here.

The world (valve frame: valve nominally at the origin, the arm approaches along +x from x < 0), sampled
every ``dt_s`` from a PRNG key by :func:`sample_world`, or scripted by :func:`scripted_world`:

* **valve**: ``episodes_per_minute`` oscillation episodes (they may overlap), each with a start, a
  duration, an amplitude in [0, ``episode_amplitude_factor`` (1.3) x ``max_amplitude_m``] (the movement
  estimate saturates), a frequency
  in ``frequency_range_hz`` and one Cartesian axis, under a sin^2 envelope; the valve velocity is the
  exact time derivative (``jax.jvp``);
* **sensor**: each sample lost with ``drop_probability``, ``dropouts_per_minute`` drop-outs of
  ``dropout_range_s`` (half of them start inside an oscillation episode), a latency per sample in
  ``latency_range_s`` (the sample shows the valve that much earlier) and ``sensor_noise_m`` Gaussian noise;
* **force** (RFDM-3): touching the valve, contact = 1 - distance / ``contact_range_m`` (0.05 m, the
  T-bar handle) clipped to [0, 1], gives a force of ``contact_force_n`` (30 N) x contact x
  (``contact_still_factor`` (0.2) + ``contact_oscillation_gain`` (4) x amplitude / ``max_amplitude_m``)
  (pressing on a still valve, much more on an oscillating one) and a torque about z of
  ``contact_torque_arm_m`` (0.02 m) x that force; plus ``force_events_per_minute`` collisions with other
  objects: Gaussian pulses exp(-((t - start) / width)^2) of a height uniform in
  ``force_event_range_n`` (5-40 N) and a width uniform in ``force_event_width_range_s`` (0.5-2 s).

Each period the robot perceives (:func:`vjax.perception.perceive`), the policy decides r in [-1, 1],
and the DMP integrates ``dmp_substeps`` semi-implicit Euler steps of ``dt_s / dmp_substeps`` under that
r (zero-order hold). A small mode machine follows the task: APPROACH (r = the policy's decision)
until the valve is **reached**: the phase is at its end, the end-effector is within
``reach_tolerance_m`` of the valve and the valve moves slower than ``moving_speed_mps`` (it can be
grasped); then HOLD (r = 0, grasped). With ``repeat`` (recorded sessions) the arm holds for ``hold_s``,
RETRACTs along the path at full speed (r = -1, the chapter's retraction after the task) until the phase
is back at 1, and approaches again.

**Collision** (documented definition): during APPROACH, the end-effector is within
``contact_radius_m`` (0.05 m: inside the T-bar handle's reach) of the valve while the valve moves faster
than ``moving_speed_mps`` (0.1 m/s, the peak speed of a 1.6 cm oscillation at 1 Hz: slower motion is
a touch the gripper absorbs, and is also slow enough to grasp). :func:`loop_metrics` reports the time
spent in collision, whether a collision happened, the smallest end-effector-valve distance while the
valve was moving, and the time to reach.

The rollout is one ``lax.scan``; under :class:`RFDMPolicy` it is differentiable w.r.t. the RFDM's
parameters (away from the mode switches and the phase clamps, which are piecewise constant).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax import perception
from vjax.dmp.model import DMPConfig, DMPModel
from vjax.dmp.rollout import RolloutConfig, RolloutState, Trajectory, implicit_time, initial_state, validate_model
from vjax.dmp.rollout import step as dmp_step
from vjax.fuzzy import rfdm as rfdm_lib
from vjax.fuzzy.tsk import RuleBase, TSKParams, tsk_output
from vjax.numerics import matmul
from vjax.validation import check_choice, check_key, check_real, check_shape

APPROACH, HOLD, RETRACT = 0, 1, 2
MODE_NAMES = ("approach", "hold", "retract")


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Static settings of the closed loop and its world (SI units; module docstring).

    The world's force model (RFDM-3; module docstring), all [GUESS]es of this reimplementation (the papers
    give no numbers):

    Attributes:
      episode_amplitude_factor: episode amplitudes are uniform in [0, this x ``max_amplitude_m``] [-].
      force_event_range_n: (low, high) height of a collision pulse with another object [N].
      force_event_width_range_s: (low, high) width of a collision pulse [s].
      contact_force_n: the wrist force at full contact with the valve, before the movement factor [N].
      contact_still_factor: the movement factor on a still valve (pressing on it) [-].
      contact_oscillation_gain: what the movement factor gains per unit amplitude / ``max_amplitude_m`` [-].
      contact_torque_arm_m: the torque about z is this lever arm x the contact force [m].
    """

    duration_s: float = 40.0
    dt_s: float = 0.05
    dmp_substeps: int = 5
    num_inputs: int = 2
    episodes_per_minute: float = 12.0
    episode_duration_range_s: tuple[float, float] = (3.0, 8.0)
    max_amplitude_m: float = 0.1
    frequency_range_hz: tuple[float, float] = (0.5, 1.5)
    drop_probability: float = 0.1
    dropouts_per_minute: float = 10.0
    dropout_range_s: tuple[float, float] = (0.2, 3.0)
    latency_range_s: tuple[float, float] = (0.03, 0.15)
    sensor_noise_m: float = 0.001
    window_s: float = 2.0
    max_delay_s: float = 1.5
    max_distance_m: float = 1.0
    force_events_per_minute: float = 6.0
    contact_range_m: float = 0.05
    start_centre_m: tuple[float, float, float] = (-0.6, 0.0, 0.0)
    start_half_range_m: tuple[float, float, float] = (0.15, 0.25, 0.2)
    reach_tolerance_m: float = 0.02
    contact_radius_m: float = 0.05
    moving_speed_mps: float = 0.1
    hold_s: float = 2.0
    repeat: bool = False
    episode_amplitude_factor: float = 1.3
    force_event_range_n: tuple[float, float] = (5.0, 40.0)
    force_event_width_range_s: tuple[float, float] = (0.5, 2.0)
    contact_force_n: float = 30.0
    contact_still_factor: float = 0.2
    contact_oscillation_gain: float = 4.0
    contact_torque_arm_m: float = 0.02

    def __post_init__(self):
        check_real("dt_s", self.dt_s, 0.0, lo_open=True, what="the control period [s]")
        check_real("duration_s", self.duration_s, 10 * self.dt_s, what="at least 10 periods dt_s [s]")
        if int(self.dmp_substeps) < 1:
            raise ValueError(f"dmp_substeps: expected an integer >= 1, got {self.dmp_substeps}")
        check_choice("num_inputs", self.num_inputs, (2, 3), "RFDM-2 or RFDM-3")
        check_real("drop_probability", self.drop_probability, 0.0, 1.0, hi_open=True)
        for name in ("episode_duration_range_s", "frequency_range_hz", "dropout_range_s", "latency_range_s",
                     "force_event_range_n", "force_event_width_range_s"):
            check_shape(name, getattr(self, name), (2,), "a range (low, high)")
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"{name}: expected a range 0 <= low <= high, got {getattr(self, name)}")
        for name in ("episode_duration_range_s", "force_event_width_range_s"):
            check_real(name, getattr(self, name)[0], 0.0, lo_open=True, what="the shortest duration [s]")
        for name in ("max_amplitude_m", "max_delay_s", "max_distance_m", "contact_range_m", "reach_tolerance_m",
                     "contact_radius_m", "moving_speed_mps"):
            check_real(name, getattr(self, name), 0.0, lo_open=True)
        for name in ("episodes_per_minute", "dropouts_per_minute", "force_events_per_minute", "sensor_noise_m",
                     "hold_s", "episode_amplitude_factor", "contact_force_n", "contact_still_factor",
                     "contact_oscillation_gain", "contact_torque_arm_m"):
            check_real(name, getattr(self, name), 0.0)
        if self.latency_range_s[1] >= self.duration_s:
            raise ValueError(f"latency_range_s: expected latencies shorter than duration_s = {self.duration_s} s, got "
                             f"{self.latency_range_s}")
        self.perception  # noqa: B018  (validates the window)

    @property
    def num_steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    def per_session(self, rate_per_minute: float) -> int:
        """How many events of a rate [1/min] fall in the duration (at least 1; 0 for a zero rate)."""
        return 0 if rate_per_minute == 0 else max(1, int(round(rate_per_minute * self.duration_s / 60.0)))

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
    def perception(self) -> perception.PerceptionConfig:
        return perception.PerceptionConfig(dt_s=self.dt_s, window_s=self.window_s,
                                           max_amplitude_m=self.max_amplitude_m, max_delay_s=self.max_delay_s,
                                           max_distance_m=self.max_distance_m)

    @property
    def dmp_rollout(self) -> RolloutConfig:
        return RolloutConfig(num_steps=1, dt=self.dt_s / self.dmp_substeps)


@struct.dataclass
class Episodes:
    """Valve oscillation episodes ``(E,)`` each: start [s], duration [s], amplitude [m], frequency [Hz],
    axis (0, 1, 2 = x, y, z)."""

    start_s: jax.Array
    duration_s: jax.Array
    amplitude_m: jax.Array
    frequency_hz: jax.Array
    axis: jax.Array


@struct.dataclass
class World:
    """The exogenous signals of one run, sampled every ``dt_s`` (``T = num_steps``).

    Attributes:
      time_s: ``(T,)``.
      valve_position_m / valve_velocity_mps: ``(T, 3)`` true valve position and velocity.
      amplitude_m: ``(T,)`` true oscillation amplitude (norm over the active episodes' envelopes).
      received: ``(T,)`` whether a sensor sample arrived; latency_s: ``(T,)`` its latency.
      measured_valve_m: ``(T, 3)`` the valve position each sample shows (delayed by its latency, noisy).
      event_force_n: ``(T,)`` force of collisions with other objects [N].
      start_position_m: ``(3,)`` where the end-effector starts.
    """

    time_s: jax.Array
    valve_position_m: jax.Array
    valve_velocity_mps: jax.Array
    amplitude_m: jax.Array
    received: jax.Array
    latency_s: jax.Array
    measured_valve_m: jax.Array
    event_force_n: jax.Array
    start_position_m: jax.Array


# --- policies ------------------------------------------------------------------------------------------
# A policy is a pytree with ``init(num_inputs, dtype) -> state`` and
# ``act(state, inputs (n,), index, noise (noise_dims,)) -> (state, decision (), info)``. ``noise`` are
# standard normal numbers the loop draws for it up front (``noise_dims``, default 0: one random draw per
# run instead of one per step, which compiles much faster); ``info`` is a fixed pytree that the loop
# records every step (e.g. a tutor's noise-free command).


@struct.dataclass
class ConstantPolicy:
    """r = ``value`` every step; ``ConstantPolicy(1.0)`` is the arm without an RFDM."""

    value: float = 1.0

    def init(self, num_inputs, dtype):
        return ()

    def act(self, state, inputs, index, noise):
        return state, jnp.asarray(self.value, inputs.dtype) * jnp.ones((), inputs.dtype), ()


@struct.dataclass
class SequencePolicy:
    """r = ``decisions[index]`` (a scripted decision signal ``(T,)``)."""

    decisions: jax.Array

    def init(self, num_inputs, dtype):
        return ()

    def act(self, state, inputs, index, noise):
        return state, jnp.asarray(self.decisions, inputs.dtype)[index], ()


@struct.dataclass
class RFDMPolicy:
    """The RFDM: r = f_RFDM(perceived inputs) (eq. 2 of the 2013 paper, :func:`vjax.fuzzy.tsk_output`)."""

    params: TSKParams
    rules: RuleBase = struct.field(pytree_node=False, default=rfdm_lib.RFDM2_RULES)

    def init(self, num_inputs, dtype):
        return ()

    def act(self, state, inputs, index, noise):
        params = jax.tree.map(lambda a: jnp.asarray(a, inputs.dtype), self.params)
        return state, tsk_output(params, self.rules, inputs), ()


@struct.dataclass
class SwitchPolicy:
    """One of several policies, chosen by a traced ``index``: every member acts each period (same
    inputs, the first ``noise_dims`` noise numbers each) and the decision is member ``index``'s. So
    ``vmap`` over ``index`` (and the members' parameters) runs different decision makers, e.g. a tutor,
    tuned RFDMs and no RFDM, as one compiled program. ``info`` is the tuple of the members' infos."""

    members: tuple
    index: Any = 0

    @property
    def noise_dims(self) -> int:
        return max([int(getattr(m, "noise_dims", 0)) for m in self.members] + [0])

    def init(self, num_inputs, dtype):
        return tuple(m.init(num_inputs, dtype) for m in self.members)

    def act(self, state, inputs, index, noise):
        states, decisions, infos = [], [], []
        for member, member_state in zip(self.members, state):
            member_noise = noise[: int(getattr(member, "noise_dims", 0))]
            member_state, decision, info = member.act(member_state, inputs, index, member_noise)
            states.append(member_state)
            decisions.append(jnp.asarray(decision, inputs.dtype))
            infos.append(info)
        return tuple(states), jnp.stack(decisions)[self.index], tuple(infos)


def default_rules(num_inputs: int) -> RuleBase:
    return rfdm_lib.RFDM2_RULES if num_inputs == 2 else rfdm_lib.RFDM3_RULES


def as_policy(policy, num_inputs: int):
    """``None`` -> no RFDM (r = 1); :class:`TSKParams` -> :class:`RFDMPolicy` with the paper's rule base for
    ``num_inputs``; anything with ``init`` and ``act`` is returned as it is."""
    if policy is None:
        return ConstantPolicy(1.0)
    if isinstance(policy, TSKParams):
        rules = default_rules(num_inputs)
        if len(policy.centres) != rules.num_inputs:
            raise ValueError(f"the RFDM parameters have {len(policy.centres)} inputs, the loop's config "
                             f"{num_inputs}")
        return RFDMPolicy(policy, rules)
    if not (callable(getattr(policy, "init", None)) and callable(getattr(policy, "act", None))):
        raise TypeError(f"policy must be None, TSKParams or an object with init() and act(), got {type(policy).__name__}")
    if isinstance(policy, RFDMPolicy) and policy.rules.num_inputs != num_inputs:
        raise ValueError(f"the RFDM's rule base has {policy.rules.num_inputs} inputs, the loop's config {num_inputs}")
    return policy


# --- the world -----------------------------------------------------------------------------------------


def reaching_skill(seed: int = 0, num_demos: int = 6, dtype=None) -> DMPModel:
    """The valve-reaching skill: a DMP (K = 20, K^P in [20, 200]) fitted to ``num_demos`` synthetic
    demonstrations of :func:`vjax.data.demonstrations.valve_reaching_demonstrations` (3-D, valve frame),
    as in ``experiments/dmp_reaching.py``."""
    from vjax.data.demonstrations import valve_reaching_demonstrations
    from vjax.dmp.model import fit_dmp

    with jax.ensure_compile_time_eval():
        times, positions = valve_reaching_demonstrations(jax.random.key(seed), num_demos=num_demos, num_dofs=3)
        model = fit_dmp(times, positions, DMPConfig(num_gaussians=20, kp_min=20.0, kp_max=200.0))
        if dtype is not None:
            model = jax.tree.map(lambda a: jnp.asarray(a, dtype), model)
    return model


def _uniform_blocks(key, sizes):
    """One uniform draw split into blocks of the given sizes (one threefry call compiles much faster than many)."""
    u = jax.random.uniform(key, (sum(sizes),))
    return jnp.split(u, np.cumsum(sizes)[:-1])


def _standard_normal(u):
    """Box-Muller: standard normal numbers ``(..., m)`` from uniforms in [0, 1) ``(..., 2 m)``."""
    u1, u2 = jnp.split(u, 2, axis=-1)
    return jnp.sqrt(-2.0 * jnp.log1p(-u1)) * jnp.cos(2.0 * jnp.pi * u2)


def _episode_sizes(config: WorldConfig):
    return (max(config.num_episodes, 1),) * 5


def _episodes_from_uniforms(u, config: WorldConfig) -> Episodes:
    u_start, u_duration, u_amplitude, u_frequency, u_axis = u
    low, high = config.episode_duration_range_s
    f_low, f_high = config.frequency_range_hz
    amplitude = config.episode_amplitude_factor * config.max_amplitude_m * u_amplitude
    if config.num_episodes == 0:
        amplitude = jnp.zeros_like(amplitude)
    return Episodes(start_s=config.duration_s * u_start, duration_s=low + (high - low) * u_duration,
                    amplitude_m=amplitude, frequency_hz=f_low + (f_high - f_low) * u_frequency,
                    axis=jnp.minimum(jnp.floor(3 * u_axis), 2).astype(jnp.int32))


def sample_episodes(key, config: WorldConfig) -> Episodes:
    """``num_episodes`` random oscillation episodes (module docstring)."""
    return _episodes_from_uniforms(_uniform_blocks(key, _episode_sizes(config)), config)


def valve_displacement(t, episodes: Episodes):
    """Valve displacement ``(T, 3)`` [m] and true oscillation amplitude ``(T,)`` [m] at times ``t (T,)``."""
    local = (t[:, None] - episodes.start_s) / episodes.duration_s
    active = (local >= 0) & (local <= 1)
    envelope = jnp.where(active, jnp.sin(jnp.pi * jnp.clip(local, 0, 1)) ** 2, 0.0)
    wave = episodes.amplitude_m * envelope * jnp.sin(2 * jnp.pi * episodes.frequency_hz * (t[:, None] - episodes.start_s))
    displacement = matmul(wave, jax.nn.one_hot(episodes.axis, 3, dtype=wave.dtype))
    amplitude = jnp.sqrt(jnp.sum(jnp.square(episodes.amplitude_m * envelope), axis=-1))
    return displacement, amplitude


def _sensor_sizes(config: WorldConfig):
    n, d = config.num_steps, max(config.num_dropouts, 1)
    return (n, n, d, d, d, d)


def _sensor(u, t, episodes: Episodes, config: WorldConfig):
    """Which periods receive a sample ``(T,)`` and each sample's latency ``(T,)`` [s], from uniform
    blocks ``u``. Half of the drop-outs start at a random time, the other half inside a random
    oscillation episode (the experimenter provokes drop-outs during disturbances, so every combination
    of movement and delay is demonstrated)."""
    u_drop, u_latency, u_free, u_episode, u_inside, u_length = u
    d = u_free.shape[0]
    received = u_drop >= config.drop_probability
    if config.num_dropouts:
        count = episodes.start_s.shape[0]
        episode = jnp.minimum(jnp.floor(u_episode * count), count - 1).astype(jnp.int32)
        inside = episodes.start_s[episode] + episodes.duration_s[episode] * u_inside
        starts = jnp.where(jnp.arange(d) % 2 == 0, config.duration_s * u_free, inside)
        low, high = config.dropout_range_s
        lengths = low + (high - low) * u_length
        received = received & ~jnp.any((t[:, None] >= starts) & (t[:, None] < starts + lengths), axis=-1)
    received = received.at[0].set(True)
    low, high = config.latency_range_s
    return received, low + (high - low) * u_latency


def _event_sizes(config: WorldConfig):
    return (max(config.num_force_events, 1),) * 3


def _event_force(u, t, config: WorldConfig):
    """Collisions with other objects: ``num_force_events`` Gaussian force pulses [N] ``(T,)``."""
    if not config.num_force_events:
        return jnp.zeros_like(t)
    u_start, u_height, u_width = u
    (h_low, h_high), (w_low, w_high) = config.force_event_range_n, config.force_event_width_range_s
    starts = config.duration_s * u_start
    heights, widths = h_low + (h_high - h_low) * u_height, w_low + (w_high - w_low) * u_width
    return jnp.sum(heights * jnp.exp(-jnp.square((t[:, None] - starts) / widths)), axis=-1)


def world_from_parts(config: WorldConfig, episodes: Episodes, start_position_m, received=None, latency_s=None,
                     event_force_n=None, sensor_noise=None) -> World:
    """Assemble a :class:`World` from its parts (``None``: every sample arrives with no latency, no force
    events, no sensor noise; ``sensor_noise``: standard normal ``(T, 3)``, scaled by ``sensor_noise_m``).
    Pure and jittable with ``config`` static."""
    t = jnp.arange(config.num_steps) * config.dt_s
    displacement, amplitude = valve_displacement(t, episodes)
    velocity = jax.jvp(lambda time: valve_displacement(time, episodes)[0], (t,), (jnp.ones_like(t),))[1]
    received = jnp.ones(t.shape, bool) if received is None else jnp.asarray(received, bool)
    latency = jnp.zeros_like(t) if latency_s is None else jnp.asarray(latency_s, t.dtype)
    lag_steps = jnp.round(latency / config.dt_s).astype(jnp.int32)
    seen = jnp.clip(jnp.arange(t.shape[0]) - lag_steps, 0, t.shape[0] - 1)
    measured = displacement[seen]
    if sensor_noise is not None and config.sensor_noise_m > 0:
        measured = measured + config.sensor_noise_m * jnp.asarray(sensor_noise, measured.dtype)
    return World(
        time_s=t, valve_position_m=displacement, valve_velocity_mps=velocity, amplitude_m=amplitude,
        received=received, latency_s=latency, measured_valve_m=measured,
        event_force_n=jnp.zeros_like(t) if event_force_n is None else jnp.asarray(event_force_n, t.dtype),
        start_position_m=jnp.asarray(start_position_m, t.dtype),
    )


def _sample_world(key, config: WorldConfig) -> World:
    sizes = (_episode_sizes(config), _sensor_sizes(config), (3,), _event_sizes(config), (6 * config.num_steps,))
    blocks = _uniform_blocks(key, [n for group in sizes for n in group])
    groups, i = [], 0
    for group in sizes:
        groups.append(blocks[i:i + len(group)])
        i += len(group)
    episodes = _episodes_from_uniforms(groups[0], config)
    t = jnp.arange(config.num_steps) * config.dt_s
    received, latency = _sensor(groups[1], t, episodes, config)
    half = jnp.asarray(config.start_half_range_m)
    start = jnp.asarray(config.start_centre_m) + half * (2.0 * groups[2][0] - 1.0)
    noise = _standard_normal(groups[4][0].reshape(config.num_steps, 6))
    return world_from_parts(config, episodes, start, received, latency, _event_force(groups[3], t, config), noise)


def sample_world(key, config: WorldConfig) -> World:
    """The world of one run, a deterministic function of ``key`` (module docstring); ``vmap`` over keys."""
    _check_config(config)
    return _sample_world(key, config)


def scripted_world(config: WorldConfig, episodes, start_position_m=None) -> World:
    """A deterministic world with the given oscillation episodes (a list of ``(start_s, duration_s,
    amplitude_m, frequency_hz, axis)``), every sensor sample received, no latency, noise or force
    events: the tutor oscillating the valve "in specific times" (2013 §VI)."""
    _check_config(config)
    rows = np.asarray(episodes, dtype=float).reshape(-1, 5)
    if rows.shape[0] == 0:
        rows = np.zeros((1, 5))
        rows[0, 1] = 1.0
    if (not np.all(np.isfinite(rows)) or np.any(rows[:, 1] <= 0) or np.any(rows[:, 2] < 0) or np.any(rows[:, 3] < 0)
            or not np.all(np.isin(rows[:, 4], (0, 1, 2)))):
        raise ValueError("episodes: expected finite (start_s, duration_s > 0, amplitude_m >= 0, frequency_hz >= 0, "
                         f"axis in {{0, 1, 2}}) rows, got {rows.tolist()}")
    start = np.asarray(config.start_centre_m if start_position_m is None else start_position_m, dtype=float)
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start_position_m must be a finite (3,) position, got {start}")
    dtype = jnp.zeros(()).dtype
    parts = Episodes(*(jnp.asarray(rows[:, i], dtype) for i in range(4)), jnp.asarray(rows[:, 4], jnp.int32))
    return world_from_parts(config, parts, start)


# --- the loop ------------------------------------------------------------------------------------------


@struct.dataclass
class ClosedLoop:
    """One closed-loop run (``T = num_steps`` periods; row k is the period starting at ``time_s[k]``).

    Attributes:
      time_s: ``(T,)``.
      end_effector_m: ``(T, 3)`` end-effector at ``time_s`` (before the period's DMP steps).
      trajectory: the DMP :class:`vjax.dmp.Trajectory` (row k: the state after period k; ``decision``
        is the r applied in period k).
      inputs: ``(T, n)`` the RFDM inputs as the robot perceived them.
      true_inputs: ``(T, n)`` the same inputs from the true state (true oscillation amplitude, true
        distance; the sensor age and the force level are measured exactly).
      policy_decision: ``(T,)`` what the policy said (the applied decision differs in HOLD / RETRACT).
      decision: ``(T,)`` the applied decision r.
      policy_info: what the policy reported each period (stacked).
      percept: :class:`vjax.perception.Percept` ``(T,)``.
      valve_position_m: ``(T, 3)``; valve_speed_mps: ``(T,)``; received: ``(T,)``.
      mode: ``(T,)`` APPROACH (0) / HOLD (1) / RETRACT (2) during the period.
      distance_m: ``(T,)`` true end-effector-valve distance.
      collision: ``(T,)`` the module docstring's collision condition.
      reached: ``(T,)`` True in the period where an approach ends at the valve.
    """

    time_s: jax.Array
    end_effector_m: jax.Array
    trajectory: Trajectory
    inputs: jax.Array
    true_inputs: jax.Array
    policy_decision: jax.Array
    decision: jax.Array
    policy_info: Any
    percept: perception.Percept
    valve_position_m: jax.Array
    valve_speed_mps: jax.Array
    received: jax.Array
    mode: jax.Array
    distance_m: jax.Array
    collision: jax.Array
    reached: jax.Array


@struct.dataclass
class LoopMetrics:
    """Summary of one run: ``collision_time_s`` (time in collision during approaches), ``collided``,
    ``min_moving_clearance_m`` (smallest end-effector-valve distance during approaches while the valve
    moved faster than the threshold; ``inf`` if never), ``reached``, ``time_to_reach_s`` (first reach;
    ``inf`` if never) and ``reaches`` (completed approaches)."""

    collision_time_s: jax.Array
    collided: jax.Array
    min_moving_clearance_m: jax.Array
    reached: jax.Array
    time_to_reach_s: jax.Array
    reaches: jax.Array


def contact_wrench(distance_m, amplitude_m, event_force_n, config: WorldConfig):
    """The wrist force and torque ``(3,)`` each: contact with the valve plus external events (module
    docstring)."""
    contact = jnp.clip(1.0 - distance_m / config.contact_range_m, 0.0, 1.0)
    gain = config.contact_oscillation_gain
    movement_factor = config.contact_still_factor + gain * amplitude_m / config.max_amplitude_m
    force = config.contact_force_n * contact * movement_factor
    zero = jnp.zeros_like(force)
    return (jnp.stack([force + event_force_n, zero, zero]),
            jnp.stack([zero, zero, config.contact_torque_arm_m * force]))


def _true_inputs(config: WorldConfig, amplitude, age, distance, gamma):
    """The RFDM inputs the robot would perceive with perfect knowledge (the true amplitude [m], the
    sensor age [s], the true distance [m]), normalised by :func:`vjax.perception.normalise`."""
    movement, delay, distance = perception.normalise(config.perception, amplitude, age, distance)
    percept = perception.Percept(movement=movement, delay=delay, distance=distance, force_level=gamma, age_s=age)
    return perception.rfdm_inputs(percept, config.num_inputs)


def closed_loop_in_world(world: World, model: DMPModel, policy, config: WorldConfig, key) -> ClosedLoop:
    """The loop of the module docstring in a given world (pure; jit with ``config`` static)."""
    dtype = model.attractors.dtype
    world = jax.tree.map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, world)
    perception_config = config.perception
    dmp_config = config.dmp_rollout
    final_phase = jnp.exp(-model.alpha * model.duration)
    n = config.num_steps
    policy_state = policy.init(config.num_inputs, dtype)
    noise_dims = int(getattr(policy, "noise_dims", 0))
    if noise_dims:
        noise = _standard_normal(jax.random.uniform(key, (n, 2 * noise_dims), dtype))
    else:
        noise = jnp.zeros((n, 0), dtype)
    dmp_state = initial_state(model, world.start_position_m)
    percept_state = perception.init_perception(perception_config, world.measured_valve_m[0],
                                               world.time_s[0] - world.latency_s[0])
    carry = (dmp_state, percept_state, policy_state, jnp.asarray(APPROACH, jnp.int32), jnp.zeros((), dtype))

    def body(carry, xs):
        dmp_state, percept_state, policy_state, mode, timer = carry
        index, step_noise, valve, velocity, amplitude, received, latency, measured, event, time = xs
        position = dmp_state.position
        distance = perception.safe_norm(position - valve)
        speed = perception.safe_norm(velocity)
        moving = speed > config.moving_speed_mps
        force, torque = contact_wrench(distance, amplitude, event, config)
        measurement = perception.Measurement(time_s=time, received=received, latency_s=latency,
                                             valve_position_m=measured, end_effector_position_m=position,
                                             force_n=force, torque_nm=torque)
        percept_state, percept = perception.perceive(percept_state, measurement, perception_config)
        inputs = perception.rfdm_inputs(percept, config.num_inputs)
        policy_state, policy_decision, info = policy.act(policy_state, inputs, index, step_noise)
        policy_decision = jnp.clip(policy_decision, -1.0, 1.0)
        # the task's mode machine
        at_end = dmp_state.phase <= final_phase * (1.0 + 1e-6)
        reached = (mode == APPROACH) & at_end & (distance <= config.reach_tolerance_m) & ~moving
        mode = jnp.where(reached, HOLD, mode)
        timer = jnp.where(reached, 0.0, timer)
        if config.repeat:
            to_retract = (mode == HOLD) & (timer >= config.hold_s)
            mode = jnp.where(to_retract, RETRACT, mode)
            back = (mode == RETRACT) & (dmp_state.phase >= 1.0 - 1e-6)
            mode = jnp.where(back, APPROACH, mode)
        collision = (mode == APPROACH) & (distance < config.contact_radius_m) & moving
        decision = jnp.where(mode == APPROACH, policy_decision, jnp.where(mode == HOLD, 0.0, -1.0)).astype(dtype)
        new_state = jax.lax.fori_loop(0, config.dmp_substeps, lambda _, st: dmp_step(model, st, decision, dmp_config),
                                      dmp_state)
        true = _true_inputs(config, amplitude, percept.age_s, distance, percept.force_level)
        out = dict(position=position, state=new_state, inputs=inputs, true=true, policy_decision=policy_decision,
                   decision=decision, info=info, percept=percept, speed=speed, mode=mode, distance=distance,
                   collision=collision, reached=reached)
        return (new_state, percept_state, policy_state, mode, timer + config.dt_s), out

    xs = (jnp.arange(n), noise, world.valve_position_m, world.valve_velocity_mps, world.amplitude_m,
          world.received, world.latency_s, world.measured_valve_m, world.event_force_n, world.time_s)
    _, out = jax.lax.scan(body, carry, xs)
    states: RolloutState = out["state"]
    trajectory = Trajectory(position=states.position, velocity=states.velocity, phase=states.phase,
                            time=implicit_time(model, states.phase), decision=out["decision"], done=states.done)
    return ClosedLoop(
        time_s=world.time_s, end_effector_m=out["position"], trajectory=trajectory, inputs=out["inputs"],
        true_inputs=out["true"], policy_decision=out["policy_decision"], decision=out["decision"],
        policy_info=out["info"], percept=out["percept"], valve_position_m=world.valve_position_m,
        valve_speed_mps=out["speed"], received=world.received, mode=out["mode"], distance_m=out["distance"],
        collision=out["collision"], reached=out["reached"],
    )


_closed_loop_in_world_jit = jax.jit(closed_loop_in_world, static_argnames="config")


def policy_key(key):
    """The key of the policy's noise in :func:`closed_loop` (the world uses ``key`` itself)."""
    return jax.random.fold_in(key, 1)


def _closed_loop(key, model, policy, config):
    return closed_loop_in_world(_sample_world(key, config), model, policy, config, policy_key(key))


_closed_loop_jit = jax.jit(_closed_loop, static_argnames="config")


def _check_config(config):
    if not isinstance(config, WorldConfig):
        raise TypeError(f"config must be a WorldConfig (or a subclass), got {type(config).__name__}")


def _check_world(world, config: WorldConfig, batched: bool):
    if not isinstance(world, World):
        raise TypeError(f"world must be a vjax.closed_loop.World, got {type(world).__name__}")
    lead = (None,) if batched else ()
    n = config.num_steps
    check_shape("world.time_s", world.time_s, (*lead, n), what=f"the config's {n} periods")
    for name, tail in (("valve_position_m", (n, 3)), ("valve_velocity_mps", (n, 3)), ("amplitude_m", (n,)),
                       ("received", (n,)), ("latency_s", (n,)), ("measured_valve_m", (n, 3)),
                       ("event_force_n", (n,)), ("start_position_m", (3,))):
        check_shape(f"world.{name}", getattr(world, name), (*lead, *tail))


def _check_model(model):
    if not isinstance(model, DMPModel):
        raise TypeError(f"model must be a vjax.dmp.DMPModel, got {type(model).__name__}")
    validate_model(model)
    if model.attractors.shape[-1] != 3:
        raise ValueError(f"the closed loop needs a 3-D end-effector skill, the model has {model.attractors.shape[-1]} "
                         "dimensions")


def closed_loop(key, model: DMPModel, policy, config: WorldConfig = WorldConfig()) -> ClosedLoop:
    """Run the closed loop in a world sampled from ``key`` (:func:`sample_world`).

    Args:
      key: PRNG key (world and policy noise); ``vmap`` over keys for many runs.
      model: the reaching skill (3-D, valve frame), e.g. :func:`reaching_skill`.
      policy: ``None`` (no RFDM, r = 1), RFDM parameters :class:`TSKParams` (the paper's rule base for
        ``config.num_inputs``), or a policy object (:class:`RFDMPolicy`, :class:`ConstantPolicy`,
        :class:`SequencePolicy`, a tutor of :mod:`vjax.tutor`).
      config: static :class:`WorldConfig`.
    Returns:
      :class:`ClosedLoop` with ``config.num_steps`` rows; the same as :func:`run_in_world` in
      ``sample_world(key, config)`` with the policy key ``policy_key(key)``.
    """
    _check_config(config)
    _check_model(model)
    return _closed_loop_jit(key, model, as_policy(policy, config.num_inputs), config)


def run_in_world(world: World, model: DMPModel, policy, config: WorldConfig, key=None) -> ClosedLoop:
    """:func:`closed_loop` in a given :class:`World` (e.g. :func:`scripted_world`); ``key`` for the policy."""
    _check_config(config)
    _check_model(model)
    _check_world(world, config, batched=False)
    key = jax.random.key(0) if key is None else key
    return _closed_loop_in_world_jit(world, model, as_policy(policy, config.num_inputs), config, key)


def loop_metrics(result: ClosedLoop, config: WorldConfig) -> LoopMetrics:
    """:class:`LoopMetrics` of a run (pure; ``vmap`` over runs)."""
    approach = result.mode == APPROACH
    moving = approach & (result.valve_speed_mps > config.moving_speed_mps)
    first = jnp.argmax(result.reached)
    any_reach = jnp.any(result.reached)
    return LoopMetrics(
        collision_time_s=jnp.sum(result.collision) * config.dt_s,
        collided=jnp.any(result.collision),
        min_moving_clearance_m=jnp.min(jnp.where(moving, result.distance_m, jnp.inf)),
        reached=any_reach,
        time_to_reach_s=jnp.where(any_reach, result.time_s[first], jnp.inf),
        reaches=jnp.sum(result.reached),
    )


def _batch_metrics(keys, model, policy, config):
    return jax.vmap(lambda k: loop_metrics(_closed_loop(k, model, policy, config), config))(keys)


def _run_in_worlds(worlds, model, policy, config, keys):
    return jax.vmap(lambda w, k: closed_loop_in_world(w, model, policy, config, k))(worlds, keys)


_run_in_worlds_jit = jax.jit(_run_in_worlds, static_argnames="config")
_sample_worlds_jit = jax.jit(jax.vmap(_sample_world, in_axes=(0, None)), static_argnums=1)


def sample_worlds(keys, config: WorldConfig) -> World:
    """:func:`sample_world` for a batch of keys ``(B,)`` (one jitted call): every leaf gets a leading B."""
    _check_config(config)
    check_key("keys", keys, batch_ndim=1)
    return _sample_worlds_jit(keys, config)


def stack_worlds(*worlds: World) -> World:
    """Concatenate worlds (single or batched) along a leading batch axis."""
    batched = [w if w.time_s.ndim == 2 else jax.tree.map(lambda a: a[None], w) for w in worlds]
    return jax.tree.map(lambda *a: jnp.concatenate(a, axis=0), *batched)


def run_in_worlds(worlds: World, model: DMPModel, policy, config: WorldConfig, keys=None) -> ClosedLoop:
    """:func:`run_in_world` over a batch of worlds (every leaf with a leading B; :func:`sample_worlds`,
    :func:`stack_worlds`) in one jitted, vmapped call, with one policy key per world (``keys (B,)``)."""
    _check_config(config)
    _check_model(model)
    _check_world(worlds, config, batched=True)
    batch = worlds.time_s.shape[0]
    keys = jax.random.split(jax.random.key(0), batch) if keys is None else keys
    if jnp.shape(keys) != (batch,):
        raise ValueError(f"keys must have shape ({batch},), one per world, got {jnp.shape(keys)}")
    return _run_in_worlds_jit(worlds, model, as_policy(policy, config.num_inputs), config, keys)


_batch_metrics_jit = jax.jit(_batch_metrics, static_argnames="config")


def batch_metrics(keys, model: DMPModel, policy, config: WorldConfig = WorldConfig()) -> LoopMetrics:
    """:class:`LoopMetrics` of one run per key (``keys (B,)``) in one jitted, vmapped call; the same key
    gives the same world whatever the policy, so policies are compared on identical worlds. A policy
    type compiles once (an :class:`RFDMPolicy`'s parameters are traced, so every tuned RFDM reuses it)."""
    _check_config(config)
    _check_model(model)
    check_key("keys", keys, batch_ndim=1)
    return _batch_metrics_jit(keys, model, as_policy(policy, config.num_inputs), config)
