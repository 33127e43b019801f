"""Reaction-time alignment of a tutor's demonstration (vjax.apprenticeship): the delay and slider lag
estimated from a recording alone, the aligned session, the objective through the lag, the floors."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import apprenticeship, tutor
from vjax.fuzzy import RFDM2_RULES, rfdm2_untuned, to_vector

DT = 0.05
SMOOTHING_TIMES = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)  # a short grid keeps the test fast (the default: 0.025 s steps)


def python_lag(x, a):
    """The slider's first-order lag written as the recurrence (independent of the associative scan)."""
    out, s = [], 0.0
    for v in np.asarray(x, float):
        s = s + a * (v - s)
        out.append(s)
    return np.array(out)


def synthetic_session(seed, delay_s, smoothing_time_s, noise, periods=600, num_inputs=2):
    """A session of the human tutor's model without the closed loop: piecewise-constant perceived inputs
    (new random values every 5 to 40 periods, as after sensor-age resets) through :class:`HumanTutor`."""
    rng = np.random.default_rng(seed)
    holds = rng.integers(5, 40, periods)
    values = rng.uniform(0, 1, (periods, num_inputs))
    inputs, k, j = np.zeros((periods, num_inputs)), 0, 0
    while k < periods:
        inputs[k:k + holds[j]] = values[j]
        k, j = k + holds[j], j + 1
    config = tutor.SessionConfig(duration_s=periods * DT, reaction_delay_s=delay_s,
                                 smoothing_time_s=smoothing_time_s, motor_noise=noise)
    policy = tutor.human_tutor(config)
    x = jnp.asarray(inputs, jnp.float32)
    noises = jax.random.normal(jax.random.key(seed), (periods, 1))

    def step(state, args):
        k, u, n = args
        state, command, info = policy.act(state, u, k, n)
        return state, (command, info["noise_free"], info["intent"])

    _, (command, noise_free, intent) = jax.lax.scan(step, policy.init(num_inputs, x.dtype),
                                                    (jnp.arange(periods), x, noises))
    zeros3 = jnp.zeros((periods, 3))
    return tutor.TutorSession(time_s=jnp.arange(periods) * DT, inputs=x, command=command,
                              command_noise_free=noise_free, intent=intent, valve_position_m=zeros3,
                              end_effector_position_m=zeros3, received=jnp.ones(periods, bool), true_situation=x,
                              mode=jnp.zeros(periods, jnp.int32), decision=command)


@pytest.mark.parametrize("delay_s, smoothing_time_s", [(0.1, 0.2), (0.3, 0.1)])
def test_the_delay_and_smoothing_are_recovered(delay_s, smoothing_time_s):
    """Two configured delays (2 and 6 periods); the closed-loop sessions are checked in test_tutor.py."""
    noise = 0.02
    session = synthetic_session(1, delay_s, smoothing_time_s, noise)
    estimate = apprenticeship.estimate_reaction_delay(session, 0.6, SMOOTHING_TIMES)
    assert abs(estimate.delay_steps - round(delay_s / DT)) <= 1
    assert estimate.smoothing_time_s == pytest.approx(smoothing_time_s, abs=0.05)
    assert estimate.delay_s == pytest.approx(estimate.delay_steps * DT)
    # the smoothing factor the objective uses is the tutor's own rule
    assert estimate.smoothing == pytest.approx(1 - math.exp(-DT / estimate.smoothing_time_s))
    # what the best lookup table through the estimated response leaves is about the motor noise
    assert estimate.residual_rmse < 1.5 * noise
    assert estimate.residual_rmse == estimate.criterion.min()
    # a pure shift (no smoothing model) can only do worse
    shift_only = apprenticeship.estimate_reaction_delay(session, 0.6, (0.0,))
    assert shift_only.residual_rmse > 2 * estimate.residual_rmse


