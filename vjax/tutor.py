"""Layer 3, apprenticeship sessions: the closed loop recorded with a tutor's slider as the decision, and
the tutors.

Ahmadzadeh, Kormushev & Caldwell (ICRA 2013) §VI and Kormushev et al., "Robot Learning for Persistent
Autonomy" §3.7: while the arm follows the reproduced reaching trajectory, one tutor oscillates the valve
in Cartesian directions at chosen times (emulating currents), and another moves a slider in [-1, 1]
(-1: retract at full speed, 0: wait, 1: approach at full speed) that decides how the arm moves along the
trajectory. Everything is recorded and the RFDM is tuned offline on it (:mod:`vjax.apprenticeship`, the
layer-3 objective).

A session is the closed loop of :mod:`vjax.closed_loop` (the arm is a real :mod:`vjax.dmp` reproduction
whose phase rate is the decision, the valve oscillates, the sensor drops samples) with the tutor in the
RFDM's place, run with ``repeat`` so that the arm approaches, grasps (``hold_s``), retracts along the
path and approaches again for the whole session. What the tutor sees is what the robot perceives
(:mod:`vjax.perception`); the recorded pairs are (perceived inputs, slider).

Tutors:

* ``"human"`` (:class:`HumanTutor`), a model of a person at the slider who watches the robot's
  perception (a display of the estimated valve movement and the sensor age; for RFDM-3 also the
  distance and the force level). Why each part:

  - *perceived inputs only*: in the papers the tutor watched the scene the robot's inputs describe and
    the RFDM is tuned on the robot's inputs. A tutor reacting to the true valve state would put into
    the commands information the inputs never carry (the movement estimator lags the true amplitude
    by its 2 s window, and holds during drop-outs); no RFDM can learn that residual (with a
    true-state tutor every optimiser stalled at an RMSE of about 0.38).
  - *reaction delay* ``reaction_delay_s`` (0.2 s, rounded to whole periods): a person's simple visual
    reaction time is about 0.2-0.25 s (e.g. R. D. Luce, "Response Times", Oxford UP 1986, ch. 2).
  - *smoothing* (first order, ``smoothing_time_s`` = 0.1 s): a hand does not jump the slider; an
    aimed movement takes a few tenths of a second, and the papers' tutor "smoothly moves the slider".
  - *motor noise* ``motor_noise`` (0.02, Gaussian per period, 1 % of the slider's travel): a hand
    holding a slider still is not perfectly still.
  - *a personal nonlinear policy* (:func:`human_policy_2`, :func:`human_policy_3`): logistic switches
    of the perceived inputs that follow the rule base's behaviour (calm: approach; medium
    oscillation: wait; big: retract; stale sensor: slow down and back off; near the valve: more
    cautious; rising force: retract) but are not a TSK system of the same rules, so the tuned RFDM
    approximates the tutor, as a real tutor's subconscious knowledge is approximated.

  The delay and the smoothing make the command depend on past inputs, which no static map of the
  current inputs reproduces (mostly in the second after an input jumps: the sensor age resets when a
  sample arrives after a drop-out, a force pulse); with the noise they set a floor under any RFDM's
  RMSE to the raw commands. :func:`vjax.apprenticeship.tutor_floors` estimates it as the RMSE of the
  tutor's own policy (an RFDM that reproduced it exactly) from the recorded noise-free command and
  intent; a tuned RFDM lands about there.

  Reaction-time alignment (as in learning from human demonstration: the robot learns the tutor's
  decision, not its reaction): :func:`vjax.apprenticeship.estimate_reaction_delay` estimates the delay
  and the slider's smoothing time from the recording alone (never from these settings),
  :func:`vjax.apprenticeship.align_session` pairs each command with the inputs the tutor reacted to,
  and the tuning objective passes the RFDM's decisions through the estimated slider lag
  (``smoothing`` of :func:`vjax.apprenticeship.tuning_objective`); what is left is then about the
  motor noise plus how well the RFDM's rule base can shape this policy.
* ``"tsk"`` (:class:`TSKTutor`): a hidden reference TSK (same rules, other parameters,
  :func:`vjax.fuzzy.rfdm.rfdm2_hidden_reference`) applied, noise-free and without delay, to the
  perceived inputs, so that parameter recovery can be measured exactly.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax import closed_loop
from vjax.closed_loop import WorldConfig
from vjax.dmp.model import DMPModel
from vjax.fuzzy import rfdm as rfdm_lib
from vjax.fuzzy.tsk import RuleBase, TSKParams, tsk_output
from vjax.io import atomic_open
from vjax.validation import check_real

TUTORS = ("human", "tsk")


@dataclasses.dataclass(frozen=True)
class SessionConfig(WorldConfig):
    """Static settings of a recorded session: the closed-loop world (:class:`vjax.closed_loop.WorldConfig`,
    here repeating approaches for ``duration_s``) and the human tutor (module docstring)."""

    duration_s: float = 60.0
    repeat: bool = True
    reaction_delay_s: float = 0.2
    smoothing_time_s: float = 0.1
    motor_noise: float = 0.02

    def __post_init__(self):
        super().__post_init__()
        for name in ("reaction_delay_s", "smoothing_time_s", "motor_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"SessionConfig.{name} must be a finite number >= 0, got {value}")
        if self.reaction_delay_steps >= self.num_steps:
            raise ValueError(f"reaction_delay_s ({self.reaction_delay_s} s) must be shorter than the session")

    @property
    def reaction_delay_steps(self) -> int:
        return int(round(self.reaction_delay_s / self.dt_s))

    @property
    def world(self) -> WorldConfig:
        """The closed-loop settings alone."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(WorldConfig)}
        return WorldConfig(**fields)


