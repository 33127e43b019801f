"""The persistent-autonomy run's reconstruction of valves and attempts from a mission trace
(experiments/persistent_autonomy.py), on a hand-built trace whose events are known."""

import numpy as np
import pytest

from experiments.persistent_autonomy import reconstruct
from vjax.mission.operational import APPROACH, PUSH, RETRACT, TURN

TURN_ANGLE = 1.5
HANDLES = np.array([[0.0, -0.4, 0.0], [0.0, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.8, 0.0]])
LOCKED = np.array([0.0, 1.0, 0.0, 0.0])
# valve 0: approach, push, turn, retract (turned); valve 1: two aborted attempts (reported blocked);
# valve 2: the trace ends while approaching (failed)
MODES = ([APPROACH] * 3 + [PUSH] * 2 + [TURN] * 3 + [RETRACT] * 2
         + [APPROACH] * 2 + [PUSH] + [RETRACT] * 2 + [APPROACH] * 2 + [PUSH] + [RETRACT] * 2
         + [APPROACH] * 3)
INDEX = [0] * 10 + [1] * 10 + [2] * 3


@pytest.fixture(scope="module")
def trace():
    mode = np.array(MODES)
    index = np.array(INDEX)
    t = 0.05 * np.arange(mode.size)
    angle = np.zeros(mode.size)
    angle[5:8] = np.linspace(0.0, TURN_ANGLE, 3)  # valve 0 turned by the full angle
    angle[8:10] = TURN_ANGLE
    tip = np.stack([0.01 * np.sin(t), 0.01 * np.cos(t), 0.001 * t], axis=1)  # a continuous tip path
    p_true = tip - HANDLES[index]  # the tip-to-handle vector jumps where the valve changes
    return {"time": t, "mode": mode, "valve_angle": angle, "p_true": p_true, "valve_index": index}


def test_reconstruct_finds_each_valve_and_attempt(trace):
    valves, attempts, problems = reconstruct(trace, HANDLES, (0, 1, 2, 3), TURN_ANGLE, LOCKED)
    assert problems == []
    assert [(v["valve"], v["status"], v["attempts"]) for v in valves] == [(0, "turned", 1), (1, "blocked", 2),
                                                                          (2, "failed", 1)]
    assert valves[1]["blocked_correct"] is True and valves[0]["blocked_correct"] is None
    assert [(a["valve"], a["attempt"], a["result"]) for a in attempts] == [
        (0, 1, "turned"), (1, 1, "aborted"), (1, 2, "aborted"), (2, 1, "unfinished")]
    assert attempts[0]["t_contact"] == pytest.approx(trace["time"][3])
    assert attempts[2]["t_start"] == pytest.approx(trace["time"][15])
    assert valves[2]["t_start"] == pytest.approx(trace["time"][20])


def test_reconstruct_without_valve_index_falls_back_to_the_jumps(trace):
    with_index = reconstruct(trace, HANDLES, (0, 1, 2, 3), TURN_ANGLE, LOCKED)
    legacy = {k: v for k, v in trace.items() if k != "valve_index"}
    assert reconstruct(legacy, HANDLES, (0, 1, 2, 3), TURN_ANGLE, LOCKED) == with_index


def test_reconstruct_reports_a_switch_the_tip_path_does_not_show(trace):
    smooth = dict(trace, p_true=trace["p_true"] + HANDLES[trace["valve_index"]])  # no jump at the switches
    valves, _, problems = reconstruct(smooth, HANDLES, (0, 1, 2, 3), TURN_ANGLE, LOCKED)
    assert sum("valve switch without a jump" in p for p in problems) == 2  # at t = 0.50 s and 1.00 s
    assert sum("does not match valve" in p for p in problems) == 2  # and the offsets are not the handles'
    assert len(problems) == 4
    assert [v["status"] for v in valves] == ["turned", "blocked", "failed"]  # the windows still come from the index