def test_no_delay_no_smoothing_gives_zero_and_the_noise_floor():
    noise = 0.03
    session = synthetic_session(2, delay_s=0.0, smoothing_time_s=0.0, noise=noise)
    estimate = apprenticeship.estimate_reaction_delay(session, 0.6, SMOOTHING_TIMES)
    assert (estimate.delay_steps, estimate.smoothing_time_s, estimate.smoothing) == (0, 0.0, None)
    motor = np.asarray(session.command) - np.asarray(session.command_noise_free)
    # the criterion: the noise left after a least-squares fit of 81 table entries to ~580 periods
    assert estimate.residual_rmse == pytest.approx(np.sqrt(np.mean(motor ** 2)), rel=0.15)
    floors = apprenticeship.tutor_floors(session.command, session.command_noise_free, session.intent, 0,
                                         smoothing=estimate.smoothing)
    assert floors["total"] == pytest.approx(np.sqrt(np.mean(motor ** 2)), rel=1e-6)
    assert floors["total_raw"] == floors["total"]
    assert floors["motor_noise"] == pytest.approx(floors["total"], rel=1e-6)  # intent = noise-free command
    assert floors["total"] == pytest.approx(noise, rel=0.15)
    assert floors["dynamics"] == pytest.approx(0.0, abs=1e-7)


def test_align_session_shifts_every_array_exactly():
    t, d = 12, 3
    base = np.arange(t, dtype=np.float32)
    session = tutor.TutorSession(
        time_s=jnp.asarray(base * DT), inputs=jnp.stack([base, -base], -1), command=jnp.asarray(base / 100),
        command_noise_free=jnp.asarray(base / 200), intent=jnp.asarray(base / 300),
        valve_position_m=jnp.tile(base[:, None], (1, 3)), end_effector_position_m=jnp.tile(-base[:, None], (1, 3)),
        received=jnp.asarray(base % 2 == 0), true_situation=jnp.stack([base, base], -1),
        mode=jnp.asarray(base.astype(np.int32)), decision=jnp.asarray(base / 400))
    aligned = apprenticeship.align_session(session, d)
    for field in dataclasses.fields(tutor.TutorSession):
        value = np.asarray(getattr(aligned, field.name))
        original = np.asarray(getattr(session, field.name))
        expected = original[d:] if field.name in ("command", "command_noise_free") else original[: t - d]
        np.testing.assert_array_equal(value, expected, err_msg=field.name)
        assert value.shape[0] == t - d
    # row k: the inputs of period k and the command of period k + d
    np.testing.assert_array_equal(np.asarray(aligned.command) * 100, np.asarray(aligned.inputs)[:, 0] + d)
    same = apprenticeship.align_session(session, 0)
    np.testing.assert_array_equal(np.asarray(same.command), np.asarray(session.command))


