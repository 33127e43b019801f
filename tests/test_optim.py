"""Every optimiser behind the one interface: reaches known minima, vmaps, counts, records history,
reports its status, checks its arguments; CRS2-LM; CMA-ES with IPOP / BIPOP restarts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.optim import (
    CMAES,
    ControlledRandomSearch,
    CrossEntropyMethod,
    DifferentialEvolution,
    GradientDescent,
    ModifiedPrice,
    SimulatedAnnealing,
    status_summary,
)
from vjax.optim.base import padded_objective
from vjax.optim.cma_restarts import strategy_parameters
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
        (ControlledRandomSearch(), "hartman3", 2000, 1.0),
        (ControlledRandomSearch(), "rosenbrock5", 6000, 1.0),
        (CMAES(initial_std=1.0, population_size=8, restarts="ipop"), "hartman6", 400, 1.0),
        (CMAES(initial_std=1.0, population_size=8, restarts="bipop"), "branin", 150, 1.0),
    ],
    ids=lambda v: getattr(v, "name", str(v)),
)
def test_reaches_known_minimum(optimiser, problem, iterations, min_success):
    problem = TEST_FUNCTIONS[problem]
    result = run_many(optimiser, problem, iterations)
    assert float(jnp.mean(problem.solved(result.best_value))) >= min_success
    # the reported best is a real point with that value
    np.testing.assert_allclose(problem.function(result.best_x), result.best_value, rtol=1e-5, atol=1e-10)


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
    assert bool(result.status.stalled)  # ... and the status says so
    assert "stalled" in status_summary(result, "GD")


def test_gradient_descent_steps_back_from_a_nan_region():
    """A step into a region where the objective is NaN is not taken: back to the last finite point with a
    halved step. Before, the iterate became NaN and the start (value 4 D) was returned as the best."""
    def objective(x):  # minimum 0 at x = 2, NaN beyond 3 in the first coordinate
        return jnp.where(x[:, 0] > 3.0, jnp.nan, jnp.sum((x - 2.0) ** 2, -1))
    result = GradientDescent(0.9).run(None, objective, jnp.zeros(2), 60)  # first step lands on x = 3.6
    assert float(result.best_value) < 1e-8
    np.testing.assert_allclose(result.best_x, [2.0, 2.0], atol=1e-4)
    assert int(result.status.skipped_steps) >= 1 and bool(result.status.diverged)
    assert int(result.status.non_finite) >= 1
    assert "diverged" in status_summary(result)


def test_gradient_descent_with_a_nan_gradient_at_the_start_reports_every_step():
    objective = lambda x: jnp.sqrt(jnp.sum(x**2, -1))  # noqa: E731  (gradient 0/0 at the origin)
    result = GradientDescent(0.1).run(None, objective, jnp.zeros(3), 10)
    assert int(result.status.skipped_steps) == 10 and bool(result.status.diverged)
    np.testing.assert_allclose(result.best_x, 0.0)
    assert "10 steps skipped" in status_summary(result)


def rotated_quadratic(eigenvalues, seed=0):
    """J(x) = 1/2 x^T A x - b^T x with A = Q diag(eigenvalues) Q^T (Q a random rotation): (J, A, b)."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(len(eigenvalues), len(eigenvalues))))
    a = (q * np.asarray(eigenvalues)) @ q.T
    b = rng.normal(size=len(eigenvalues))
    aj, bj = jnp.asarray(a), jnp.asarray(b)
    return (lambda x: 0.5 * jnp.einsum("pi,ij,pj->p", x, aj, x) - x @ bj), a, b


