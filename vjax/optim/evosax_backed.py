"""CMA-ES, simulated annealing and differential evolution through evosax 0.3, in vjax's interface.

* CMA-ES (Hansen 2001/2016; used in Ahmadzadeh et al., ICRA 2013, §VI-C with population 8, the
  default for 15 parameters, and 3x larger) -> ``evosax.algorithms.CMA_ES``.
* Simulated annealing and differential evolution (the fault-recovery optimisers of Kormushev et al.,
  "Robot Learning for Persistent Autonomy" §4) -> ``SimulatedAnnealing`` and ``DifferentialEvolution``.

evosax handles no box bounds (../shared/reference/evosax_notes.md): candidates are clipped into the
box before evaluation. For CMA-ES the distribution is told the fitness of the clipped point plus a
quadratic penalty on the distance clipped away (a standard boundary treatment, Hansen's "boundary
handling by penalisation"), so the mean is pulled back into the box. Population sizes are always passed
explicitly; options are set before reading ``default_params``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from evosax.algorithms import CMA_ES as _EvosaxCMAES
from evosax.algorithms import DifferentialEvolution as _EvosaxDE
from evosax.algorithms import SimulatedAnnealing as _EvosaxSA
from flax import struct

from vjax.optim.base import (
    OptimiserHistory,
    as_bounds,
    clip_to_bounds,
    make_result,
    safe_values,
    scan_iterations,
    update_best,
    validate_run_arguments,
)


def _evaluate_in_box(objective, population, bounds, penalty: float):
    """Evaluate at the clipped points; return (clipped, raw values, penalised values for the ES)."""
    feasible = clip_to_bounds(population, bounds)
    values = safe_values(objective(feasible))
    penalised = values + penalty * jnp.sum(jnp.square(population - feasible), axis=-1)
    return feasible, values, penalised


def _run_ask_tell(es, params, state, key, objective, start, num_iterations, bounds, penalty):
    """The shared ask / evaluate / tell loop as one ``lax.scan``.

    ``start = (best_x, best_value, evaluations)`` before the first generation.
    """

    def step(carry):
        key, state, best_x, best_value, evaluations = carry
        key, ask_key, tell_key = jax.random.split(key, 3)
        population, state = es.ask(ask_key, state, params)
        feasible, values, penalised = _evaluate_in_box(objective, population, bounds, penalty)
        state, _ = es.tell(tell_key, population, penalised, state, params)
        best_x, best_value = update_best(best_x, best_value, feasible, values)
        evaluations = evaluations + es.population_size
        return (key, state, best_x, best_value, evaluations), OptimiserHistory(best_value, evaluations, best_x)

    (_, _, best_x, best_value, evaluations), history = scan_iterations(step, (key, state, *start), num_iterations)
    return make_result(best_x, best_value, evaluations, history)


def _nothing_evaluated(x0):
    return x0, jnp.asarray(jnp.inf, x0.dtype), jnp.asarray(0, jnp.int32)


@struct.dataclass
class CMAES:
    """CMA-ES (evosax). ``initial_std`` is sigma_0; ``population_size`` (lambda) is static, default 8."""

    initial_std: float = 0.1
    boundary_penalty: float = 1e3
    population_size: int = struct.field(pytree_node=False, default=8)
    name: str = struct.field(pytree_node=False, default="CMA-ES")

    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        """``num_iterations`` generations of ``population_size`` evaluations each, from mean ``x0``."""
        if self.population_size < 2:
            raise ValueError(f"CMA-ES needs population_size >= 2, got {self.population_size}")
        validate_run_arguments(x0, num_iterations, bounds, self.name)
        x0 = jnp.asarray(x0)
        bounds = as_bounds(bounds, x0)
        es = _EvosaxCMAES(population_size=self.population_size, solution=jnp.zeros_like(x0))
        params = es.default_params.replace(std_init=jnp.asarray(self.initial_std, x0.dtype))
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

    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        validate_run_arguments(x0, num_iterations, bounds, self.name)
        x0 = jnp.asarray(x0)
        bounds = as_bounds(bounds, x0)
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

    def run(self, key, objective, x0, num_iterations: int, bounds=None):
        if self.strategy not in DE_STRATEGIES:
            raise ValueError(f"unknown DE strategy {self.strategy!r}; expected one of {DE_STRATEGIES}")
        if self.population_size < 4:
            raise ValueError(f"DE needs population_size >= 4, got {self.population_size}")
        validate_run_arguments(x0, num_iterations, bounds, self.name)
        x0 = jnp.asarray(x0)
        bounds = as_bounds(bounds, x0)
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
        values = safe_values(objective(population))
        state = es.init(init_key, population, values, params)
        best_x, best_value = update_best(x0, jnp.asarray(jnp.inf, x0.dtype), population, values)
        start = (best_x, best_value, jnp.asarray(self.population_size, jnp.int32))
        return _run_ask_tell(es, params, state, key, objective, start, num_iterations, bounds, 0.0)
