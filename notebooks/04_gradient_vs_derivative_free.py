# %% [markdown]
# # Gradient-based vs derivative-free optimisation, the same problems both ways
#
# vjax's objectives are differentiable JAX functions, so the derivative-free searches of the papers
# (CEM, CMA-ES and Modified Price in ICRA 2013 §VI; Price, SA and DE in the chapter §4) can be compared with
# gradient descent on exactly the same objective, through the one optimiser interface
# `optimiser.run(key, objective, x0, num_iterations, bounds)`. Two problems: tuning the RFDM on a tutor's
# commands (eq. 4 of ICRA 2013) and the thruster-failure policy search (eq. 8 of the chapter, gradients
# back-propagated through the whole 60 s episode). Then a vmapped sweep of a hyperparameter: one compiled
# program runs every learning rate at once.
#
# **Quick mode.** Small budgets, one seed. The full comparison is `python3 -m experiments.sweep_fuzzy`
# (GD learning rate x initial guess, CMA-ES population x seeds, CEM samples x elite fraction: success rate
# and evaluations to a target RMSE) and the GD-BPTT and CMA-ES rows of `python3 -m experiments.fault_recovery`.

# %%
import pathlib
import sys
import time

root = next(p for p in (pathlib.Path.cwd(), *pathlib.Path.cwd().parents) if (p / "experiments").is_dir())
sys.path.insert(0, str(root))

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from experiments.common import compiler_options
from vjax.apprenticeship import parameter_bounds, tuning_objective
from vjax.fuzzy.rfdm import RFDM2_RULES, rfdm2_hidden_reference, rfdm2_untuned
from vjax.fuzzy.tsk import to_vector, tsk_output
from vjax.optim import CMAES, GradientDescent, ModifiedPrice


def timed(optimiser, key, objective, x0, iterations, bounds=None):
    """(result, compile seconds, run seconds): compiled once (XLA level 0 on a CPU, as quick mode does), then timed."""
    run = jax.jit(lambda k: optimiser.run(k, objective, x0, iterations, bounds))
    start = time.perf_counter()
    compiled = run.lower(key).compile(compiler_options(True))
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    result = jax.block_until_ready(compiled(key))
    return result, compile_s, time.perf_counter() - start


def to_target(result, target, run_s, iterations):
    """Evaluations to the first best value <= target, and the run time to it (proportional to iterations)."""
    hit = np.flatnonzero(np.asarray(result.history.best_value) <= target)
    if hit.size == 0:
        return None, None
    return int(result.history.evaluations[hit[0]]), run_s * (hit[0] + 1) / iterations

# %% [markdown]
# ## RFDM tuning: GD vs CMA-ES vs Modified Price on eq. 4

# %%
rules = RFDM2_RULES
inputs = jax.random.uniform(jax.random.key(0), (400, 2))
targets = tsk_output(rfdm2_hidden_reference(), rules, inputs)
objective = tuning_objective(rules, inputs, targets)
x0, bounds = to_vector(rfdm2_untuned()), parameter_bounds(rules)
target = 0.01  # J (eq. 4) below which the surface is within about 0.007 RMSE of the tutor's
fig, ax = plt.subplots(figsize=(6, 3.5))
print(f"{'optimiser':10s} {'evals to J<=0.01':>17s} {'run s to it':>12s} {'final J':>9s} {'compile s':>10s}")
for name, optimiser, iterations, box in (("GD", GradientDescent(learning_rate=0.3 / 400), 2000, None),
                                         ("CMA-ES", CMAES(population_size=16, initial_std=0.1), 300, bounds),
                                         ("Price", ModifiedPrice(population_size=60), 2000, bounds)):
    result, compile_s, run_s = timed(optimiser, jax.random.key(1), objective, x0, iterations, box)
    evaluations, seconds = to_target(result, target, run_s, iterations)
    print(f"{name:10s} {str(evaluations):>17s} {('-' if seconds is None else f'{seconds:.3f}'):>12s} "
          f"{float(result.best_value):9.4f} {compile_s:10.1f}")
    ax.semilogy(np.asarray(result.history.evaluations), np.asarray(result.history.best_value), label=name)
ax.axhline(target, color="k", ls=":"), ax.set_xlabel("objective evaluations"), ax.set_ylabel("best J"), ax.legend()
plt.show()

# %% [markdown]
# GD counts one evaluation per step (value and gradient together); a population method spends its
# population size per iteration. Which one reaches the target first depends on the start and the budget:
# the paper notes GD's dependence on the initial guess, which the full sweep (`experiments/sweep_fuzzy.py`)
# measures over many starts and seeds ("None": not reached within this quick budget).
#
# ## Policy search: gradients through the episode vs Modified Price
# The constant policy (2 parameters) for the damaged AUV; the `fleet` engine is differentiable, so
# `GradientDescent` back-propagates eq. 8 through all 600 steps (`vjax.auv.fused_adjoint` does the same
# inside the fused GPU kernel).

# %%
from vjax.auv.params import cola2_params
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy

params, task = cola2_params(), recovery.RecoveryTask()
broken = np.array([1.0, 0.0, 1.0, 1.0, 1.0], np.float32)
controlled = recovery.working_thrusters(broken)
policy = FourierPolicy(kind="constant", num_outputs=len(controlled))
cost = recovery.recovery_objective(params, broken, policy, controlled, task, engine="fleet")
box = (-jnp.ones(2), jnp.ones(2))
start = jnp.array([0.05, -0.03])  # a small policy (GD from exactly zero has a symmetric start)
for name, optimiser, iterations in (("GD-BPTT", GradientDescent(learning_rate=0.02, method="adam"), 60),
                                    ("Price", ModifiedPrice(population_size=20), 60)):
    result, compile_s, run_s = timed(optimiser, jax.random.key(2), cost, start, iterations, box)
    print(f"{name:8s} best cost {float(result.best_value):7.2f} after {int(result.evaluations):4d} episodes, "
          f"run {run_s:.2f} s (+{compile_s:.1f} s compiling)")

# %% [markdown]
# ## A vmapped hyperparameter sweep
# The learning rate of `GradientDescent` is a pytree leaf, so `vmap` over optimisers runs the whole sweep as
# one program (one compilation, every rate in the same batch).

# %%
rates = jnp.geomspace(0.01, 1.0, 9) / 400
sweep = jax.jit(jax.vmap(lambda lr: GradientDescent(learning_rate=lr).run(jax.random.key(0), objective, x0, 400)))
results = sweep(rates)
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.loglog(np.asarray(rates) * 400, np.asarray(results.best_value), "o-")
ax.set_xlabel("learning rate x N"), ax.set_ylabel("final J after 400 steps"), ax.set_title("one vmapped call")
plt.show()
