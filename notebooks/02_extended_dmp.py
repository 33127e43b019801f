# %% [markdown]
# # The extended DMP (Carrera et al. 2014 eq. 1-10; ICRA 2013 §IV; chapter §3.5)
#
# A mixture of PD attractors, x'' = sum_i h_i(t) [K_i^P (mu_i - x) - K^V x'], fitted by least squares from a
# few demonstrations, with a full stiffness matrix per attractor from the residual covariance (stiff where
# the demonstrations agree), and an implicit time t = ln(s) / alpha driven by a canonical system whose rate
# the RFDM can scale, stop or reverse (chapter §3.5).
#
# **Quick mode.** Six synthetic reaching demonstrations, 2 of the 26 LASA shapes. The full runs
# (`python3 -m experiments.dmp_reaching`, `python3 -m experiments.dmp_lasa`) also do the 8-DoF AUV +
# end-effector reproduction for four valves, the closed-loop reversal and all 26 shapes with three vjax
# variants; their numbers are in the reproduction report.

# %%
import pathlib
import sys

root = next(p for p in (pathlib.Path.cwd(), *pathlib.Path.cwd().parents) if (p / "experiments").is_dir())
sys.path.insert(0, str(root))

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

jax.config.update("jax_enable_x64", True)  # tight least-squares fits, as the experiments use

from vjax.data.demonstrations import valve_reaching_demonstrations
from vjax.dmp import DMPConfig, RolloutConfig, fit_dmp, reproduce
from vjax.dmp.model import equilibrium

times, positions = valve_reaching_demonstrations(jax.random.key(0), num_demos=6, num_dofs=3)
model = fit_dmp(times, positions, DMPConfig(num_gaussians=20, kp_min=20.0, kp_max=200.0))
print("attractors", model.attractors.shape, "stiffness", model.stiffness.shape, "duration", float(model.duration), "s")

# %% [markdown]
# ## Fit and reproduction from a new start (ICRA 2013 Fig. 2), with the stiffness ellipses
# Each ellipse is the x-y block of K_i^P at its attractor mu_i (axes along the eigenvectors, length
# proportional to 1 / sqrt(eigenvalue): a small ellipse = a stiff direction).

# %%
dt = 0.01
config = RolloutConfig(num_steps=int(round(1.3 * float(model.duration) / dt)), dt=dt)
start = np.array([-0.75, 0.3, -0.15])
path = reproduce(model, start, config)
fig, ax = plt.subplots(figsize=(6, 5))
for p in positions:
    ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=0.8)
ax.plot(path.position[:, 0], path.position[:, 1], color="tab:red", lw=2, label="reproduction from a new start")
theta = np.linspace(0, 2 * np.pi, 60)
for mu, k in zip(np.asarray(model.attractors), np.asarray(model.stiffness)):
    values, vectors = np.linalg.eigh(k[:2, :2])
    ellipse = vectors @ (np.stack([np.cos(theta), np.sin(theta)]) * (0.5 / np.sqrt(values))[:, None])
    ax.plot(mu[0] + ellipse[0], mu[1] + ellipse[1], color="gray", lw=0.6)
ax.plot(0, 0, "k*", ms=12, label="valve")
ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.legend(), ax.axis("equal")
plt.show()
print("final error", float(jnp.linalg.norm(path.position[-1])), "m")

# %% [markdown]
# ## Reversal mid-way (chapter §3.5, Fig. 5)
# The decision r = -1 from 40 % of the way: the phase runs backwards and the arm retracts along the skill
# to its first attractor.

# %%
aligned = int(round(float(model.duration) / dt))
switch = int(0.4 * aligned)
decision = np.concatenate([np.ones(switch), -np.ones(config.num_steps - switch)])
retract = reproduce(model, start, config, decision=decision)
first = np.asarray(equilibrium(model, 0.0))
fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
a.plot(path.position[:, 0], path.position[:, 1], label="forward")
a.plot(retract.position[:, 0], retract.position[:, 1], "--", label="reversed at 40 %")
a.plot(*first[:2], "ko", label="first attractor"), a.legend(), a.set_xlabel("x [m]"), a.set_ylabel("y [m]")
b.plot(np.arange(config.num_steps) * dt, path.phase, label="forward")
b.plot(np.arange(config.num_steps) * dt, retract.phase, label="reversed")
b.set_xlabel("t [s]"), b.set_ylabel("phase s"), b.legend()
plt.show()
print("distance to the first attractor at the end:", float(np.linalg.norm(np.asarray(retract.position[-1]) - first)), "m")

# %% [markdown]
# ## LASA shapes: vjax against movement_primitives
# The same demonstrations fitted by vjax (50 Gaussians, stiffness in [20, 500]) and by the standard DMP of
# `movement_primitives` (fitted on the mean demonstration), reproduced from every demonstration's start.
# The helpers are the experiment's own (`experiments/dmp_lasa.py`).

# %%
from experiments.dmp_lasa import VJAX_METHODS, peer_reproductions, vjax_reproductions
from vjax.data import lasa
from vjax.dmp.metrics import time_aligned_rmse

fig, axes = plt.subplots(1, 2, figsize=(10, 4))
for ax, name in zip(axes, ("Angle", "Worm")):
    t, p, v, acc = lasa.load_shape(name)
    ours = vjax_reproductions(t, p, v, acc, VJAX_METHODS["vjax-consistent"])
    theirs = peer_reproductions(t, p, own=False)
    rmse = {k: np.mean([float(time_aligned_rmse(jnp.asarray(r), jnp.asarray(d))) for r, d in zip(rs, p)])
            for k, rs in (("vjax", ours), ("movement_primitives", theirs))}
    for d, r, q in zip(p, ours, theirs):
        ax.plot(d[:, 0], d[:, 1], color="0.7"), ax.plot(r[:, 0], r[:, 1], "tab:red"), ax.plot(q[:, 0], q[:, 1], "tab:blue")
    ax.set_title(f"{name}: RMSE vjax {rmse['vjax']:.2f} mm, movement_primitives {rmse['movement_primitives']:.2f} mm",
                 fontsize=9)
plt.show()
