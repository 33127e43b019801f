# %% [markdown]
# # Hierarchical valve turning (Ahmadzadeh, Kormushev & Caldwell, ICRA 2013)
#
# The three layers: (1) an extended DMP reaches the valve, (2) the Reactive Fuzzy Decision Maker (RFDM, a
# zero-order TSK with 2 inputs, 3 Gaussian sets each, the 9 rules of Table I, eq. 2) sets the DMP's phase
# rate from the relative movement of the valve and the sensor delay, (3) apprenticeship learning tunes the
# RFDM's 15 parameters (6 centres, 6 widths, 3 outputs) on a tutor's commands (eq. 4) with gradient descent
# (eq. 3-5), the Cross-Entropy Method, CMA-ES and Modified Price's algorithm.
#
# **Quick mode.** This notebook records one 60 s apprenticeship session in the closed loop (the arm follows a
# DMP reproduction whose phase rate is the tutor's slider while the valve oscillates, `vjax.tutor`), with the
# synthetic TSK tutor (a hidden reference RFDM applied to the perceived inputs, so parameter recovery is
# measurable exactly), and small budgets so that it runs in about a minute on 2 CPU cores. The full run,
# `python3 -m experiments.fuzzy_tuning --tutor tsk` (and `--tutor human`), uses the paper's budgets
# (GD 15000 iterations, CEM 500 x 400 samples, CMA-ES 10000, Price 15000), restarts, a recorded tutor session
# and the closed loop; its Table II is in the reproduction report (`results/report.md`).

# %%
import pathlib
import sys
import time

root = next(p for p in (pathlib.Path.cwd(), *pathlib.Path.cwd().parents) if (p / "experiments").is_dir())
sys.path.insert(0, str(root))  # experiments/ (the papers' numbers) lives at the repository root

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from experiments import paper_numbers
from vjax.apprenticeship import comparison_grid, parameter_bounds, surface_rmse, tuning_objective
from vjax.fuzzy.rfdm import RFDM2_RULES, rfdm2_hidden_reference, rfdm2_untuned
from vjax.fuzzy.tsk import from_vector, to_vector, tsk_output
from vjax.optim import CMAES, CrossEntropyMethod, GradientDescent, ModifiedPrice

rules = RFDM2_RULES
print(rules.num_sets, "sets,", rules.num_parameters, "parameters,", jax.devices())

# %% [markdown]
# ## Layer 2: the RFDM surfaces
# The untuned system (uniform partitions, outputs +1 / 0 / -1) and the hidden reference the tutor follows.

# %%
untuned, reference = rfdm2_untuned(), rfdm2_hidden_reference()
grid = comparison_grid(rules)  # 41 x 41 over [0, 1]^2
side = int(round(len(grid) ** 0.5))


def surface_axes(ax, params, title):
    z = np.asarray(tsk_output(params, rules, grid)).reshape(side, side)
    g = np.asarray(grid)
    ax.plot_surface(g[:, 0].reshape(side, side), g[:, 1].reshape(side, side), z, cmap="viridis")
    ax.set_title(title, fontsize=9)
    ax.set_zlim(-1, 1)


fig = plt.figure(figsize=(8, 3.5))
surface_axes(fig.add_subplot(1, 2, 1, projection="3d"), untuned, "untuned RFDM")
surface_axes(fig.add_subplot(1, 2, 2, projection="3d"), reference, "tutor (hidden reference)")
plt.show()

# %% [markdown]
# ## Layer 3: apprenticeship tuning on a recorded session
# One session of the closed loop (layer 1 + the tutor's slider as the decision, `tutor.simulate_session`):
# the perceived inputs (relative movement, sensor delay) and the tutor's commands, every 0.1 s. Then
# J(theta) = 1/2 sum (f_RFDM - f_tutor)^2 (eq. 4) over a batch of parameter vectors, the one objective every
# optimiser takes.

# %%
from vjax import tutor

