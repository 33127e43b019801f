"""CMA-ES, OpenAI-ES, simulated annealing and differential evolution through evosax 0.3, in vjax's interface.

* CMA-ES (Hansen 2001/2016; used in Ahmadzadeh et al., ICRA 2013, §VI-C with population 8, the
  default for 15 parameters, and 3x larger) -> ``evosax.algorithms.CMA_ES``.
* Simulated annealing and differential evolution (the fault-recovery optimisers of Kormushev et al.,
  "Robot Learning for Persistent Autonomy" §4) -> ``SimulatedAnnealing`` and ``DifferentialEvolution``.
* OpenAI-ES (Salimans et al. 2017; the large-population search over parallel MJX worlds of
  ``experiments/mjx_fault_recovery.py``) -> ``OpenES``.

evosax handles no box bounds (its strategies sample unconstrained): candidates are clipped into the
box before evaluation. For CMA-ES the distribution is told the fitness of the clipped point plus a
quadratic penalty on the distance clipped away (a standard boundary treatment, Hansen's "boundary
handling by penalisation"), so the mean is pulled back into the box. Population sizes are always passed
explicitly; options are set before reading ``default_params``.

Non-finite objective values rank last (NaN becomes +inf before ``tell``) and are counted in
``result.status.non_finite``; ``status.diverged`` is set when the strategy's mean, step size or
population is not finite at the end. Every ``run`` is traced under full matmul precision
(:func:`vjax.optim.base.full_precision`): evosax's own products (CMA-ES sampling and covariance update)
would otherwise run in TensorFloat-32 on a GPU.

CMA-ES restarts (``CMAES(restarts="ipop" | "bipop")``) are vjax's own CMA-ES in
:mod:`vjax.optim.cma_restarts` (evosax's population size is fixed when the strategy is built).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from evosax.algorithms import CMA_ES as _EvosaxCMAES
from evosax.algorithms import DifferentialEvolution as _EvosaxDE
from evosax.algorithms import Open_ES as _EvosaxOpenES
from evosax.algorithms import SimulatedAnnealing as _EvosaxSA
from flax import struct

from vjax.optim.base import (
    OptimiserHistory,
    all_finite,
    check_choice,
    check_hyperparameter,
    check_static_int,
    clip_to_bounds,
    count_non_finite,
    full_precision,
    make_result,
    make_status,
    safe_values,
    scan_iterations,
    update_best,
    validate_run_arguments,
)
from vjax.optim.cma_restarts import RESTART_MEANS, RESTART_STRATEGIES, run_restart_cmaes


def _evaluate_in_box(objective, population, bounds, penalty: float):
    """Evaluate at the clipped points; return (clipped, raw values, safe values, penalised values for the ES)."""
    feasible = clip_to_bounds(population, bounds)
    raw = objective(feasible)
    values = safe_values(raw)
    penalised = values + penalty * jnp.sum(jnp.square(population - feasible), axis=-1)
    return feasible, raw, values, penalised


def _state_finite(state) -> jax.Array:
    """Whether the strategy's search state (mean, step size, population, whichever it has) is finite."""
    parts = [getattr(state, name) for name in ("mean", "std", "population") if hasattr(state, name)]
    return all_finite(*parts) if parts else jnp.asarray(True)


def _run_ask_tell(es, params, state, key, objective, start, num_iterations, bounds, penalty, initial_evaluations=0):
    """The shared ask / evaluate / tell loop as one ``lax.scan``.

    ``start = (best_x, best_value, evaluations, non_finite)`` before the first generation.
    """

    def step(carry):
        key, state, best_x, best_value, evaluations, non_finite = carry
        key, ask_key, tell_key = jax.random.split(key, 3)
        population, state = es.ask(ask_key, state, params)
        feasible, raw, values, penalised = _evaluate_in_box(objective, population, bounds, penalty)
        state, _ = es.tell(tell_key, population, penalised, state, params)
        best_x, best_value = update_best(best_x, best_value, feasible, values)
        evaluations = evaluations + es.population_size
        non_finite = non_finite + count_non_finite(raw)
        carry = (key, state, best_x, best_value, evaluations, non_finite)
        return carry, OptimiserHistory(best_value, evaluations, best_x)

    (_, state, best_x, best_value, evaluations, non_finite), history = scan_iterations(
        step, (key, state, *start), num_iterations)
    status = make_status(history, initial_evaluations + num_iterations * es.population_size, non_finite,
                         diverged=~_state_finite(state))
    return make_result(best_x, best_value, evaluations, history, status)


