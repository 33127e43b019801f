"""Probe (twenty-second session): valve_mission's trial 49 (seed 0, main: its one collision on the H100 and the H200)
and trial 0, recorded on the CPU, with MissionConfig.ekf_gate_reset given on the command line (0: the default,
never restart; 3: restart the EKF at the camera after 3 gate rejections in a row). Prints the causes and times.

    PYTHONPATH=. python3 docs/results/probe_trial49_gate_reset.py 0   # ~2 min on 2 CPU cores
"""
import dataclasses, numpy as np, jax
from experiments import valve_mission as vm
from vjax.mission import mission as M
cfg = vm.mission_config((1,), record=True)
keys, cond = vm.trial_inputs(0, 64, cfg)
idx = np.array([49, 0])
k = keys[idx]; c = jax.tree.map(lambda a: a[idx], cond)
model, r2, r3 = vm.skill_and_rfdms()
import sys
cfg = dataclasses.replace(cfg, ekf_gate_reset=int(sys.argv[1]))
out = M.missions(k, cfg, model, r2, r3, c)
print("causes", [M.CAUSES[int(x)] for x in np.asarray(out.cause)], np.asarray(out.time_s))