def test_the_lag_matches_the_recurrence_and_the_objective_goes_through_it():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 2))
    a = 0.3
    lagged = np.asarray(apprenticeship.first_order_lag(jnp.asarray(x), a))
    np.testing.assert_allclose(lagged[:, 0], python_lag(x[:, 0], a), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(lagged[:, 1], python_lag(x[:, 1], a), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(apprenticeship.first_order_lag(jnp.asarray(x), 1.0)), x, rtol=1e-6)
    # jit and vmap over the factor agree with the plain call
    jitted = jax.jit(apprenticeship.first_order_lag)(jnp.asarray(x), a)
    np.testing.assert_allclose(np.asarray(jitted), lagged, rtol=1e-6, atol=1e-7)
    many = jax.vmap(lambda f: apprenticeship.first_order_lag(jnp.asarray(x[:, 0]), f))(jnp.asarray([a, 0.7]))
    np.testing.assert_allclose(np.asarray(many[1]), python_lag(x[:, 0], 0.7), rtol=1e-5, atol=1e-6)
    # the objective through the lag: 1/2 sum (lag(f(u)) - y)^2, f the untuned RFDM-2
    untuned = rfdm2_untuned()
    u = rng.uniform(0, 1, (40, 2))
    y = rng.uniform(-1, 1, 40)
    f = np.asarray(apprenticeship.tsk_output(untuned, RFDM2_RULES, jnp.asarray(u, jnp.float32)))
    theta = to_vector(untuned)[None]
    j = float(apprenticeship.tuning_objective(RFDM2_RULES, u, y, a)(theta)[0])
    assert j == pytest.approx(0.5 * np.sum((python_lag(f, a) - y) ** 2), rel=1e-5)
    plain = float(apprenticeship.tuning_objective(RFDM2_RULES, u, y)(theta)[0])
    assert plain == pytest.approx(0.5 * np.sum((f - y) ** 2), rel=1e-5)
    rmse = float(apprenticeship.data_rmse(untuned, RFDM2_RULES, jnp.asarray(u, jnp.float32), y, a))
    assert rmse == pytest.approx(np.sqrt(np.mean((python_lag(f, a) - y) ** 2)), rel=1e-5)


def test_floors_through_the_lag_are_the_motor_noise_and_the_inverse_amplifies_it():
    t, shift, a, sigma = 4000, 3, 0.4, 0.02
    rng = np.random.default_rng(1)
    intent = np.repeat(rng.uniform(-0.8, 0.8, t // 20), 20)  # jumps every second
    noise_free = np.concatenate([np.zeros(shift), python_lag(intent, a)[: t - shift]])
    noise = sigma * rng.standard_normal(t)
    floors = apprenticeship.tutor_floors(noise_free + noise, noise_free, intent, shift, smoothing=a)
    assert floors["dynamics_response"] == pytest.approx(0.0, abs=1e-12)
    assert floors["total_response"] == pytest.approx(np.sqrt(np.mean(noise[shift:] ** 2)), rel=1e-9)
    assert floors["total"] > 5 * floors["total_response"]  # a static map of the delayed inputs keeps the lag
    # inverting the lag on the commands: the noise becomes (n_k - (1 - a) n_(k-1)) / a
    assert floors["total_inverse"] == pytest.approx(sigma * math.sqrt(1 + (1 - a) ** 2) / a, rel=0.05)


def test_the_alignment_checks_its_arguments():
    session = synthetic_session(3, delay_s=0.0, smoothing_time_s=0.0, noise=0.0, periods=80)
    with pytest.raises(ValueError, match="delay_steps"):
        apprenticeship.align_session(session, -1)
    with pytest.raises(ValueError, match="delay_steps"):
        apprenticeship.align_session(session, 80)
    with pytest.raises(TypeError, match="delay_steps"):
        apprenticeship.align_session(session, 1.5)
    with pytest.raises(TypeError, match="session"):
        apprenticeship.align_session(np.zeros(3), 1)
    broken = session.replace(command=session.command.at[5].set(jnp.nan))
    with pytest.raises(ValueError, match="NaN"):
        apprenticeship.align_session(broken, 1)
    with pytest.raises(ValueError, match="NaN"):
        apprenticeship.estimate_reaction_delay(broken, 0.2)
    with pytest.raises(ValueError, match="max_delay_s"):
        apprenticeship.estimate_reaction_delay(session, -0.1)
    with pytest.raises(ValueError, match="quarter"):
        apprenticeship.estimate_reaction_delay(session, 2.0)
    with pytest.raises(ValueError, match="smoothing_times_s"):
        apprenticeship.estimate_reaction_delay(session, 0.2, (0.0, -0.1))
    with pytest.raises(ValueError, match="time_s"):
        apprenticeship.estimate_reaction_delay(session.replace(time_s=session.time_s.at[10].set(99.0)), 0.2)
    with pytest.raises(ValueError, match="smoothing"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.zeros((4, 2)), np.zeros(4), 1.5)
    with pytest.raises(ValueError, match="smoothing"):
        apprenticeship.tutor_floors(np.zeros(4), np.zeros(4), np.zeros(4), 0, smoothing=0.0)