key_data, key_opt = jax.random.split(jax.random.key(0))
session = tutor.simulate_session(key_data, tutor.SessionConfig(duration_s=60.0), "tsk", num_inputs=2)
inputs, targets = session.inputs, session.command
fig, ax = plt.subplots(figsize=(8, 2.8))
ax.plot(session.time_s, inputs[:, 0], label="relative movement (perceived)")
ax.plot(session.time_s, inputs[:, 1], label="sensor delay (perceived)")
ax.plot(session.time_s, targets, "k", label="tutor's command")
ax.set_xlabel("time [s]"), ax.set_ylabel("input / command"), ax.legend(fontsize=7)
ax.set_title("recorded apprenticeship session (RFDM-2, TSK tutor)")
plt.show()
objective = tuning_objective(rules, inputs, targets)
x0, bounds = to_vector(untuned), parameter_bounds(rules)
optimisers = {  # quick budgets (the full ones are in experiments/fuzzy_tuning.py)
    "GD": (GradientDescent(learning_rate=0.3 / len(inputs)), 800),
    "CEM": (CrossEntropyMethod(num_samples=100, elite_fraction=0.1, initial_std=0.2), 60),
    "CMA-ES": (CMAES(population_size=24, initial_std=0.1), 250),
    "Price": (ModifiedPrice(population_size=60), 1200),
}
results, seconds = {}, {}
for name, (optimiser, iterations) in optimisers.items():
    start = time.perf_counter()
    bound = None if name == "GD" else bounds
    results[name] = jax.block_until_ready(optimiser.run(key_opt, objective, x0, iterations, bound))
    seconds[name] = time.perf_counter() - start
    print(f"{name:7s} J = {float(results[name].best_value):.4f} after {int(results[name].evaluations)} evaluations "
          f"({seconds[name]:.1f} s with compilation)")

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
for name, result in results.items():
    ax.semilogy(np.asarray(result.history.evaluations), np.asarray(result.history.best_value), label=name)
ax.set_xlabel("objective evaluations"), ax.set_ylabel("best J (eq. 4)"), ax.legend()
ax.set_title("convergence (cf. Fig. 3-6)")
plt.show()

# %% [markdown]
# ## Fig. 7 and Table II beside the paper's
# The tuned surfaces, and the pairwise RMSE between output surfaces on the grid. The paper's numbers come
# from `experiments/paper_numbers.py` (ICRA 2013 §VI.E, Table II). With a TSK tutor the reference surface is
# known exactly (the paper's was a human's); at these quick budgets only CMA-ES converges, the full budgets
# of `experiments.fuzzy_tuning` bring GD below the paper's 0.0263 too. The paper's reading, "the closest
# solutions to the reference are obtained from CMA-ES and GD", is what can be compared.

# %%
tuned = {"Ref": reference} | {n: from_vector(r.best_x, rules) for n, r in results.items()}
fig = plt.figure(figsize=(12, 3))
for i, (name, params) in enumerate(tuned.items()):
    surface_axes(fig.add_subplot(1, len(tuned), i + 1, projection="3d"), params, name)
plt.show()

names = ["Ref", "GD", "CEM", "CMA-ES", "Price"]
print(f"{'pair':18s} {'paper':>7s} {'vjax':>8s}")
for i, a in enumerate(names):
    for b in names[i + 1:]:
        ours = float(surface_rmse(tuned[a], tuned[b], rules, grid))
        print(f"{a + ' vs ' + b:18s} {paper_numbers.TABLE2_ICRA2013[f'{a} vs {b}']:7.4f} {ours:8.4f}")

# %%
fig, axes = plt.subplots(2, len(tuned), figsize=(12, 3.5), sharex=True)
u = jnp.linspace(0, 1, 101)
for j, (name, params) in enumerate(tuned.items()):
    for i in range(2):
        for s in range(3):
            c, w = float(params.centres[i][s]), float(params.widths[i][s])
            axes[i, j].plot(u, np.exp(-(((np.asarray(u) - c) / w) ** 2)))  # Z = exp(-((x - c) / sigma)^2)
        axes[0, j].set_title(name, fontsize=9)
axes[0, 0].set_ylabel("movement"), axes[1, 0].set_ylabel("delay")
fig.suptitle("tuned membership functions (Fig. 7, bottom)")
plt.show()
