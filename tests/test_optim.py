"""Every optimiser behind the one interface: reaches known minima, vmaps, counts, records history."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.optim import CMAES, CrossEntropyMethod, DifferentialEvolution, GradientDescent, ModifiedPrice, SimulatedAnnealing
from vjax.optim.price import halton_points, quadratic_point
from vjax.optim.test_functions import TEST_FUNCTIONS

BRANIN = TEST_FUNCTIONS["branin"]


def run_many(optimiser, problem, iterations, seeds=4, x0=None):
    bounds = problem.bounds()
    x0 = 0.5 * (bounds[0] + bounds[1]) if x0 is None else x0
    fn = jax.jit(jax.vmap(lambda k: optimiser.run(k, problem.function, x0, iterations, bounds)))
    return fn(jax.random.split(jax.random.key(0), seeds))


@pytest.mark.parametrize(
    "optimiser, problem, iterations, min_success",
    [
        (CMAES(initial_std=3.0, population_size=8), "branin", 150, 1.0),
        (CMAES(initial_std=1.0, population_size=16), "goldstein_price", 150, 1.0),
        (CMAES(initial_std=1.0, population_size=16), "rosenbrock5", 400, 1.0),
        (CrossEntropyMethod(initial_std=5.0, num_samples=100), "branin", 60, 1.0),
        (DifferentialEvolution(population_size=20), "branin", 150, 1.0),
        (SimulatedAnnealing(initial_std=2.0, final_std=0.001), "branin", 3000, 0.75),
        (ModifiedPrice(population_size=50), "branin", 2000, 1.0),
        (ModifiedPrice(population_size=50), "goldstein_price", 2000, 1.0),
        (ModifiedPrice(population_size=75, outside="redraw"), "hartman3", 2000, 1.0),
        (ModifiedPrice(population_size=75), "hartman3", 2000, 0.75),  # projection can stall on a face
    ],
    ids=lambda v: getattr(v, "name", str(v)),
)
def test_reaches_known_minimum(optimiser, problem, iterations, min_success):
    problem = TEST_FUNCTIONS[problem]
    result = run_many(optimiser, problem, iterations)
    assert float(jnp.mean(problem.solved(result.best_value))) >= min_success
    # the reported best is a real point with that value
    np.testing.assert_allclose(problem.function(result.best_x), result.best_value, rtol=1e-5)


@pytest.mark.parametrize("method", ["sgd", "adam"])
def test_gradient_descent_on_quadratic(method):
    a = jnp.array([1.0, 4.0, 9.0])
    objective = lambda x: 0.5 * jnp.sum(a * x**2, -1)  # noqa: E731
    result = GradientDescent(0.1 if method == "sgd" else 0.05, method).run(None, objective, jnp.ones(3), 300)
    assert float(result.best_value) < 1e-8
    assert int(result.evaluations) == 301
    if method == "sgd":  # x_k = (1 - alpha a)^k exactly (eq. 3)
        expected = 0.5 * jnp.sum(a * (1 - 0.1 * a) ** (2 * 299))
        assert float(result.history.best_value[-1]) == pytest.approx(float(expected), rel=1e-4)


def test_gradient_descent_divergence_is_reported_not_hidden():
    objective = lambda x: jnp.sum(x**2, -1)  # noqa: E731
    result = GradientDescent(1.5).run(None, objective, jnp.ones(2), 50)  # |1 - 2 alpha| > 1 diverges
    assert float(result.best_value) == pytest.approx(2.0)  # the start stays the best point
    assert float(result.history.best_value[-1]) == pytest.approx(2.0)


OPTIMISERS = [
    GradientDescent(0.01, "adam"),
    CrossEntropyMethod(initial_std=2.0, num_samples=20),
    CMAES(initial_std=2.0),
    ModifiedPrice(population_size=20),
    SimulatedAnnealing(initial_std=1.0),
    DifferentialEvolution(population_size=10),
]


@pytest.mark.parametrize("optimiser", OPTIMISERS, ids=lambda o: o.name)
def test_vmapped_runs_equal_individual_runs(optimiser):
    bounds = BRANIN.bounds()
    keys = jax.random.split(jax.random.key(3), 3)
    starts = jnp.array([[0.0, 5.0], [2.0, 7.0], [-3.0, 10.0]])
    run = lambda k, x: optimiser.run(k, BRANIN.function, x, 40, bounds)  # noqa: E731
    batched = jax.jit(jax.vmap(run))(keys, starts)
    for i in range(3):
        single = jax.jit(run)(keys[i], starts[i])
        np.testing.assert_allclose(batched.best_value[i], single.best_value, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(batched.best_x[i], single.best_x, rtol=1e-4, atol=1e-5)
        assert int(batched.evaluations[i]) == int(single.evaluations)


@pytest.mark.parametrize("optimiser", OPTIMISERS, ids=lambda o: o.name)
def test_history_is_monotone_and_counts_evaluations(optimiser):
    bounds = BRANIN.bounds()
    result = jax.jit(lambda k: optimiser.run(k, BRANIN.function, jnp.array([0.0, 5.0]), 30, bounds))(jax.random.key(1))
    h = result.history
    assert h.best_value.shape == (30,) and h.evaluations.shape == (30,) and h.best_x.shape == (30, 2)
    assert bool(jnp.all(jnp.diff(h.best_value) <= 0))
    assert bool(jnp.all(jnp.diff(h.evaluations) >= 0))
    assert float(result.best_value) <= float(h.best_value[-1]) + 1e-6
    np.testing.assert_allclose(BRANIN.function(h.best_x), h.best_value, rtol=1e-5)


def test_fixed_evaluation_counts():
    bounds = BRANIN.bounds()
    x0 = jnp.array([0.0, 5.0])
    assert int(CMAES(population_size=6).run(jax.random.key(0), BRANIN.function, x0, 10, bounds).evaluations) == 60
    assert int(CrossEntropyMethod(num_samples=30).run(jax.random.key(0), BRANIN.function, x0, 10, bounds).evaluations) == 300
    assert int(DifferentialEvolution(population_size=8).run(jax.random.key(0), BRANIN.function, x0, 10, bounds).evaluations) == 88
    price = ModifiedPrice(population_size=20).run(jax.random.key(0), BRANIN.function, x0, 10, bounds)
    assert 20 <= int(price.evaluations) <= 40


def test_gd_learning_rate_is_a_leaf_for_sweeps():
    objective = lambda x: jnp.sum(x**2, -1)  # noqa: E731
    rates = jnp.array([0.01, 0.1, 0.3])
    batched = jax.vmap(lambda r: GradientDescent(r).run(None, objective, jnp.ones(2), 20))(rates)
    for i, r in enumerate(rates):
        np.testing.assert_allclose(batched.best_value[i], GradientDescent(float(r)).run(None, objective, jnp.ones(2), 20).best_value, rtol=1e-6)


def test_halton_points_are_the_radical_inverse():
    points = halton_points(4, 2)
    np.testing.assert_allclose(points[:, 0], [0.5, 0.25, 0.75, 0.125])
    np.testing.assert_allclose(points[:, 1], [1 / 3, 2 / 3, 1 / 9, 4 / 9])


def test_quadratic_step_finds_a_parabolas_vertex():
    # f(x) = (x - 0.3)^2 + 1 per coordinate: the three-point step lands exactly on the vertex
    xs = jnp.array([[0.0, 1.0], [1.0, 2.0], [-1.0, -2.0]])
    fs = jnp.array([0.09 + 1, 0.49 + 1, 1.69 + 1])
    q = quadratic_point(xs[:, :1], fs)
    np.testing.assert_allclose(q, [0.3], atol=1e-6)
    # degenerate coordinate (all equal) keeps the best point's value
    q2 = quadratic_point(jnp.array([[0.5], [0.5], [0.5]]), fs)
    np.testing.assert_allclose(q2, [0.5])


@pytest.mark.parametrize("option", [
    {"selection": "uniform"}, {"centroid": "all"}, {"reflected": "worst"}, {"outside": "redraw"},
    {"initial_population": "uniform"}, {"quadratic_step": False},
])
def test_every_price_variant_solves_branin(option):
    result = run_many(ModifiedPrice(population_size=50, **option), BRANIN, 3000, seeds=3)
    assert float(jnp.mean(BRANIN.solved(result.best_value))) == 1.0