def _logistic(x, centre, scale):
    return jax.nn.sigmoid((x - centre) / scale)


def human_policy_2(movement, delay):
    """The human's intent for RFDM-2 from the perceived movement and delay (both in [0, 1]) -> [-1, 1].

    Approach when the valve is calm, stop at medium oscillation, retract at big oscillation; when the
    sensor is stale, slow down and finally back off. Not a TSK system: logistic switches.
    """
    calm = 1.0 - _logistic(movement, 0.22, 0.05)
    wild = _logistic(movement, 0.62, 0.06)
    intent = calm - wild
    stale = _logistic(delay, 0.6, 0.07)
    return jnp.clip(intent - stale * (intent + 0.7), -1.0, 1.0)


FORCE_THRESHOLD = 0.45
"""The centre of :func:`human_policy_3`'s force switch in the offline fuzzy-tuning sessions (issue 16;
``experiments/fuzzy_tuning.py``), where the force level is the closed loop's own model."""
FORCE_SCALE = 0.08  # the width of that switch (the logistic's scale in gamma)


def human_policy_3(distance, movement, gamma, force_threshold=FORCE_THRESHOLD):
    """The human's intent for RFDM-3 (distance, movement, force level in [0, 1]) -> [-1, 1].

    Far away keep approaching unless the oscillation is big; near the valve react to small oscillations;
    a rising force retracts: the retract weight is ``sigmoid((gamma - force_threshold) / FORCE_SCALE)``
    (``force_threshold`` a scalar or broadcastable array, traced values allowed; the default is the
    offline sessions' :data:`FORCE_THRESHOLD`, the mission's tutor uses :func:`expert_force_threshold`).
    """
    threshold = 0.12 + 0.5 * distance
    calm = 1.0 - _logistic(movement, threshold, 0.05)
    wild = _logistic(movement, threshold + 0.3, 0.06)
    intent = calm - wild
    pushed = _logistic(gamma, force_threshold, FORCE_SCALE)
    return jnp.clip(intent - pushed * (intent + 1.0), -1.0, 1.0)


