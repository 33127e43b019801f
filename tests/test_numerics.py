"""Every matrix product in vjax asks for full precision (vjax.numerics): on Ampere and newer GPUs a
float32 product of default precision runs in TensorFloat-32. The CPU ignores the setting, so these tests
inspect the jaxprs of the library's entry points (forward and gradient) instead of the numbers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core as jax_core

from vjax import tutor
from vjax.auv.params import cola2_params
from vjax.dmp import DMPConfig, fit_dmp, fit_from_arrays, initial_state, prepare_demonstrations, rollout
from vjax.dmp.rollout import RolloutConfig
from vjax.fuzzy import RFDM2_RULES, rfdm2_hidden_reference, rfdm2_untuned, tsk_output
from vjax.numerics import HIGHEST, einsum, matmul
from vjax.optim import (
    CMAES,
    ControlledRandomSearch,
    CrossEntropyMethod,
    DifferentialEvolution,
    GradientDescent,
    ModifiedPrice,
    SimulatedAnnealing,
)
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy

BROKEN = jnp.array([1.0, 0.0, 1.0, 1.0, 1.0])


def sub_jaxprs(value):
    """The jaxprs inside one equation parameter (scan/while/cond/pjit/custom rules hold them)."""
    if isinstance(value, jax_core.ClosedJaxpr):
        yield value.jaxpr
    elif isinstance(value, jax_core.Jaxpr):
        yield value
    elif isinstance(value, (tuple, list)):
        for item in value:
            yield from sub_jaxprs(item)


def dot_precisions(jaxpr) -> list:
    """The ``precision`` of every dot_general in ``jaxpr`` and all the jaxprs nested in it."""
    found = []
    for equation in jaxpr.eqns:
        if equation.primitive.name == "dot_general":
            found.append(equation.params["precision"])
        for value in equation.params.values():
            for inner in sub_jaxprs(value):
                found.extend(dot_precisions(inner))
    return found


def is_full_precision(precision) -> bool:
    return precision is not None and all(p == HIGHEST for p in precision)


def assert_all_products_full_precision(fn, *args):
    precisions = dot_precisions(jax.make_jaxpr(fn)(*args).jaxpr)
    assert precisions, "the function has no matrix product: the check would be empty"
    low = [p for p in precisions if not is_full_precision(p)]
    assert not low, f"{len(low)} of {len(precisions)} matrix products are not at full precision: {low[:3]}"


def test_the_inspection_sees_a_default_precision_product():
    """The checker itself: a plain ``@`` (default precision) is caught, also inside a scan."""
    def plain(a):
        return jax.lax.scan(lambda c, _: (a @ c, None), a[0], None, length=3)[0]
    precisions = dot_precisions(jax.make_jaxpr(plain)(jnp.eye(3)).jaxpr)
    assert len(precisions) == 1 and not is_full_precision(precisions[0])
    with pytest.raises(AssertionError, match="not at full precision"):
        assert_all_products_full_precision(plain, jnp.eye(3))
    assert_all_products_full_precision(lambda a: matmul(a, a) + einsum("ij,jk->ik", a, a), jnp.eye(3))


@pytest.mark.parametrize("policy_kind", ["time", "state"])
def test_vehicle_episode_and_its_gradient(policy_kind):
    """Fossen dynamics, thrusters, integrator, PID controller and Fourier policy (the matrix engine)."""
    params, task = cola2_params(), recovery.RecoveryTask(horizon_s=1.0)
    policy = FourierPolicy(kind=policy_kind, num_outputs=2)
    theta = 0.1 * jnp.ones(policy.num_parameters)
    objective = recovery.recovery_objective(params, BROKEN, policy, (0, 4), task)
    assert_all_products_full_precision(lambda th: objective(th[None])[0], theta)
    assert_all_products_full_precision(jax.grad(lambda th: objective(th[None])[0]), theta)
    assert_all_products_full_precision(lambda h: recovery.original_controller_episode(params, h, task).cost, BROKEN)


def test_dmp_fit_and_rollout():
    t = np.linspace(0.0, 1.0, 50)
    positions = np.stack([np.sin(t), t ** 2, np.cos(t)], axis=1)
    config = DMPConfig(num_gaussians=4, kp_min=20.0, kp_max=200.0)
    model = fit_dmp([t], [positions], config)
    demos = prepare_demonstrations([t], [positions], config=config)
    assert_all_products_full_precision(lambda d: fit_from_arrays(d, config).attractors, demos)
    run = RolloutConfig(num_steps=20)
    assert_all_products_full_precision(lambda s: rollout(model, initial_state(model, s), run).position, positions[0])


def test_fuzzy_inference_and_tutor():
    params = rfdm2_untuned()
    x = jnp.array([[0.2, 0.4], [0.9, 0.1]])
    assert_all_products_full_precision(lambda p: tsk_output(p, RFDM2_RULES, x), params)
    assert_all_products_full_precision(jax.grad(lambda p: tsk_output(p, RFDM2_RULES, x).sum()), params)
    config = tutor.SessionConfig(duration_s=2.0)
    reference = rfdm2_hidden_reference()
    assert_all_products_full_precision(lambda k: tutor.simulate_session(k, config, "tsk", reference=reference).command,
                                       jax.random.key(0))


@pytest.mark.parametrize("optimiser", [
    CrossEntropyMethod(num_samples=8), ModifiedPrice(population_size=8),
    CMAES(), CMAES(restarts="ipop", name="IPOP"), CMAES(restarts="bipop", name="BIPOP"),
], ids=lambda o: o.name)
def test_optimisers(optimiser):
    """The optimisers' own products (CRS2-LM, SA, DE and GD have none of their own: the objective test
    below covers them, with an objective whose product they must trace at full precision)."""
    def sphere(x):
        return jnp.sum(x ** 2, axis=-1)
    bounds = (-jnp.ones(3), jnp.ones(3))
    assert_all_products_full_precision(lambda k: optimiser.run(k, sphere, jnp.zeros(3), 4, bounds).best_x,
                                       jax.random.key(0))


def test_evosax_strategies_alone_would_run_at_default_precision():
    """Why the optimisers trace under ``jax.default_matmul_precision("highest")``: evosax's CMA-ES computes
    its own products (sampling, covariance update) at default precision, TF32 on a GPU."""
    from evosax.algorithms import CMA_ES

    es = CMA_ES(population_size=8, solution=jnp.zeros(3))
    params = es.default_params

    def generation(key):
        state = es.init(key, jnp.zeros(3), params)
        population, state = es.ask(key, state, params)
        return es.tell(key, population, jnp.sum(population**2, -1), state, params)[0].C

    precisions = dot_precisions(jax.make_jaxpr(generation)(jax.random.key(0)).jaxpr)
    assert precisions and not all(is_full_precision(p) for p in precisions)
    with jax.default_matmul_precision("highest"):
        assert_all_products_full_precision(generation, jax.random.key(0))


@pytest.mark.parametrize("optimiser", [
    CMAES(), CMAES(restarts="ipop", name="IPOP"), ControlledRandomSearch(), GradientDescent(0.1, "adam"),
    ModifiedPrice(population_size=8), SimulatedAnnealing(), DifferentialEvolution(population_size=8),
    CrossEntropyMethod(num_samples=8),
], ids=lambda o: o.name)
def test_the_objective_is_traced_at_full_precision_too(optimiser):
    """A user's objective with a plain ``@`` (and, for GD, its gradient) is traced inside the optimiser's
    full-precision context."""
    a = jnp.eye(3) + 0.1

    def quadratic(x):
        return jnp.sum((x @ a) * x, -1)
    bounds = (-jnp.ones(3), jnp.ones(3))
    assert_all_products_full_precision(lambda k: optimiser.run(k, quadratic, 0.5 * jnp.ones(3), 3, bounds).best_x,
                                       jax.random.key(0))