def test_armijo_gd_converges_to_the_minimiser_of_a_quadratic_where_the_fixed_step_diverges(x64):
    """In float64: in float32 the Armijo test cannot see a decrease below ~eps |J| (the search then stays),
    which would leave errors ~1e-4 in the flattest direction."""
    objective, a, b = rotated_quadratic([1.0, 4.0, 20.0])
    minimiser = np.linalg.solve(a, b)
    minimum = -0.5 * b @ minimiser
    armijo = GradientDescent(1.0, step_rule="armijo").run(None, objective, jnp.zeros(3), 400)
    assert armijo.best_x.dtype == jnp.float64
    np.testing.assert_allclose(armijo.best_x, minimiser, atol=1e-6)
    assert float(armijo.best_value) == pytest.approx(minimum, abs=1e-10)
    assert int(armijo.status.non_finite) == 0 and int(armijo.status.skipped_steps) == 0
    # the same first step as a fixed rate: 1.0 > 2 / 20, so eq. 3 with it diverges from the start
    fixed = GradientDescent(1.0).run(None, objective, jnp.zeros(3), 400)
    assert float(fixed.best_value) == 0.0 and bool(fixed.status.stalled)


def test_armijo_gd_takes_only_steps_of_sufficient_decrease():
    """Every step satisfies J(x_k+1) <= J(x_k) + c grad J(x_k) . (x_k+1 - x_k) < J(x_k): each iterate is a new
    best, so history.best_x is the path of the iterates (Rosenbrock from (-1.2, 1), a curved valley)."""
    rosenbrock = lambda x: (1 - x[:, 0]) ** 2 + 100 * (x[:, 1] - x[:, 0] ** 2) ** 2  # noqa: E731
    c = 0.3  # a demanding constant, so that the check below is not met by any descent step
    x0 = jnp.array([-1.2, 1.0])
    result = GradientDescent(1.0, step_rule="armijo", sufficient_decrease=c).run(None, rosenbrock, x0, 300)
    path = np.concatenate([np.asarray(x0)[None], np.asarray(result.history.best_x)])
    values = np.asarray(rosenbrock(jnp.asarray(path)), dtype=np.float64)
    assert np.all(np.diff(values) < 0)  # strictly monotone
    grads = np.asarray(jax.vmap(jax.grad(lambda x: rosenbrock(x[None])[0]))(jnp.asarray(path[:-1])))
    predicted = np.sum(grads * np.diff(path, axis=0), axis=1)
    assert np.all(values[1:] <= values[:-1] + c * predicted + 1e-6 * np.abs(values[:-1]))
    assert float(result.best_value) < float(values[0]) * 1e-2
    # cost: one value and gradient a step plus one value per trial, never more than the budget says
    steps = np.diff(np.concatenate([[1], np.asarray(result.history.evaluations)]))
    assert steps.min() >= 2 and steps.max() <= 30 + 2
    assert int(result.evaluations) == int(result.history.evaluations[-1]) <= int(result.status.budget) == 1 + 300 * 32


def test_armijo_gd_on_a_box_reaches_the_projected_minimiser(x64):
    """A separable quadratic whose minimiser lies outside the box: the constrained minimiser is its clip."""
    a, centre = jnp.array([1.0, 10.0, 3.0]), jnp.array([2.0, -3.0, 0.25])
    objective = lambda x: 0.5 * jnp.sum(a * (x - centre) ** 2, -1)  # noqa: E731
    lower, upper = jnp.full(3, -1.0), jnp.full(3, 1.0)
    result = GradientDescent(1.0, step_rule="armijo").run(None, objective, jnp.zeros(3), 200, (lower, upper))
    assert result.best_x.dtype == jnp.float64
    np.testing.assert_allclose(result.best_x, jnp.clip(centre, lower, upper), atol=1e-6)


def test_armijo_gd_rejects_a_trial_in_a_nan_region_without_skipping_the_step():
    def objective(x):  # minimum 0 at x = 2, NaN beyond 3 in the first coordinate
        return jnp.where(x[:, 0] > 3.0, jnp.nan, jnp.sum((x - 2.0) ** 2, -1))
    result = GradientDescent(0.9, step_rule="armijo").run(None, objective, jnp.zeros(2), 60)  # 1st trial: x = 3.6
    np.testing.assert_allclose(result.best_x, [2.0, 2.0], atol=1e-5)
    assert int(result.status.non_finite) >= 1
    assert int(result.status.skipped_steps) == 0 and not bool(result.status.diverged)


