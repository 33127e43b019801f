"""Probe (twenty-second session): MissionConfig.ekf_gate_reset 0 (the default) against 3 on valve_mission's first
128 trials of seed 0 (condition main: the installed tuned RFDMs, the randomised disturbance), on the CPU, paired.

    PYTHONPATH=. python3 docs/results/probe_gate_reset_128.py   # ~10 min on 2 CPU cores
"""
import dataclasses
import time

import numpy as np

from experiments import valve_mission as vm
from vjax.mission import mission as M

N = 128
cfg = vm.mission_config((1,))
keys, cond = vm.trial_inputs(0, N, cfg)
model, r2, r3 = vm.skill_and_rfdms()
out = {}
for after in (0, 3):
    t0 = time.perf_counter()
    o = M.missions(keys, dataclasses.replace(cfg, ekf_gate_reset=after), model, r2, r3, cond,
                   batch_size=vm.batch_size_for(N))
    out[after] = np.asarray(o.success)
    print(f"ekf_gate_reset {after}: {int(out[after].sum())}/{N} turned, causes {vm.cause_counts(o.cause)} "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
print(f"turned only with 3: {np.nonzero(out[3] & ~out[0])[0].tolist()}, only with 0: {np.nonzero(out[0] & ~out[3])[0].tolist()}")