def _nothing_evaluated(x0):
    int0 = jnp.asarray(0, jnp.int32)
    return x0, jnp.asarray(jnp.inf, x0.dtype), int0, int0


@struct.dataclass
class CMAES:
    """CMA-ES. ``initial_std`` is sigma_0 (> 0); ``population_size`` (lambda) is static, default 8.

    ``restarts``: ``"none"`` (one evosax CMA-ES run, the default), ``"ipop"`` (restart with the
    population doubled whenever a termination criterion is met; Auger & Hansen 2005) or ``"bipop"``
    (Hansen 2009); see :mod:`vjax.optim.cma_restarts` for the criteria and for how the changing
    population runs in one scan. With restarts, ``num_iterations`` counts steps of ``population_size``
    evaluations (the same budget as ``num_iterations`` plain generations), ``max_restarts`` (static)
    bounds the population at ``population_size * 2**max_restarts``, ``restart_from`` says where a
    restart's mean is drawn (``"uniform"`` in the box, or ``"x0"``; without bounds always ``x0``), and
    ``tol_fun`` / ``tol_x`` are the TolHistFun / TolX tolerances (``tol_x`` relative to the run's sigma_0).
    """

    initial_std: float = 0.1
    boundary_penalty: float = 1e3
    tol_fun: float = 1e-12
    tol_x: float = 1e-12
    population_size: int = struct.field(pytree_node=False, default=8)
    restarts: str = struct.field(pytree_node=False, default="none")
    max_restarts: int = struct.field(pytree_node=False, default=5)
    restart_from: str = struct.field(pytree_node=False, default="uniform")
    name: str = struct.field(pytree_node=False, default="CMA-ES")

    def __post_init__(self):
        check_static_int(self.population_size, "population_size", self.name, 2)
        check_choice(self.restarts, "restarts", self.name, RESTART_STRATEGIES)
        check_static_int(self.max_restarts, "max_restarts", self.name, 0)
        check_choice(self.restart_from, "restart_from", self.name, RESTART_MEANS)

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.initial_std, "initial_std", self.name, low=0.0)
        check_hyperparameter(self.boundary_penalty, "boundary_penalty", self.name, low=0.0, low_open=False)
        check_hyperparameter(self.tol_fun, "tol_fun", self.name, low=0.0, low_open=False)
        check_hyperparameter(self.tol_x, "tol_x", self.name, low=0.0, low_open=False)

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """``num_iterations`` generations of ``population_size`` evaluations each, from mean ``x0``."""
        self.validate()
        x0, bounds = validate_run_arguments(x0, num_iterations, bounds, self.name, key=key, needs_key=True,
                                            objective=objective, population_sizes=(self.population_size,))
        if self.restarts != "none":
            return run_restart_cmaes(self, key, objective, x0, num_iterations, bounds)
        es = _EvosaxCMAES(population_size=self.population_size, solution=jnp.zeros_like(x0))
        # std_min > 0: evosax divides by the step size, which otherwise underflows to 0 in long runs that
        # have converged (float32: after ~1000 generations on a local minimum), and the state turns NaN
        params = es.default_params.replace(std_init=jnp.asarray(self.initial_std, x0.dtype),
                                           std_min=jnp.finfo(x0.dtype).tiny)
        init_key, key = jax.random.split(key)
        state = es.init(init_key, x0, params)
        return _run_ask_tell(
            es, params, state, key, objective, _nothing_evaluated(x0), num_iterations, bounds, self.boundary_penalty
        )