def test_armijo_gd_with_a_nan_gradient_at_the_start_reports_every_step():
    objective = lambda x: jnp.sqrt(jnp.sum(x**2, -1))  # noqa: E731  (gradient 0/0 at the origin)
    result = GradientDescent(0.1, step_rule="armijo").run(None, objective, jnp.zeros(3), 10)
    assert int(result.status.skipped_steps) == 10 and bool(result.status.diverged)
    np.testing.assert_allclose(result.best_x, 0.0)


def test_armijo_settings_are_leaves_and_max_step_caps_the_step():
    """vmap over the first step and the Armijo constant equals the plain calls; with max_step = 0.1 and
    a first step of 0.1 every step on 1/2 x^2 is 0.1 (always accepted), so x_k = 0.9^k exactly."""
    objective = lambda x: 0.5 * jnp.sum(x**2, -1)  # noqa: E731
    rates, cs = jnp.array([0.1, 0.5, 2.0]), jnp.array([1e-4, 0.1, 0.4])
    run = lambda r, c: GradientDescent(r, step_rule="armijo", sufficient_decrease=c).run(None, objective, jnp.ones(2), 15)  # noqa: E731
    batched = jax.jit(jax.vmap(run))(rates, cs)
    for i in range(3):
        single = run(float(rates[i]), float(cs[i]))
        np.testing.assert_allclose(batched.best_value[i], single.best_value, rtol=1e-6)
        assert int(batched.evaluations[i]) == int(single.evaluations)
    capped = GradientDescent(0.1, step_rule="armijo", max_step=0.1).run(None, objective, jnp.ones(2), 20)
    np.testing.assert_allclose(capped.history.best_x[:, 0], 0.9 ** np.arange(1, 21), rtol=1e-5)
    assert int(capped.evaluations) == 1 + 20 * 2


def nan_holes(x):
    """The sphere in [-5, 5]^2 with NaN on 1 % of the box: cells of side 0.25 whose hashed index is 0 mod 100."""
    cell = jnp.floor((x + 5.0) / 0.25).astype(jnp.int32)
    hashed = (cell[..., 0] * 7919 + cell[..., 1] * 104729) % 100
    return jnp.where(hashed == 0, jnp.nan, jnp.sum(x**2, -1))


def test_the_nan_holes_cover_one_percent_of_the_box_and_not_the_minimum():
    points = jax.random.uniform(jax.random.key(0), (100_000, 2), minval=-5.0, maxval=5.0)
    assert 0.008 < float(jnp.mean(jnp.isnan(nan_holes(points)))) < 0.012
    assert float(nan_holes(jnp.zeros((1, 2)))[0]) == 0.0
    assert bool(jnp.isnan(nan_holes(jnp.array([[-3.1, 0.9]])))[0])


@pytest.mark.parametrize("optimiser", [ModifiedPrice(population_size=50), ControlledRandomSearch()],
                         ids=lambda o: o.name)
def test_price_family_keeps_searching_where_the_objective_is_nan(optimiser):
    """x0 lies in a NaN cell, so every initial set holds a non-finite member: before, the spread was
    infinite and Modified Price stopped after its initial set (m evaluations) far from the minimum."""
    bounds = (-5.0 * jnp.ones(2), 5.0 * jnp.ones(2))
    x0 = jnp.array([-3.1, 0.9])
    run = jax.jit(jax.vmap(lambda k: optimiser.run(k, nan_holes, x0, 2000, bounds)))
    result = run(jax.random.split(jax.random.key(0), 6))
    assert float(jnp.max(result.best_value)) < 1e-6
    m = optimiser.population(2)
    assert int(jnp.min(result.evaluations)) > 10 * m
    assert int(jnp.min(result.status.non_finite)) >= 1
    assert "non-finite objective values" in status_summary(result)


