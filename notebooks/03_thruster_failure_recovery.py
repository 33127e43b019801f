# %% [markdown]
# # Thruster-failure recovery on Girona 500 (chapter "Robot Learning for Persistent Autonomy", §4)
#
# The AUV (Fossen 6-DoF model, eq. 6; 5 thrusters: 2 surge, 2 heave, 1 sway) is asked to move 3 m in surge
# with its right surge thruster broken. The original controller (PID with the healthy allocation) keeps
# commanding the broken thruster and fails (Fig. 12, 14). A learned Fourier policy (constant, time-dependent
# or state-dependent; 2, 8 and 32 parameters) found by Modified Price's algorithm, minimising the cost of
# eq. 8 (T = 60 s, stop within 0.2 m), drives the two working horizontal thrusters instead (Fig. 13, 14).
#
# **Quick mode.** One search per policy kind (Modified Price, a few hundred episodes) and a 8-cell failure
# atlas. The full run (`python3 -m experiments.fault_recovery`) repeats each search 50 times with Price,
# SA and DE (plus CMA-ES and gradient descent through the dynamics) as the chapter does, and
# `python3 -m experiments.failure_atlas` covers every thruster x health x target; see the report.

# %%
import pathlib
import sys
import tempfile

root = next(p for p in (pathlib.Path.cwd(), *pathlib.Path.cwd().parents) if (p / "experiments").is_dir())
sys.path.insert(0, str(root))

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

from experiments.common import compiler_options
from vjax.auv.params import THRUSTER_NAMES, cola2_params
from vjax.optim import ModifiedPrice
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy

params, task = cola2_params(), recovery.RecoveryTask()
healthy = np.ones(5, np.float32)
broken = np.array([1.0, 0.0, 1.0, 1.0, 1.0], np.float32)  # the right (starboard) surge thruster off
print(THRUSTER_NAMES, "target", task.target_xy, "horizon", task.horizon_s, "s, stop radius", task.stop_radius_m, "m")

# %% [markdown]
# ## The original controller, healthy and damaged (Fig. 12 and the first two trajectories of Fig. 14)

# %%
runs = {"healthy": recovery.original_controller_episode(params, healthy, task),
        "right surge broken": recovery.original_controller_episode(params, broken, task)}
fig, axes = plt.subplots(1, 3, figsize=(13, 3.5))
for name, run in runs.items():
    p = np.asarray(run.positions)
    axes[0].plot(p[:, 0], p[:, 1], label=f"{name}: final distance {float(run.final_distance):.2f} m")
for ax, (name, run) in zip(axes[1:], runs.items()):
    ax.plot(np.arange(len(run.commands)) * task.dt, np.asarray(run.commands))
    ax.set_title(f"thruster commands, {name}", fontsize=9), ax.set_xlabel("t [s]")
axes[1].legend(THRUSTER_NAMES, fontsize=7)
axes[0].plot(*task.target_xy, "k*", ms=10), axes[0].legend(fontsize=8), axes[0].set_xlabel("x [m]"), axes[0].set_ylabel("y [m]")
plt.show()

# %% [markdown]
# ## The three policy kinds, searched with Modified Price's algorithm (Fig. 13)
# One objective per kind: `recovery_objective` maps a batch of parameter vectors (P, D) to eq. 8 costs
# (the `fleet` engine: every candidate of a batch simulated at once).

# %%
controlled = recovery.working_thrusters(broken)
found = {}
for kind in ("constant", "time", "state"):
    policy = FourierPolicy(kind=kind, num_outputs=len(controlled))
    objective = recovery.recovery_objective(params, broken, policy, controlled, task, engine="fleet")
    d = policy.num_parameters
    search = jax.jit(lambda key: ModifiedPrice(population_size=max(20, 2 * d)).run(
        key, objective, jnp.zeros(d), 150, (-jnp.ones(d), jnp.ones(d))))
    # quick mode compiles at XLA's optimisation level 0 on a CPU, as the experiments do (compiling dominates)
    result = search.lower(jax.random.key(1)).compile(compiler_options(True))(jax.random.key(1))
    found[kind] = (policy, result)
    print(f"{kind:8s} {d:2d} parameters: best cost {float(result.best_value):7.2f} after {int(result.evaluations)} episodes")

# %%
fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
p = np.asarray(runs["right surge broken"].positions)
a.plot(p[:, 0], p[:, 1], "r", label="original controller, damaged")
policy, result = found["state"]  # Fig. 14 shows the state-dependent policy
replay = recovery.policy_episode(params, broken, policy, result.best_x, controlled, task, record=True)
q = np.asarray(replay.positions)
a.plot(q[:, 0], q[:, 1], "g", label=f"state policy: {float(replay.final_distance):.2f} m at {float(replay.end_time):.0f} s")
for kind, (policy, result) in found.items():
    b.plot(np.asarray(result.history.evaluations), np.asarray(result.history.best_value), label=kind)
a.plot(*task.target_xy, "k*", ms=10), a.legend(fontsize=8), a.set_xlabel("x [m]"), a.set_ylabel("y [m]")
a.set_title("Fig. 14-style trajectories (simulation)", fontsize=9)
b.set_xlabel("episodes"), b.set_ylabel("best cost (eq. 8)"), b.legend(), b.set_title("Price convergence", fontsize=9)
plt.show()

# %% [markdown]
# ## The failure atlas
# Every single-thruster failure x health in one vmapped call (the experiment's own code, quick mode: 8
# cells); the figure shows the final distance per failed thruster and health.

# %%
from experiments import failure_atlas

out = pathlib.Path(tempfile.mkdtemp())
failure_atlas.main(["--quick", "--out", str(out)])
display(Image(filename=str(out / "atlas.png")))
