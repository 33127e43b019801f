"""The mission's phase stopping (Ijspeert et al. 2013, §3.2: tau s' = -alpha s / (1 + alpha_e ||e||^2)):
vjax.mission.layer2.phase_stop, vjax.mission.layer1.tracking_error and MissionConfig.phase_stop_gain. No
mission is compiled here: the pure functions against their closed forms, one DMP phase step forward and
backward with a small skill, and the config's validation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.dmp.model import DMPModel
from vjax.dmp.rollout import initial_state
from vjax.mission import layer1, layer2
from vjax.mission import mission as M


@pytest.fixture(scope="module")
def skill():
    """A small 2-attractor, 2-D skill (the phase step does not depend on the fitted attractors)."""
    f32 = jnp.float32
    return DMPModel(time_centres=jnp.asarray([2.0, 8.0], f32), time_width=jnp.asarray(2.0, f32),
                    attractors=jnp.asarray([[0.0, 0.0], [1.0, -0.5]], f32),
                    stiffness=jnp.tile(4.0 * jnp.eye(2, dtype=f32), (2, 1, 1)),
                    damping=jnp.tile(4.0 * jnp.eye(2, dtype=f32), (2, 1, 1)),
                    alpha=jnp.asarray(0.29, f32), duration=jnp.asarray(16.0, f32))


def test_gain_zero_returns_the_rate_bit_for_bit():
    rates = jnp.asarray([-1.0, -0.37, 0.0, 0.25, 1.0], jnp.float32)
    errors = jax.random.normal(jax.random.PRNGKey(0), (5, 7), jnp.float32) * 3.0
    out = jax.vmap(layer2.phase_stop, in_axes=(0, 0, None))(rates, errors, jnp.float32(0.0))
    np.testing.assert_array_equal(np.asarray(out), np.asarray(rates))


def test_closed_form_sign_kept_and_large_error_stops():
    e = np.array([0.1, -0.2, 0.05, 0.0, 0.3, 0.0, -0.1])
    k = 20.0
    expected = 1.0 / (1.0 + k * float(np.sum(e ** 2)))
    for r in (1.0, -1.0, 0.4, -0.6):
        got = float(layer2.phase_stop(jnp.float32(r), jnp.asarray(e, jnp.float32), jnp.float32(k)))
        assert got == pytest.approx(r * expected, rel=1e-6)
        assert math.copysign(1.0, got) == math.copysign(1.0, r) and abs(got) < abs(r)
    # a 10 m error with gain 20 / m^2: the factor 1 / 2001
    big = float(layer2.phase_stop(jnp.float32(-1.0), jnp.full(1, 10.0, jnp.float32), jnp.float32(k)))
    assert big == pytest.approx(-1.0 / 2001.0, rel=1e-6)
    assert float(layer2.phase_stop(jnp.float32(0.0), jnp.asarray(e, jnp.float32), k)) == 0.0


def test_jit_and_grad_match_the_analytic_derivatives():
    e = jnp.asarray([0.1, -0.2, 0.05, 0.02, 0.3, 0.0, -0.1], jnp.float32)
    r, k = 0.8, 5.0
    f = jax.jit(layer2.phase_stop)
    assert float(f(r, e, k)) == pytest.approx(float(layer2.phase_stop(r, e, k)), rel=1e-7)
    d = 1.0 + k * float(jnp.sum(e ** 2))
    g_e, g_k = jax.grad(f, argnums=(1, 2))(jnp.float32(r), e, jnp.float32(k))
    np.testing.assert_allclose(np.asarray(g_e), -r * k * 2 * np.asarray(e) / d ** 2, rtol=1e-5, atol=1e-8)
    assert float(g_k) == pytest.approx(-r * float(jnp.sum(e ** 2)) / d ** 2, rel=1e-5)
    # at zero error the derivative is finite (0): no sqrt in the norm
    g0 = jax.grad(layer2.phase_stop, argnums=1)(jnp.float32(r), jnp.zeros(7, jnp.float32), jnp.float32(k))
    np.testing.assert_array_equal(np.asarray(g0), np.zeros(7))


def test_tracking_error_layout_wraps_yaw_and_leaves_out_roll():
    lever = layer1.yaw_lever_m()
    offset = layer1.grasp_pose_offset()
    assert lever == pytest.approx(math.hypot(offset[0], offset[1]), rel=1e-12)
    ref = jnp.asarray([-1.0, 0.1, -0.3, -math.pi + 0.01, -0.05, 0.02, 0.0, 0.2], jnp.float32)
    pose = jnp.asarray([-1.2, 0.1, -0.1, math.pi - 0.01, -0.25, 0.0, 0.1, 1.5], jnp.float32)
    e = np.asarray(layer1.tracking_error(ref, pose, lever))
    np.testing.assert_allclose(e, [-0.2, 0.0, 0.2, -0.02 * lever, -0.2, -0.02, 0.1], atol=2e-6)


def test_the_phase_slows_and_is_never_reversed_forward_and_backward(skill):
    model = skill
    dt = 0.05
    e = jnp.full(7, 0.1, jnp.float32)  # ||e||^2 = 0.07 m^2
    k = 10.0
    mid = initial_state(model, model.attractors[1], phase=jnp.float32(0.5))
    for r in (1.0, -1.0):
        plain = layer2.advance_skill(model, mid, jnp.float32(r), dt, jnp.ones((), bool)).phase
        slow = layer2.advance_skill(model, mid, layer2.phase_stop(jnp.float32(r), e, k), dt, jnp.ones((), bool)).phase
        # exact clock: ln s_{k+1} - ln s_k = -alpha r dt / (1 + k ||e||^2)
        want = -float(model.alpha) * r * dt / (1.0 + k * 0.07)
        assert float(jnp.log(slow) - jnp.log(0.5)) == pytest.approx(want, rel=1e-4)
        assert np.sign(float(slow) - 0.5) == np.sign(float(plain) - 0.5) == -r  # the same direction, slower
        assert abs(float(slow) - 0.5) < abs(float(plain) - 0.5)


def test_phase_stop_and_tracking_error_reject_bad_inputs():
    with pytest.raises(ValueError, match="gain"):
        layer2.phase_stop(1.0, jnp.zeros(7), -1.0)
    with pytest.raises(ValueError, match="gain"):
        layer2.phase_stop(1.0, jnp.zeros(7), float("nan"))
    with pytest.raises(ValueError, match="error"):
        layer2.phase_stop(1.0, jnp.zeros((2, 7)), 1.0)
    with pytest.raises(ValueError, match="reference"):
        layer1.tracking_error(jnp.zeros(7), jnp.zeros(8), 1.0)
    with pytest.raises(ValueError, match="pose"):
        layer1.tracking_error(jnp.zeros(8), jnp.zeros(9), 1.0)
    with pytest.raises(ValueError, match="lever_m"):
        layer1.tracking_error(jnp.zeros(8), jnp.zeros(8), 0.0)
    # traced gains and errors pass (the mission's traced config): the checks are on concrete values only
    assert float(jax.jit(layer2.phase_stop)(1.0, jnp.ones(7), 1.0)) == pytest.approx(1.0 / 8.0)


def test_config_field_validation_and_traced():
    assert M.MissionConfig().phase_stop_gain == 0.0  # off by default: the old phase (MissionConfig's comment)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="phase_stop_gain"):
            M.MissionConfig(phase_stop_gain=bad)
    with pytest.raises(TypeError, match="phase_stop_gain"):
        M.MissionConfig(phase_stop_gain="1")
    static, numbers = M.split_config(M.MissionConfig(phase_stop_gain=3.0))
    assert "phase_stop_gain" not in M.STATIC_FIELDS and numbers["phase_stop_gain"].dtype == jnp.float32
    assert float(numbers["phase_stop_gain"]) == 3.0
    assert static == M.split_config(M.MissionConfig(phase_stop_gain=0.0))[0]  # one compilation for any gain