def test_status_summary_is_none_for_a_clean_run_and_counts_runs():
    bounds = BRANIN.bounds()
    result = CMAES(initial_std=3.0).run(jax.random.key(0), BRANIN.function, jnp.array([0.0, 5.0]), 20, bounds)
    assert status_summary(result) is None
    assert int(result.status.budget) == 160 and int(result.status.non_finite) == 0
    assert not bool(result.status.stalled) and not bool(result.status.diverged)
    failing = lambda x: jnp.full(x.shape[0], jnp.nan)  # noqa: E731
    runs = jax.vmap(lambda k: CrossEntropyMethod(initial_std=1.0, num_samples=10).run(k, failing, jnp.ones(2), 5))(
        jax.random.split(jax.random.key(0), 3))
    np.testing.assert_array_equal(runs.status.non_finite, [50, 50, 50])
    text = status_summary(runs, "CEM")
    assert text.startswith("CEM: 3 of 3 runs found no finite objective value; 3 of 3 runs met non-finite "
                           "objective values (150 of 150 evaluations")
    with pytest.raises(TypeError, match="OptimiserResult"):
        status_summary(runs.history)


OPTIMISERS = [
    GradientDescent(0.01, "adam"),
    GradientDescent(0.5, step_rule="armijo", name="GD-Armijo"),
    CrossEntropyMethod(initial_std=2.0, num_samples=20),
    CMAES(initial_std=2.0),
    CMAES(initial_std=2.0, restarts="ipop", name="IPOP-CMA-ES"),
    ModifiedPrice(population_size=20),
    ControlledRandomSearch(),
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
    assert 20 <= int(price.evaluations) <= 40 and int(price.status.budget) == 40
    crs = ControlledRandomSearch().run(jax.random.key(0), BRANIN.function, x0, 10, bounds)
    assert int(crs.evaluations) == 30 + 10 == int(crs.status.budget)  # N = 10 (n + 1), then one a trial
    ipop = CMAES(population_size=6, restarts="ipop").run(jax.random.key(0), BRANIN.function, x0, 10, bounds)
    assert int(ipop.evaluations) == 60 == int(ipop.status.budget)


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


# ------------------------------------------------------------------------------------------------------
# argument and hyperparameter checks: one regression test per bad input (issue 10)

def sphere(x):
    return jnp.sum(x**2, -1)


BOX2 = (-jnp.ones(2), jnp.ones(2))
ALL = [GradientDescent(0.1), GradientDescent(0.1, step_rule="armijo", name="GD-Armijo"), CrossEntropyMethod(num_samples=8), CMAES(), CMAES(restarts="ipop"),
       ModifiedPrice(population_size=8), ControlledRandomSearch(), SimulatedAnnealing(),
       DifferentialEvolution(population_size=8)]


@pytest.mark.parametrize("build, error, match", [
    (lambda: CMAES(initial_std=0.0), ValueError, "initial_std: expected values in"),
    (lambda: CMAES(initial_std=-1.0), ValueError, "initial_std"),
    (lambda: CMAES(initial_std=float("nan")), ValueError, "initial_std: expected finite values"),
    (lambda: CMAES(boundary_penalty=-1.0), ValueError, "boundary_penalty"),
    (lambda: SimulatedAnnealing(initial_std=0.0), ValueError, "initial_std"),
    (lambda: SimulatedAnnealing(temperature_decay=1.5), ValueError, "temperature_decay"),
    (lambda: GradientDescent(float("nan")), ValueError, "learning_rate: expected finite values"),
    (lambda: GradientDescent(-0.1), ValueError, "learning_rate"),
    (lambda: GradientDescent(True), TypeError, "learning_rate: expected real numbers"),
    (lambda: GradientDescent("0.1"), TypeError, "learning_rate"),
    (lambda: GradientDescent(0.1, step_rule="armijo", sufficient_decrease=0.0), ValueError, "sufficient_decrease"),
    (lambda: GradientDescent(0.1, step_rule="armijo", sufficient_decrease=1.0), ValueError, "sufficient_decrease"),
    (lambda: GradientDescent(0.1, step_rule="armijo", backtrack_factor=1.0), ValueError, "backtrack_factor"),
    (lambda: GradientDescent(0.1, step_rule="armijo", step_growth=0.5), ValueError, "step_growth"),
    (lambda: GradientDescent(0.1, step_rule="armijo", max_step=0.0), ValueError, "max_step"),
    (lambda: CrossEntropyMethod(elite_fraction=0.0), ValueError, "elite_fraction"),
    (lambda: CrossEntropyMethod(elite_fraction=1.5), ValueError, "elite_fraction"),
    (lambda: CrossEntropyMethod(elite_fraction=0.001, num_samples=100), ValueError, "0 elites"),
    (lambda: CrossEntropyMethod(initial_std=0.0), ValueError, "initial_std"),
    (lambda: DifferentialEvolution(crossover_rate=1.2, population_size=8), ValueError, "crossover_rate"),
    (lambda: DifferentialEvolution(differential_weight=0.0, population_size=8), ValueError, "differential_weight"),
    (lambda: ModifiedPrice(omega=0.0, population_size=8), ValueError, "omega"),
    (lambda: ModifiedPrice(tolerance=-1.0, population_size=8), ValueError, "tolerance"),
    (lambda: ControlledRandomSearch(tolerance=float("inf")), ValueError, "tolerance"),
], ids=lambda v: v if isinstance(v, str) else "")
def test_bad_hyperparameters_are_refused_before_the_run(build, error, match):
    optimiser = build()
    with pytest.raises(error, match=match):
        optimiser.run(jax.random.key(0), sphere, jnp.zeros(2), 5, BOX2)


@pytest.mark.parametrize("build, error, match", [
    (lambda: CMAES(population_size=1), ValueError, "population_size: expected an integer >= 2"),
    (lambda: GradientDescent(step_rule="wolfe"), ValueError, "step_rule"),
    (lambda: GradientDescent(method="adam", step_rule="armijo"), ValueError, "step_rule: expected 'fixed' with"),
    (lambda: GradientDescent(step_rule="armijo", max_backtracks=0), ValueError, "max_backtracks"),
    (lambda: CMAES(population_size=8.0), TypeError, "population_size: expected an integer"),
    (lambda: CMAES(population_size=True), TypeError, "population_size"),
    (lambda: CMAES(restarts="lbfgs"), ValueError, "restarts"),
    (lambda: CMAES(max_restarts=-1), ValueError, "max_restarts"),
    (lambda: CMAES(restart_from="somewhere"), ValueError, "restart_from"),
    (lambda: CrossEntropyMethod(num_samples=1), ValueError, "num_samples"),
    (lambda: DifferentialEvolution(population_size=3), ValueError, "population_size: expected an integer >= 4"),
    (lambda: SimulatedAnnealing(population_size=0), ValueError, "population_size"),
    (lambda: ModifiedPrice(population_size=2), ValueError, "population_size"),
    (lambda: ControlledRandomSearch(population_size=2), ValueError, "population_size"),
    (lambda: ControlledRandomSearch(initial_population="sobol"), ValueError, "initial_population"),
    (lambda: DifferentialEvolution(strategy="best/2/exp"), ValueError, "unknown DE strategy"),
], ids=lambda v: v if isinstance(v, str) else "")
def test_bad_static_settings_are_refused_at_construction(build, error, match):
    with pytest.raises(error, match=match):
        build()


def test_price_population_too_small_for_the_dimension():
    with pytest.raises(ValueError, match="population_size: expected an integer >= D \\+ 2 = 7"):
        ControlledRandomSearch(population_size=6).run(jax.random.key(0), sphere, jnp.zeros(5), 5,
                                                      (-jnp.ones(5), jnp.ones(5)))


def test_traced_hyperparameters_are_not_value_checked():
    """Under vmap the leaves are tracers: their values cannot be checked and are not (documented)."""
    stds = jnp.array([0.5, 1.0])
    result = jax.vmap(lambda s: CMAES(initial_std=s).run(jax.random.key(0), sphere, jnp.ones(2), 5))(stds)
    assert result.best_value.shape == (2,)


@pytest.mark.parametrize("optimiser", ALL, ids=lambda o: o.name)
def test_num_iterations_must_be_an_int_not_a_bool(optimiser):
    with pytest.raises(TypeError, match="num_iterations"):
        optimiser.run(jax.random.key(0), sphere, jnp.zeros(2), True, BOX2)
    with pytest.raises(TypeError, match="num_iterations"):
        optimiser.run(jax.random.key(0), sphere, jnp.zeros(2), 5.0, BOX2)


@pytest.mark.parametrize("optimiser", ALL, ids=lambda o: o.name)
@pytest.mark.parametrize("objective, match", [
    (lambda x: jnp.sum(x**2, -1, keepdims=True), "drop the trailing axis"),
    (lambda x: jnp.sum(x**2), "a scalar"),
    (lambda x: (jnp.sum(x**2, -1), 0.0), "one array"),
    (lambda x: jnp.sum(x**2, -1) > 0, "floating values"),
])
def test_objective_of_the_wrong_shape_is_refused_before_the_scan(optimiser, objective, match):
    with pytest.raises(ValueError, match=match):
        optimiser.run(jax.random.key(0), objective, jnp.zeros(2), 5, BOX2)


@pytest.mark.parametrize("optimiser", [o for o in ALL if not isinstance(o, GradientDescent)], ids=lambda o: o.name)
@pytest.mark.parametrize("key, error, match", [
    (0, TypeError, "key .*expected a PRNG key"),
    (None, TypeError, "key .*expected a PRNG key"),
    (np.zeros(2, np.float32), TypeError, "dtype float32"),
    (jax.random.split(jax.random.key(0), 3), ValueError, "a batch of shape \\(3,\\)"),
])
def test_a_key_that_is_not_one_prng_key_is_refused(optimiser, key, error, match):
    with pytest.raises(error, match=match):
        optimiser.run(key, sphere, jnp.zeros(2), 5, BOX2)


def test_a_raw_uint32_key_is_accepted():
    result = CMAES().run(jax.random.PRNGKey(0), sphere, jnp.zeros(2), 3, BOX2)
    assert int(result.evaluations) == 24


@pytest.mark.parametrize("optimiser", ALL, ids=lambda o: o.name)
@pytest.mark.parametrize("x0, bounds, error, match", [
    (jnp.zeros((2, 2)), BOX2, ValueError, "flat vector"),
    (jnp.array([0.0, jnp.nan]), BOX2, ValueError, "NaN"),
    (None, BOX2, TypeError, "x0"),
    (jnp.zeros(2), (-jnp.ones(3), jnp.ones(3)), ValueError, "expected shape \\(\\) or \\(1,\\) or \\(2,\\)"),
    (jnp.zeros(2), (jnp.ones(2), -jnp.ones(2)), ValueError, "expected every lower bound < its upper bound"),
    (jnp.zeros(2), (-jnp.ones(2),), ValueError, "pair"),
    (jnp.zeros(2), (-jnp.ones(2), jnp.array([1.0, jnp.inf])), ValueError, "finite"),
])
def test_bad_start_or_bounds_are_refused(optimiser, x0, bounds, error, match):
    with pytest.raises(error, match=match):
        optimiser.run(jax.random.key(0), sphere, x0, 5, bounds)


@pytest.mark.parametrize("optimiser", ALL, ids=lambda o: o.name)
def test_float32_start_with_a_float64_objective_is_refused(optimiser):
    with jax.enable_x64(True):
        target = jnp.ones(2, jnp.float64)
        objective = lambda x: jnp.sum((x - target) ** 2, -1)  # noqa: E731  (promotes float32 to float64)
        with pytest.raises(ValueError, match="got float64 values for float32 parameters"):
            optimiser.run(jax.random.key(0), objective, jnp.zeros(2, jnp.float32), 5,
                          (-jnp.ones(2, jnp.float32), jnp.ones(2, jnp.float32)))


def test_integer_start_is_cast_to_float():
    result = CMAES().run(jax.random.key(0), sphere, jnp.array([1, 1]), 5, BOX2)
    assert jnp.issubdtype(result.best_x.dtype, jnp.floating)


# ------------------------------------------------------------------------------------------------------
# CMA-ES with restarts


def rastrigin(x):
    return 10 * x.shape[-1] + jnp.sum(x**2 - 10 * jnp.cos(2 * jnp.pi * x), -1)


def test_strategy_parameters_match_hansens_table_for_a_static_population():
    """The traced-population weights and rates equal Hansen's (2016) Table 1 computed in NumPy."""
    lam, n = 12, 5
    weights, mu_eff, c_sigma, d_sigma, c_c, c_1, c_mu = strategy_parameters(jnp.asarray(lam), n, 32, jnp.float32)
    mu = lam // 2
    raw = np.log((lam + 1) / 2) - np.log(np.arange(1, mu + 1))
    w = raw / raw.sum()
    np.testing.assert_allclose(weights[:mu], w, rtol=1e-6)
    assert float(jnp.sum(jnp.abs(weights[mu:]))) == 0.0
    me = 1 / np.sum(w**2)
    np.testing.assert_allclose(mu_eff, me, rtol=1e-5)
    np.testing.assert_allclose(c_sigma, (me + 2) / (n + me + 5), rtol=1e-5)
    np.testing.assert_allclose(d_sigma, 1 + 2 * max(0, np.sqrt((me - 1) / (n + 1)) - 1) + (me + 2) / (n + me + 5),
                               rtol=1e-5)
    np.testing.assert_allclose(c_c, (4 + me / n) / (n + 4 + 2 * me / n), rtol=1e-5)
    np.testing.assert_allclose(c_1, 2 / ((n + 1.3) ** 2 + me), rtol=1e-5)
    np.testing.assert_allclose(c_mu, min(1 - 2 / ((n + 1.3) ** 2 + me), 2 * (me - 2 + 1 / me) / ((n + 2) ** 2 + me)),
                               rtol=1e-5)


@pytest.fixture(scope="module")
def rastrigin_runs():
    """Plain CMA-ES, IPOP and BIPOP on 4-D Rastrigin, 8 seeds, the same 8000 evaluations each."""
    d = 4
    bounds = (-5.12 * jnp.ones(d), 5.12 * jnp.ones(d))
    keys = jax.random.split(jax.random.key(0), 8)
    out = {}
    for restarts in ("none", "ipop", "bipop"):
        optimiser = CMAES(initial_std=2.0, population_size=8, restarts=restarts)
        out[restarts] = jax.jit(jax.vmap(lambda k: optimiser.run(k, rastrigin, 3.0 * jnp.ones(d), 1000, bounds)))(keys)
    return out


def test_ipop_finds_a_better_median_than_plain_cmaes_on_rastrigin(rastrigin_runs):
    plain, ipop = rastrigin_runs["none"], rastrigin_runs["ipop"]
    assert int(jnp.max(ipop.evaluations)) == int(jnp.max(plain.evaluations)) == 8000
    plain_median, ipop_median = float(jnp.median(plain.best_value)), float(jnp.median(ipop.best_value))
    assert plain_median > 0.9  # plain CMA-ES with lambda = 8 ends in a local minimum (f ~ 1-5)
    assert ipop_median < 0.5 * plain_median
    assert int(jnp.min(ipop.status.restarts)) >= 2 and int(jnp.max(plain.status.restarts)) == 0


def test_bipop_restarts_within_the_budget(rastrigin_runs):
    bipop = rastrigin_runs["bipop"]
    assert int(jnp.min(bipop.status.restarts)) >= 2
    assert int(jnp.max(bipop.evaluations)) <= 8000  # a small population's last micro-batch may be masked
    assert float(jnp.median(bipop.best_value)) <= float(jnp.median(rastrigin_runs["none"].best_value))


def test_restarts_trigger_on_stagnation_and_double_the_population():
    """A flat objective: every generation's values are equal, so EqualFunVals (more than a third of the
    last n generations with best == k-th best, checked once more than n generations have run) ends
    every run after n + 1 generations, and IPOP restarts with lambda = 8, 16, 32, ...: run k takes
    n + 1 generations of 2^k micro-batches of 8."""
    flat = lambda x: jnp.ones(x.shape[0])  # noqa: E731
    n, steps = 3, 60
    result = CMAES(restarts="ipop").run(jax.random.key(0), flat, jnp.zeros(n), steps)
    per_run = n + 1
    expected, used = 0, 0
    while used + per_run * 2**expected <= steps:
        used += per_run * 2**expected
        expected += 1
    assert int(result.status.restarts) == expected
    assert int(result.evaluations) == 8 * steps


def test_no_restart_while_the_search_progresses():
    result = CMAES(initial_std=0.5, restarts="ipop").run(jax.random.key(0), sphere, jnp.ones(4), 60)
    assert int(result.status.restarts) == 0
    assert float(result.best_value) < 1e-3


def test_restart_cmaes_matches_pycma_on_an_ellipsoid(x64):
    """vjax's own CMA-ES (the restart engine, before any restart) against pycma, an independent
    implementation: evaluations to f < 1e-10 on a 6-D ellipsoid (condition 1e4), medians of 5 seeds."""
    import cma

    n, lam = 6, 10
    scales = 10.0 ** (2 * np.arange(n) / (n - 1))
    def ellipsoid(x):
        return jnp.sum(jnp.asarray(scales**2) * x**2, -1)
    target, x0 = 1e-10, np.ones(n)
    optimiser = CMAES(initial_std=0.5, population_size=lam, restarts="ipop")
    result = jax.jit(jax.vmap(lambda k: optimiser.run(k, ellipsoid, jnp.asarray(x0), 400)))(
        jax.random.split(jax.random.key(0), 5))
    paths = np.asarray(result.history.best_value)
    assert np.all(paths.min(axis=1) < target)
    ours = np.asarray(result.history.evaluations)[np.arange(5), np.argmax(paths < target, axis=1)]
    theirs = []
    for seed in range(5):
        es = cma.CMAEvolutionStrategy(x0, 0.5, {"popsize": lam, "seed": seed + 1, "verbose": -9,
                                                "CMA_active": False, "ftarget": target, "tolfun": 0, "tolx": 0})
        while not es.stop():
            xs = es.ask()
            es.tell(xs, [float(np.sum(scales**2 * np.asarray(x) ** 2)) for x in xs])
        theirs.append(es.result.evaluations)
    assert 0.75 < np.median(ours) / np.median(theirs) < 1.33


def test_padded_objective_is_traced_once_for_price_and_de_and_changes_no_result():
    """Modified Price calls its objective on (m, D), (1, D) and (1, D), DE on (N, D) twice: through
    padded_objective a jitted objective is traced once, at (rows, D), for both; Price ends where it ends
    with the plain objective; the padded values are the row values (blocks and a tail included)."""
    centre = jnp.array([0.3, -0.2, 0.5])
    traces = []

    @jax.jit
    def sphere(x):
        traces.append(x.shape)
        return jnp.sum((x - centre) ** 2, axis=-1)

    padded = padded_objective(sphere, 4)
    bounds = (-jnp.ones(3), jnp.ones(3))
    key = jax.random.key(1)
    price = ModifiedPrice(population_size=10)
    result = jax.jit(lambda k: price.run(k, padded, jnp.zeros(3), 10, bounds))(key)
    jax.jit(lambda k: DifferentialEvolution(population_size=6).run(k, padded, jnp.zeros(3), 2, bounds))(key)
    assert traces == [(4, 3)]
    plain = jax.jit(lambda k: price.run(k, lambda x: jnp.sum((x - centre) ** 2, -1), jnp.zeros(3), 10, bounds))(key)
    np.testing.assert_array_equal(result.history.best_value, plain.history.best_value)
    np.testing.assert_array_equal(result.best_x, plain.best_x)
    assert int(result.evaluations) == int(plain.evaluations)
    points = jax.random.uniform(jax.random.key(2), (9, 3), minval=-1.0, maxval=1.0)
    expected = np.sum((np.asarray(points, np.float64) - np.asarray(centre, np.float64)) ** 2, axis=-1)
    for size in (1, 4, 9):  # padded to one block, exactly one block, three blocks with a tail of 3
        np.testing.assert_allclose(padded(points[:size]), expected[:size], rtol=1e-6)
    # one more trace here at most: outside the optimisers' full-precision context (part of jit's cache key)
    assert set(traces) == {(4, 3)} and len(traces) <= 2
    with pytest.raises(ValueError, match="thetas"):
        padded(points[0])
    with pytest.raises(ValueError, match="rows"):
        padded_objective(sphere, 0)
