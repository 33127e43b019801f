"""Probe (twenty-second session): who decides well with the right surge thruster broken, in the tank's conditions
with tip-point control (valve_mission's paper_broken_thruster_tip_point, its first 32 trials of seed 0, CPU):
the installed tuned RFDMs, the untuned RFDMs, or the tutor that layer 3 copies (MissionConfig.tutor).

    PYTHONPATH=. python3 docs/results/probe_broken_thruster_tutor.py   # ~3 min on 2 CPU cores
"""
import dataclasses, time, numpy as np
from experiments import valve_mission as vm
from vjax.mission import mission as M
from vjax.fuzzy import rfdm
N=32
cfg = vm.mission_config((1,), **vm.PAPER_OVERRIDES)
keys, cond = vm.trial_inputs(0, N, cfg)
cond = vm.break_thruster(cond)
model, t2, t3 = vm.skill_and_rfdms()
u2, u3 = rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()
for name, c, r in (("tuned", dataclasses.replace(cfg, recovery=3), (t2, t3)), ("untuned", dataclasses.replace(cfg, recovery=3), (u2, u3)),
                   ("tutor", dataclasses.replace(cfg, recovery=3, tutor=True), (u2, u3))):
    t0=time.perf_counter()
    out = M.missions(keys, c, model, *r, cond)
    s = np.asarray(out.success)
    print(name, int(s.sum()), "/", N, vm.cause_counts(out.cause), f"{time.perf_counter()-t0:.0f} s", flush=True)