def turn_gammas(desired_force_n, beta, force_max_n, friction_nm, damping_nms, roll_rate, torque_max_nm):
    """``(free, blocked)``: the force level (chapter eq. 3, gamma = (|F| + beta |T|) / F_max, read clipped
    to [0, 1] as the RFDM-3 input) while turning a valve, from the contact's physics.

    The arm pushes with ``desired_force_n`` (|F|, chapter eq. 2's F_des) and turns the grasped valve at
    ``roll_rate`` [rad/s]; a free valve resists with its Coulomb friction plus viscous damping,
    |T| = ``friction_nm`` + ``damping_nms`` x ``roll_rate`` [N m]; a blocked one makes the grasp torque
    saturate, |T| = ``torque_max_nm`` (the jaw slips above it). Plain numbers in, floats out; ValueError
    naming the argument for a negative or non-finite one (``force_max_n`` must be > 0).
    """
    for name, value in (("desired_force_n", desired_force_n), ("beta", beta), ("friction_nm", friction_nm),
                        ("damping_nms", damping_nms), ("roll_rate", roll_rate), ("torque_max_nm", torque_max_nm)):
        check_real(name, value, 0.0, None)
    check_real("force_max_n", force_max_n, 0.0, None, lo_open=True)
    free = (desired_force_n + beta * (friction_nm + damping_nms * roll_rate)) / force_max_n
    blocked = (desired_force_n + beta * torque_max_nm) / force_max_n
    return min(float(free), 1.0), min(float(blocked), 1.0)


def expert_force_threshold(free_gamma: float, blocked_gamma: float, abort_command: float) -> float:
    """The :func:`human_policy_3` ``force_threshold`` of an expert who knows the force of a free turn
    (``free_gamma``) and of a blocked valve (``blocked_gamma``, both from :func:`turn_gammas`): it retracts
    midway between them. "Retracts" is the robot's own meaning of it: with the calm intent (+1) the
    command ``1 - 2 sigmoid((gamma - c) / FORCE_SCALE)`` reaches the mission's ``abort_command`` (its
    abort threshold on the decision, in (-1, 1)) at gamma = (free + blocked) / 2, so
    ``c = (free + blocked) / 2 - FORCE_SCALE * logit((1 - abort_command) / 2)``.

    Raises ValueError unless 0 <= free_gamma < blocked_gamma and -1 < abort_command < 1.
    """
    free_gamma, blocked_gamma, abort_command = float(free_gamma), float(blocked_gamma), float(abort_command)
    if not (math.isfinite(free_gamma) and math.isfinite(blocked_gamma) and 0.0 <= free_gamma < blocked_gamma):
        raise ValueError(f"free_gamma / blocked_gamma: expected 0 <= free < blocked, got {free_gamma}, {blocked_gamma}")
    return 0.5 * (free_gamma + blocked_gamma) - _abort_offset(abort_command)


def abort_gamma(force_threshold: float, abort_command: float) -> float:
    """The force level at which :func:`human_policy_3`'s calm command (+1) with ``force_threshold`` reaches
    ``abort_command`` (in (-1, 1)): the inverse of :func:`expert_force_threshold`, whose result retracts at
    (free + blocked) / 2. ValueError naming the argument for a non-finite ``force_threshold`` or an
    ``abort_command`` outside (-1, 1)."""
    check_real("force_threshold", force_threshold)
    return float(force_threshold) + _abort_offset(abort_command)


def _abort_offset(abort_command: float) -> float:
    """FORCE_SCALE x logit((1 - a) / 2): how far above the switch centre the calm command reaches ``a``."""
    abort_command = float(abort_command)
    if not -1.0 < abort_command < 1.0:
        raise ValueError(f"abort_command: expected a number in (-1, 1), got {abort_command}")
    p = (1.0 - abort_command) / 2.0
    return FORCE_SCALE * math.log(p / (1.0 - p))


