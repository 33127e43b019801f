"""Bad input gets a clear ValueError at the public boundary."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import apprenticeship, tutor
from vjax.fuzzy import RFDM2_RULES, RuleBase, force_torque_level, make_params, rfdm2_untuned, to_vector
from vjax.optim import CMAES, GradientDescent, ModifiedPrice, make_optimiser


def test_rule_table_must_match_the_sets():
    with pytest.raises(ValueError, match="9 cells"):
        RuleBase(num_sets=(3, 3), table=(0, 1, 2), num_outputs=3)
    with pytest.raises(ValueError, match="outside"):
        RuleBase(num_sets=(2,), table=(0, 5), num_outputs=3)
    with pytest.raises(ValueError, match="at least one input"):
        RuleBase(num_sets=(), table=(), num_outputs=1)


def test_non_positive_or_nan_parameters():
    with pytest.raises(ValueError, match="widths must be > 0"):
        make_params([(0, 0.5, 1), (0, 0.5, 1)], [(0.3, 0.0, 0.3), (0.3,) * 3], (1, 0, -1), RFDM2_RULES)
    with pytest.raises(ValueError, match="finite"):
        make_params([(0, np.nan, 1), (0, 0.5, 1)], [(0.3,) * 3, (0.3,) * 3], (1, 0, -1), RFDM2_RULES)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        make_params([(0, 1), (0, 0.5, 1)], [(0.3,) * 2, (0.3,) * 3], (1, 0, -1), RFDM2_RULES)


def test_objective_rejects_bad_data():
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.zeros((10, 3)), np.zeros(10))
    with pytest.raises(ValueError, match="NaN or inf"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.full((10, 2), np.nan), np.zeros(10))
    with pytest.raises(ValueError, match="targets"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.zeros((10, 2)), np.zeros(9))
    with pytest.raises(ValueError, match="targets"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.zeros((3, 2)), np.array([0.0, np.inf, 1.0]))


def test_optimiser_arguments():
    objective = lambda x: jnp.sum(x**2, -1)  # noqa: E731
    with pytest.raises(ValueError, match="unknown optimiser"):
        make_optimiser("newton")
    with pytest.raises(ValueError, match="budget"):
        GradientDescent().run(None, objective, jnp.zeros(2), 0)
    with pytest.raises(ValueError, match="flat vector"):
        CMAES().run(jax.random.key(0), objective, jnp.zeros((2, 2)), 5)
    with pytest.raises(ValueError, match="NaN"):
        CMAES().run(jax.random.key(0), objective, jnp.array([0.0, jnp.nan]), 5)
    with pytest.raises(ValueError, match="box"):
        ModifiedPrice().run(jax.random.key(0), objective, jnp.zeros(2), 5)
    with pytest.raises(ValueError, match="lower bound must be <"):
        ModifiedPrice().run(jax.random.key(0), objective, jnp.zeros(2), 5, (jnp.ones(2), jnp.zeros(2)))
    with pytest.raises(ValueError, match="selection"):
        ModifiedPrice(selection="best").run(jax.random.key(0), objective, jnp.zeros(2), 5, (-jnp.ones(2), jnp.ones(2)))
    with pytest.raises(ValueError, match="unknown gradient-descent method"):
        GradientDescent(method="newton").run(None, objective, jnp.zeros(2), 5)


def test_session_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown tutor"):
        tutor.simulate_session(jax.random.key(0), tutor.SessionConfig(duration_s=5.0), "robot")
    with pytest.raises(ValueError, match="drop_probability"):
        tutor.SessionConfig(drop_probability=1.5)
    with pytest.raises(ValueError, match="num_inputs"):
        tutor.simulate_session(jax.random.key(0), tutor.SessionConfig(duration_s=5.0), "tsk", num_inputs=4)
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a tutor session"):
        tutor.load_session(tmp_path / "other.npz")


def test_force_torque_level_eq3():
    # |F| = 6 N, |T| = 0.9 N m -> (6 + 10 * 0.9) / 30 = 0.5; saturates at 1
    assert float(force_torque_level(jnp.array([0.0, 6.0, 0.0]), jnp.array([0.9, 0.0, 0.0]))) == pytest.approx(0.5)
    assert float(force_torque_level(jnp.array([100.0, 0, 0]), jnp.zeros(3))) == 1.0
    assert to_vector(rfdm2_untuned()).shape == (15,)
