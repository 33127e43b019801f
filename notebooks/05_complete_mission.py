# %% [markdown]
# # The complete valve-turning mission in the MJX world (issue 12)
#
# The three layers meet here (Ahmadzadeh, Kormushev & Caldwell, ICRA 2013 §III; Kormushev et al., "Robot
# Learning for Persistent Autonomy" §2-3; Carrera et al. 2012 and 2014). Each control period of 0.05 s:
#
# 1. the simulated camera (in-hand, field of view, drop-outs, outliers), AHRS and force-torque sensor are read
#    from the MuJoCo MJX world (Girona 500 with Fossen added mass and damping, the ECA arm, a valve panel that
#    oscillates in an ocean current);
# 2. the EKF (Carrera et al. 2012 §3.1: constant acceleration, camera + AHRS) estimates the end-effector in the
#    valve frame;
# 3. RFDM-2 (approach: distance, relative movement) or RFDM-3 (contact: + gamma, the force-torque level) turns the
#    estimates into the 8-DoF DMP's phase rate and direction (layer 2; a negative decision retracts along the
#    learned path);
# 4. the execution level maps the DMP's poses to thruster forces and arm joint velocities (2014 eq. 11), the
#    hybrid force law (chapter eq. 2) pushes, the wrist turns the valve; the operational, tactical and strategic
#    levels sequence grasp, turn, retract, retries and blocked-valve reports.
#
# `vjax.mission.mission.missions` runs N such missions as one vmapped, jitted call. Every ablation switch is a
# traced number, so the ablations below reuse the first call's compiled program.
#
# **Quick mode.** 4 trials of 60 s on valve 1. The experiment (`python3 -m experiments.valve_mission --trials
# 1000`) runs 1,000 trials per condition, the tank's conditions against the 2014 paper's 80 %, every ablation,
# the degradation beyond the nominal disturbances and a rendered episode; docs/benchmarks.md has its numbers.

# %%
import dataclasses
import pathlib
import sys
import tempfile
import time

root = next(p for p in (pathlib.Path.cwd(), *pathlib.Path.cwd().parents) if (p / "experiments").is_dir())
sys.path.insert(0, str(root))

import numpy as np
from IPython.display import Image, display

from experiments import mission_figures as mf
from experiments import valve_mission as vm
from vjax.mission import layer1, layer3
from vjax.mission import mission as M

config = vm.mission_config((1,), 60.0, record=True)  # record: the traces for the figures
model, demo_times, demos = layer1.recorded_skill()  # the 8-DoF DMP fitted to 3+ demonstrations made in the world
# layer 3's RFDMs, tuned on a tutor's commands in this world (experiments/mission_tuning.py --install); the untuned
# ones (ICRA 2013 Table I, chapter §3.7) are vjax.fuzzy.rfdm.rfdm2_untuned() / rfdm3_untuned()
rfdm2, rfdm3 = layer3.installed_rfdms()
keys, conditions = vm.trial_inputs(0, 4, config)  # 4 trials' randomised conditions, drawn from their keys
print(f"{config.num_steps} control steps of {config.dt:g} s; EKF navigation aid at every step "
      f"{config.ekf_velocity_std} m/s (0: off), through camera gaps of {config.ekf_gap_aid_s:g} s or more")
print("trial  oscillation [m]  [Hz]  current [m/s]  camera drop-out  valve 1 blocked")
for i in range(len(keys)):
    print(f"{i:5d}  {float(conditions.oscillation_m[i]):15.3f}  {float(conditions.oscillation_hz[i]):4.2f}"
          f"  {float(np.linalg.norm(conditions.current_ned[i])):13.3f}  {float(conditions.dropout[i]):15.2f}"
          f"  {bool(conditions.locked[i, 1] > 0.5)}")

# %% [markdown]
# ## Four complete missions in one call
# The first call compiles the program (about 1.5-2 minutes on a 2-core CPU); `cause` says how each ended.

# %%
start = time.perf_counter()
out = M.missions(keys, config, model, rfdm2, rfdm3, conditions)
print(f"compiled and ran in {time.perf_counter() - start:.0f} s")


def table(outcome):
    return [(int(i), bool(outcome.success[i]), M.CAUSES[int(outcome.cause[i])], round(float(outcome.time_s[i]), 1),
             int(outcome.retries[i])) for i in range(len(keys))]


print("(trial, success, cause, time [s], retries)")
for row in table(out):
    print(row)

# %% [markdown]
# ## One episode: the 8-DoF reproduction against the demonstrations (2014 Fig. 10-12), the EKF against the
# camera and the truth (2012), and the mission's overview
# The episode is the first success (or the first trial); the figures are `experiments/mission_figures.py`'s,
# the same ones `valve_mission` writes.

# %%
trace = {f: np.asarray(out.trace[f]) for f in vm.TRACE_FIELDS}
episodes = vm.episode_records(trace, range(len(keys)))
pick = int(np.argmax(np.asarray(out.success))) if bool(np.any(out.success)) else 0
episode, outcome = episodes[pick], M.CAUSES[int(out.cause[pick])].replace("none", "success")
folder = pathlib.Path(tempfile.mkdtemp())
period_s = config.camera_period_steps * config.dt
ekf = vm.ekf_section([episode], period_s, f"trial {pick}")
mf.plot_reproduction_8dof(folder, demo_times, demos, episode, outcome)
mf.plot_ekf(folder, episode, period_s, outcome, ekf)
mf.plot_episode(folder, episode, config, outcome)
for name in ("fig_reproduction_8dof.png", "fig_ekf.png", "fig_episode.png"):
    display(Image(filename=str(folder / name)))
print(f"trial {pick}: EKF RMSE {ekf['rmse_ekf_m']['norm']:.4f} m, held camera {ekf['rmse_camera_held_m']['norm']:.4f} m")

# %% [markdown]
# ## What each part contributes, on the same trials and the same compiled program
# The ablations of `valve_mission` (`vm.CONDITIONS`): the plain DMP instead of the RFDM, the raw camera instead of
# the EKF, the EKF with vjax's navigation aid at every step (not in the 2012 filter; by default it runs only through
# camera gaps of 0.5 s or more), a position push instead of hybrid
# force/motion, and the right surge thruster dead without recovery and with tip-point control. Four trials tell
# little; the 1,000-trial numbers are in docs/benchmarks.md.

# %%
rows = {"main": table(out)}
for name in ("no_rfdm", "no_ekf", "nav_aid", "no_force_control", "broken_thruster", "broken_thruster_tip_point"):
    overrides, broken, removed = vm.CONDITIONS[name]
    cfg = dataclasses.replace(config, **overrides)
    cond = vm.break_thruster(conditions) if broken else conditions
    start = time.perf_counter()
    rows[name] = table(M.missions(keys, cfg, model, rfdm2, rfdm3, cond))
    print(f"{name:28s} {sum(r[1] for r in rows[name])}/{len(keys)} turned  ({removed}; "
          f"{time.perf_counter() - start:.0f} s)")
print(f"{'main':28s} {sum(r[1] for r in rows['main'])}/{len(keys)} turned")