def human_intent(inputs):
    """The human's personal policy on perceived inputs ``(..., n)`` (n = 2 or 3) -> ``(...,)``."""
    inputs = jnp.asarray(inputs)
    if inputs.shape[-1] == 2:
        return human_policy_2(inputs[..., 0], inputs[..., 1])
    if inputs.shape[-1] == 3:
        return human_policy_3(inputs[..., 0], inputs[..., 1], inputs[..., 2])
    raise ValueError(f"human intent needs 2 or 3 inputs, got shape {inputs.shape}")


@struct.dataclass
class HumanTutor:
    """The simulated human at the slider (module docstring), a closed-loop policy.

    Each period: intent = personal policy(perceived inputs); after ``delay_steps`` periods it becomes
    the slider's target; the slider follows it by first-order smoothing with factor ``smoothing``
    (= 1 - exp(-dt / tau)); the command is the slider plus Gaussian ``motor_noise``, clipped to [-1, 1].
    The slider starts at 0 (wait). ``info`` records ``noise_free`` (the slider without noise) and
    ``intent`` (the personal policy on the current inputs). So ``command_k = F_a[intent]_(k - delay) +
    noise`` with ``F_a`` the first-order lag of :func:`vjax.apprenticeship.first_order_lag`, the model that
    :func:`vjax.apprenticeship.estimate_reaction_delay` fits to a recording to align it.
    """

    smoothing: float = 1.0
    motor_noise: float = 0.0
    delay_steps: int = struct.field(pytree_node=False, default=0)
    noise_dims: int = struct.field(pytree_node=False, default=1)

    def init(self, num_inputs, dtype):
        return jnp.zeros((self.delay_steps,), dtype), jnp.zeros((), dtype)

    def act(self, state, inputs, index, noise):
        pending, slider = state
        intent = human_intent(inputs)
        if self.delay_steps:
            target = pending[0]
            pending = jnp.concatenate([pending[1:], intent[None]])
        else:
            target = intent
        slider = slider + jnp.asarray(self.smoothing, slider.dtype) * (target - slider)
        command = jnp.clip(slider + jnp.asarray(self.motor_noise, slider.dtype) * noise[0], -1.0, 1.0)
        return (pending, slider), command, {"noise_free": jnp.clip(slider, -1.0, 1.0), "intent": intent}


def human_tutor(config: SessionConfig) -> HumanTutor:
    """The :class:`HumanTutor` of a session's settings."""
    smoothing = 1.0 if config.smoothing_time_s == 0 else 1.0 - math.exp(-config.dt_s / config.smoothing_time_s)
    return HumanTutor(smoothing=smoothing, motor_noise=config.motor_noise, delay_steps=config.reaction_delay_steps)


@struct.dataclass
class TSKTutor:
    """A hidden reference TSK as the tutor: the command is ``tsk_output(reference, rules, inputs)``,
    noise-free and without delay (``info`` as :class:`HumanTutor`'s, both equal to the command)."""

    reference: TSKParams
    rules: RuleBase = struct.field(pytree_node=False, default=rfdm_lib.RFDM2_RULES)

    def init(self, num_inputs, dtype):
        return ()

    def act(self, state, inputs, index, noise):
        params = jax.tree.map(lambda a: jnp.asarray(a, inputs.dtype), self.reference)
        command = tsk_output(params, self.rules, inputs)
        return state, command, {"noise_free": command, "intent": command}


