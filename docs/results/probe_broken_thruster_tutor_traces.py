"""Probe (twenty-second session): the recorded traces of the tutor deciding with the right surge thruster broken, in
the tank's conditions with tip-point control (the first 8 trials of valve_mission's paper_broken_thruster_tip_point,
seed 0, CPU): where the tutor's decision went below the abort threshold in contact, and the inputs it read there.

    PYTHONPATH=. python3 docs/results/probe_broken_thruster_tutor_traces.py   # ~2 min on 2 CPU cores
"""
import dataclasses, numpy as np
from experiments import valve_mission as vm
from vjax.mission import mission as M, operational as op
N=8
cfg = vm.mission_config((1,), **vm.PAPER_OVERRIDES)
keys, cond = vm.trial_inputs(0, N, cfg)
cond = vm.break_thruster(cond)
model, t2, t3 = vm.skill_and_rfdms(tuned=False)
c = dataclasses.replace(cfg, recovery=3, tutor=True, record=True)
out = M.missions(keys, c, model, t2, t3, cond)
print("causes", [M.CAUSES[int(x)] for x in np.asarray(out.cause)])
tr = {k: np.asarray(out.trace[k]) for k in ("mode", "decision", "inputs3", "near", "grip", "time", "active")}
for i in range(N):
    m = tr["mode"][i]; contact = ((m == op.PUSH) | (m == op.TURN)) & tr["active"][i]
    if not contact.any(): print(i, "no contact"); continue
    x = tr["inputs3"][i][contact]; d = tr["decision"][i][contact]; g = tr["grip"][i][contact]
    low = d < c.abort_threshold
    print(i, M.CAUSES[int(np.asarray(out.cause)[i])], "contact steps", contact.sum(), "grasped", g.sum(),
          "decision<abort", low.sum(), "| on those: movement median %.2f gamma median %.2f dist %.2f" % (
          np.median(x[low, 1]) if low.any() else -1, np.median(x[low, 2]) if low.any() else -1, np.median(x[low, 0]) if low.any() else -1),
          "| movement median over contact %.2f, gamma %.2f" % (np.median(x[:, 1]), np.median(x[:, 2])))
for i in range(N):
    m = tr["mode"][i][tr["active"][i]]
    print(i, "active steps per mode (approach, push, turn, retract):", [int((m == k).sum()) for k in (op.APPROACH, op.PUSH, op.TURN, op.RETRACT)])