@struct.dataclass
class SimulatedAnnealing:
    """Simulated annealing (evosax): Gaussian proposals around the current point, Metropolis acceptance.

    The proposal spread decays geometrically from ``initial_std`` to ``final_std`` over the run (the
    schedule must be scaled to the problem, evosax's default is a constant 1). ``temperature_init``
    is in units of the objective times ``boltzmann_constant``. ``population_size`` proposals are
    drawn each iteration and the best of them is the Metropolis candidate.
    """

    initial_std: float = 0.2
    final_std: float = 0.002
    temperature_init: float = 1.0
    temperature_limit: float = 1e-3
    temperature_decay: float = 0.995
    boltzmann_constant: float = 1.0
    population_size: int = struct.field(pytree_node=False, default=4)
    name: str = struct.field(pytree_node=False, default="SA")

    def __post_init__(self):
        check_static_int(self.population_size, "population_size", self.name, 1)

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.initial_std, "initial_std", self.name, low=0.0)
        check_hyperparameter(self.final_std, "final_std", self.name, low=0.0)
        check_hyperparameter(self.temperature_init, "temperature_init", self.name, low=0.0)
        check_hyperparameter(self.temperature_limit, "temperature_limit", self.name, low=0.0, low_open=False)
        check_hyperparameter(self.temperature_decay, "temperature_decay", self.name, low=0.0, high=1.0)
        check_hyperparameter(self.boltzmann_constant, "boltzmann_constant", self.name, low=0.0)

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        self.validate()
        x0, bounds = validate_run_arguments(x0, num_iterations, bounds, self.name, key=key, needs_key=True,
                                            objective=objective, population_sizes=(self.population_size,))
        ratio = jnp.asarray(self.final_std, x0.dtype) / jnp.asarray(self.initial_std, x0.dtype)
        initial_std = jnp.asarray(self.initial_std, x0.dtype)

        def std_schedule(generation):
            return initial_std * ratio ** (generation / num_iterations)

        es = _EvosaxSA(population_size=self.population_size, solution=jnp.zeros_like(x0), std_schedule=std_schedule)
        params = es.default_params.replace(
            temperature_init=self.temperature_init,
            temperature_limit=self.temperature_limit,
            temperature_decay=self.temperature_decay,
            boltzmann_constant=self.boltzmann_constant,
        )
        init_key, key = jax.random.split(key)
        state = es.init(init_key, x0, params)
        return _run_ask_tell(es, params, state, key, objective, _nothing_evaluated(x0), num_iterations, bounds, 0.0)


DE_STRATEGIES = ("rand/1/bin", "best/1/bin")


@struct.dataclass
class DifferentialEvolution:
    """Differential evolution (Storn & Price 1997) through evosax.

    ``strategy="rand/1/bin"`` (classic, evosax's elitism off) or ``"best/1/bin"`` (evosax's default).
    The initial population is uniform in ``bounds`` when given, else ``x0 + initial_std * N(0, I)``;
    it costs ``population_size`` evaluations before the first iteration.
    """

    crossover_rate: float = 0.9
    differential_weight: float = 0.8
    initial_std: float = 0.2
    population_size: int = struct.field(pytree_node=False, default=40)
    strategy: str = struct.field(pytree_node=False, default="rand/1/bin")
    name: str = struct.field(pytree_node=False, default="DE")

    def __post_init__(self):
        if self.strategy not in DE_STRATEGIES:
            raise ValueError(f"unknown DE strategy {self.strategy!r}; expected one of {DE_STRATEGIES}")
        check_static_int(self.population_size, "population_size", self.name, 4)

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.crossover_rate, "crossover_rate", self.name, low=0.0, high=1.0, low_open=False)
        check_hyperparameter(self.differential_weight, "differential_weight", self.name, low=0.0, high=2.0)
        check_hyperparameter(self.initial_std, "initial_std", self.name, low=0.0)

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        self.validate()
        x0, bounds = validate_run_arguments(x0, num_iterations, bounds, self.name, key=key, needs_key=True,
                                            objective=objective, population_sizes=(self.population_size,))
        es = _EvosaxDE(population_size=self.population_size, solution=jnp.zeros_like(x0))
        weight = jnp.asarray(self.differential_weight, x0.dtype)
        params = es.default_params.replace(
            elitism=self.strategy == "best/1/bin",
            crossover_rate=self.crossover_rate,
            differential_weight=weight,
            differential_weight_min=weight,
            differential_weight_max=weight,
        )
        init_key, population_key, key = jax.random.split(key, 3)
        shape = (self.population_size, x0.shape[0])
        if bounds is None:
            population = x0 + self.initial_std * jax.random.normal(population_key, shape, x0.dtype)
        else:
            population = bounds[0] + (bounds[1] - bounds[0]) * jax.random.uniform(population_key, shape, x0.dtype)
        raw = objective(population)
        values = safe_values(raw)
        state = es.init(init_key, population, values, params)
        best_x, best_value = update_best(x0, jnp.asarray(jnp.inf, x0.dtype), population, values)
        start = (best_x, best_value, jnp.asarray(self.population_size, jnp.int32), count_non_finite(raw))
        return _run_ask_tell(es, params, state, key, objective, start, num_iterations, bounds, 0.0,
                             initial_evaluations=self.population_size)