@struct.dataclass
class TutorSession:
    """A recorded session: what the RFDM is tuned on (``T = config.num_steps`` periods).

    Attributes:
      time_s: ``(T,)``.
      inputs: ``(T, n)`` RFDM inputs in [0, 1] as the robot perceived them (what the tutor saw).
      command: ``(T,)`` the tutor's slider in [-1, 1].
      command_noise_free: ``(T,)`` the slider without the motor noise (= command for the TSK tutor).
      intent: ``(T,)`` the tutor's policy on the current inputs, before delay and smoothing.
      valve_position_m: ``(T, 3)`` true valve position.
      end_effector_position_m: ``(T, 3)``.
      received: ``(T,)`` whether a sensor sample arrived in that period.
      true_situation: ``(T, n)`` the same inputs computed from the true state (diagnostics only).
      mode: ``(T,)`` the task mode (:data:`vjax.closed_loop.MODE_NAMES`).
      decision: ``(T,)`` the decision applied to the DMP (the command while approaching).
    """

    time_s: jax.Array
    inputs: jax.Array
    command: jax.Array
    command_noise_free: jax.Array
    intent: jax.Array
    valve_position_m: jax.Array
    end_effector_position_m: jax.Array
    received: jax.Array
    true_situation: jax.Array
    mode: jax.Array
    decision: jax.Array


def make_tutor(tutor: str, config: SessionConfig, num_inputs: int, reference: TSKParams | None = None,
               rules: RuleBase | None = None):
    """The tutor policy of a session (``"human"`` or ``"tsk"``; defaults: the RFDM's hidden reference)."""
    if tutor not in TUTORS:
        raise ValueError(f"unknown tutor {tutor!r}; expected one of {TUTORS}")
    if num_inputs not in (2, 3):
        raise ValueError(f"num_inputs must be 2 (RFDM-2) or 3 (RFDM-3), got {num_inputs}")
    if tutor == "human":
        return human_tutor(config)
    if reference is None:
        reference = rfdm_lib.rfdm2_hidden_reference() if num_inputs == 2 else rfdm_lib.rfdm3_hidden_reference()
    if rules is None:
        rules = closed_loop.default_rules(num_inputs)
    if rules.num_inputs != num_inputs:
        raise ValueError(f"the reference rule base has {rules.num_inputs} inputs, the session {num_inputs}")
    return TSKTutor(reference, rules)


def session_from_loop(run: closed_loop.ClosedLoop) -> TutorSession:
    """The recorded session of a closed-loop run whose policy is a tutor."""
    info = run.policy_info
    return TutorSession(
        time_s=run.time_s, inputs=run.inputs, command=run.policy_decision, command_noise_free=info["noise_free"],
        intent=info["intent"], valve_position_m=run.valve_position_m, end_effector_position_m=run.end_effector_m,
        received=run.received, true_situation=run.true_inputs, mode=run.mode, decision=run.decision,
    )


def simulate_session(key, config: SessionConfig, tutor: str = "human", num_inputs: int = 2,
                     reference: TSKParams | None = None, rules: RuleBase | None = None,
                     model: DMPModel | None = None) -> TutorSession:
    """Simulate one apprenticeship session: the closed loop with the tutor's slider as the decision.

    Args:
      key: PRNG key; the session is a deterministic function of it.
      config: static session settings (``config.num_inputs`` is replaced by ``num_inputs``).
      tutor: ``"human"`` or ``"tsk"``.
      num_inputs: 2 (RFDM-2: movement, delay) or 3 (RFDM-3: distance, movement, force level).
      reference / rules: the hidden TSK tutor (defaults: the RFDM's hidden reference and rule base).
      model: the reaching skill (default :func:`vjax.closed_loop.reaching_skill`).
    Returns:
      a :class:`TutorSession` with ``T = config.num_steps`` samples.
    """
    if not isinstance(config, SessionConfig):
        raise TypeError(f"config must be a SessionConfig, got {type(config).__name__}")
    policy = make_tutor(tutor, config, num_inputs, reference, rules)
    if config.num_inputs != num_inputs:
        config = dataclasses.replace(config, num_inputs=num_inputs)
    model = closed_loop.reaching_skill() if model is None else model
    return session_from_loop(closed_loop.closed_loop(key, model, policy, config))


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
