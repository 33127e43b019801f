"""The zero-order TSK system (eq. 2 of Ahmadzadeh et al. 2013) and its exact gradient (eq. 5)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.numpy_baselines import tsk_output_numpy
from vjax.apprenticeship import tuning_objective
from vjax.fuzzy import (
    RFDM2_RULES,
    RFDM3_RULES,
    RuleBase,
    from_vector,
    make_params,
    rfdm2_hidden_reference,
    rfdm2_untuned,
    rfdm3_untuned,
    to_vector,
    tsk_output,
)

pytestmark = pytest.mark.usefixtures("x64")

ONE_INPUT = RuleBase(num_sets=(2,), table=(0, 1), num_outputs=2)


def test_hand_computed_one_input():
    params = make_params([(0.0, 1.0)], [(1.0, 1.0)], (1.0, -1.0), ONE_INPUT)
    z1, z2 = math.exp(-0.25**2), math.exp(-0.75**2)
    expected = (z1 - z2) / (z1 + z2)  # 0.24491866...
    assert float(tsk_output(params, ONE_INPUT, jnp.array([[0.25]]))[0]) == pytest.approx(expected, abs=1e-14)


def test_hand_computed_two_inputs_against_rule_loop():
    rules = RuleBase(num_sets=(2, 2), table=(0, 1, 1, 2), num_outputs=3)
    params = make_params([(0.0, 1.0), (0.2, 0.8)], [(0.5, 0.7), (0.3, 0.4)], (1.0, 0.0, -1.0), rules)
    x = np.array([0.3, 0.6])
    numerator = denominator = 0.0
    for a in range(2):
        for b in range(2):
            w = math.exp(-(((x[0] - (0.0, 1.0)[a]) / (0.5, 0.7)[a]) ** 2)) * math.exp(
                -(((x[1] - (0.2, 0.8)[b]) / (0.3, 0.4)[b]) ** 2))
            numerator += w * (1.0, 0.0, -1.0)[rules.table[2 * a + b]]
            denominator += w
    assert float(tsk_output(params, rules, jnp.asarray(x[None]))[0]) == pytest.approx(numerator / denominator,
                                                                                   abs=1e-14)


@pytest.mark.parametrize("rules, params", [(RFDM2_RULES, rfdm2_hidden_reference()), (RFDM3_RULES, rfdm3_untuned())])
def test_matches_independent_numpy(rules, params):
    x = np.random.default_rng(0).uniform(-0.2, 1.2, (50, rules.num_inputs))
    ours = np.asarray(tsk_output(params, rules, jnp.asarray(x)))
    theirs = tsk_output_numpy([np.asarray(c) for c in params.centres], [np.asarray(s) for s in params.widths],
                              np.asarray(params.outputs), rules.table, rules.num_sets, x)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-13)


def test_output_within_constants_and_no_zero_division():
    params = rfdm2_hidden_reference()
    x = jnp.asarray(np.random.default_rng(1).uniform(-50, 50, (2000, 2)))
    y = tsk_output(params, RFDM2_RULES, x)
    assert bool(jnp.all(jnp.isfinite(y)))
    assert float(y.min()) >= float(params.outputs.min()) - 1e-12
    assert float(y.max()) <= float(params.outputs.max()) + 1e-12
    # so far from every centre that every firing strength underflows to exactly 0
    far = tsk_output(params, RFDM2_RULES, jnp.array([[1e6, -1e6]]))
    assert bool(jnp.isfinite(far[0]))


def test_single_dominant_rule_returns_its_constant():
    params = make_params([(0.0, 0.5, 1.0), (0.0, 0.5, 1.0)], [(0.01,) * 3, (0.01,) * 3], (0.7, 0.1, -0.4),
                         RFDM2_RULES)
    for a, ca in enumerate((0.0, 0.5, 1.0)):
        for b, cb in enumerate((0.0, 0.5, 1.0)):
            out = float(tsk_output(params, RFDM2_RULES, jnp.array([[ca, cb]]))[0])
            assert out == pytest.approx(float(params.outputs[RFDM2_RULES.table[3 * a + b]]), abs=1e-12)


def test_vector_round_trip_and_positive_widths():
    params = rfdm2_hidden_reference()
    theta = to_vector(params)
    assert theta.shape == (RFDM2_RULES.num_parameters,) == (15,)
    back = from_vector(theta, RFDM2_RULES)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(back)):
        np.testing.assert_allclose(a, b, atol=1e-14)
    wild = from_vector(jnp.full(15, -30.0), RFDM2_RULES)
    assert all(bool(jnp.all(s > 0)) for s in wild.widths)


def test_jit_vmap_grad_agree_with_plain_call():
    params = rfdm2_hidden_reference()
    x = jnp.asarray(np.random.default_rng(2).uniform(0, 1, (7, 2)))
    plain = tsk_output(params, RFDM2_RULES, x)
    np.testing.assert_allclose(jax.jit(tsk_output, static_argnums=1)(params, RFDM2_RULES, x), plain, atol=1e-14)
    np.testing.assert_allclose(jax.vmap(lambda xi: tsk_output(params, RFDM2_RULES, xi))(x), plain, atol=1e-14)
    g_jit = jax.jit(jax.grad(lambda p: jnp.sum(tsk_output(p, RFDM2_RULES, x))))(params)
    g = jax.grad(lambda p: jnp.sum(tsk_output(p, RFDM2_RULES, x)))(params)
    for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(g_jit)):
        np.testing.assert_allclose(a, b, atol=1e-13)


def chain_rule_gradient(params, rules, x, y):
    """Eq. 5 written out by hand: dJ/dtheta = dJ/df * df/dZ * dZ/dtheta for J = 1/2 sum (f - y)^2."""
    c = [np.asarray(v) for v in params.centres]
    s = [np.asarray(v) for v in params.widths]
    out = np.asarray(params.outputs)
    grads_c = [np.zeros_like(v) for v in c]
    grads_s = [np.zeros_like(v) for v in s]
    grad_y = np.zeros_like(out)
    for u, target in zip(x, y):
        z = [np.exp(-(((u[i] - c[i]) / s[i]) ** 2)) for i in range(2)]
        w = np.outer(z[0], z[1])  # rule strengths on the grid
        yr = out[np.asarray(rules.table)].reshape(3, 3)
        total = w.sum()
        f = (w * yr).sum() / total
        dj_df = f - target
        for k in range(3):  # df/dy_k
            grad_y[k] += dj_df * (w * (np.asarray(rules.table).reshape(3, 3) == k)).sum() / total
        for i in range(2):  # df/dZ_ij = sum over rules that use set j of input i of (y_r - f) w_r / (Z_ij W)
            for j in range(3):
                rows = w[j, :] if i == 0 else w[:, j]
                yrow = yr[j, :] if i == 0 else yr[:, j]
                df_dz = ((yrow - f) * rows).sum() / (z[i][j] * total)
                dz_dc = z[i][j] * 2 * (u[i] - c[i][j]) / s[i][j] ** 2
                dz_ds = z[i][j] * 2 * (u[i] - c[i][j]) ** 2 / s[i][j] ** 3
                grads_c[i][j] += dj_df * df_dz * dz_dc
                grads_s[i][j] += dj_df * df_dz * dz_ds
    return grads_c, grads_s, grad_y


def test_grad_equals_hand_chain_rule_eq5():
    params = rfdm2_untuned()
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, (20, 2))
    y = rng.uniform(-1, 1, 20)

    def objective(p):
        return 0.5 * jnp.sum((tsk_output(p, RFDM2_RULES, jnp.asarray(x)) - y) ** 2)

    g = jax.grad(objective)(params)
    grads_c, grads_s, grad_y = chain_rule_gradient(params, RFDM2_RULES, x, y)
    for i in range(2):
        np.testing.assert_allclose(g.centres[i], grads_c[i], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(g.widths[i], grads_s[i], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(g.outputs, grad_y, rtol=1e-10, atol=1e-12)


def test_objective_gradient_matches_finite_differences():
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 1, (30, 2))
    y = rng.uniform(-1, 1, 30)
    objective = tuning_objective(RFDM2_RULES, x, y)
    theta = to_vector(rfdm2_hidden_reference())
    grad = jax.grad(lambda t: objective(t[None])[0])(theta)
    h = 1e-6
    for i in range(theta.shape[0]):
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (objective((theta + e)[None])[0] - objective((theta - e)[None])[0]) / (2 * h)
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-6, abs=1e-8)


# Table I of Ahmadzadeh et al. (ICRA 2013), typed from the paper as printed: rows sensor delay,
# columns relative movement; Forward = +1, Stop = 0, Backward = -1 (the untuned output constants, §V).
PAPER_TABLE_I = {
    "Low": {"Small": +1.0, "Medium": 0.0, "Big": -1.0},
    "Medium": {"Small": +1.0, "Medium": 0.0, "Big": -1.0},
    "High": {"Small": 0.0, "Medium": -1.0, "Big": -1.0},
}


def test_rfdm2_table_i():
    """Behaviour, not the stored table: with narrow sets, the RFDM evaluated at the centre of one
    (movement, delay) cell outputs that cell's rule constant from the paper's Table I (this also fixes
    which input column is the movement and which the delay)."""
    centres = (0.0, 0.5, 1.0)
    params = make_params([centres, centres], [(0.05,) * 3, (0.05,) * 3], (1.0, 0.0, -1.0), RFDM2_RULES)
    for delay_index, delay in enumerate(("Low", "Medium", "High")):
        for movement_index, movement in enumerate(("Small", "Medium", "Big")):
            x = jnp.array([[centres[movement_index], centres[delay_index]]])
            assert float(tsk_output(params, RFDM2_RULES, x)[0]) == pytest.approx(
                PAPER_TABLE_I[delay][movement], abs=1e-12), (delay, movement)
    assert RFDM3_RULES.num_rules == 36 and RFDM3_RULES.num_outputs == 7


def test_validation_keeps_vmap_over_parameters_and_checks_concrete_ones():
    """Issue 10: tsk_output validates its arguments, yet vmapped over parameter vectors (traced widths:
    only shapes can be checked) it equals the loop of plain, fully validated calls."""
    thetas = to_vector(rfdm2_hidden_reference())[None] + 0.05 * jnp.asarray(
        np.random.default_rng(5).standard_normal((4, RFDM2_RULES.num_parameters)))
    x = jnp.asarray(np.random.default_rng(6).uniform(0, 1, (6, 2)))
    batched = jax.vmap(lambda t: tsk_output(from_vector(t, RFDM2_RULES), RFDM2_RULES, x))(thetas)
    looped = [tsk_output(from_vector(t, RFDM2_RULES), RFDM2_RULES, x) for t in thetas]
    np.testing.assert_allclose(batched, np.stack(looped), rtol=0, atol=1e-14)
    bad = rfdm2_hidden_reference()
    bad = bad.replace(widths=(bad.widths[0].at[0].set(0.0), bad.widths[1]))
    with pytest.raises(ValueError, match=r"params\.widths\[0\]"):
        tsk_output(bad, RFDM2_RULES, x)