@struct.dataclass
class OpenES:
    """OpenAI-ES (Salimans, Ho, Chen, Sidor & Sutskever 2017, "Evolution strategies as a scalable
    alternative to reinforcement learning") through ``evosax.algorithms.Open_ES``: antithetic Gaussian
    perturbations of the mean, centred-rank fitness shaping, and Adam (``learning_rate``) on the mean
    along the estimated gradient. The perturbation spread decays geometrically from ``initial_std`` to
    ``final_std`` over the run (evosax's default is a constant 1). Candidates are clipped into the box
    with CMA-ES's quadratic boundary penalty (module docstring). ``population_size`` is static and even
    (antithetic pairs)."""

    initial_std: float = 0.1
    final_std: float = 0.01
    learning_rate: float = 0.05
    boundary_penalty: float = 1e3
    population_size: int = struct.field(pytree_node=False, default=16)
    name: str = struct.field(pytree_node=False, default="OpenES")

    def __post_init__(self):
        check_static_int(self.population_size, "population_size", self.name, 2)
        if self.population_size % 2:
            raise ValueError(f"{self.name}.population_size: expected an even number (antithetic pairs), got "
                             f"{self.population_size}")

    def validate(self) -> None:
        """Check the numeric hyperparameters where they are concrete (see :mod:`vjax.optim.base`)."""
        check_hyperparameter(self.initial_std, "initial_std", self.name, low=0.0)
        check_hyperparameter(self.final_std, "final_std", self.name, low=0.0)
        check_hyperparameter(self.learning_rate, "learning_rate", self.name, low=0.0)
        check_hyperparameter(self.boundary_penalty, "boundary_penalty", self.name, low=0.0, low_open=False)

    @full_precision
    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """``num_iterations`` generations of ``population_size`` evaluations each, from mean ``x0``."""
        self.validate()
        x0, bounds = validate_run_arguments(x0, num_iterations, bounds, self.name, key=key, needs_key=True,
                                            objective=objective, population_sizes=(self.population_size,))
        initial_std = jnp.asarray(self.initial_std, x0.dtype)
        ratio = jnp.asarray(self.final_std, x0.dtype) / initial_std

        def std_schedule(generation):
            return initial_std * ratio ** (generation / num_iterations)

        es = _EvosaxOpenES(population_size=self.population_size, solution=jnp.zeros_like(x0),
                           optimizer=optax.adam(jnp.asarray(self.learning_rate, x0.dtype)), std_schedule=std_schedule)
        init_key, key = jax.random.split(key)
        state = es.init(init_key, x0, es.default_params)
        return _run_ask_tell(es, es.default_params, state, key, objective, _nothing_evaluated(x0), num_iterations,
                             bounds, self.boundary_penalty)
