"""experiments.strong_oscillation's per-mission summary on synthetic recorded missions (the mission runs themselves
are valve_mission's, tested in test_valve_mission_run.py and test_mission.py)."""

import numpy as np
import pytest

from experiments import strong_oscillation as so
from vjax.mission import operational as op

LIMITS = ((-0.43, 1.54), (-0.1, 1.45), (-1.22, 0.645), None)


def synthetic_trace(steps=10, end=7, contact=3, normal=50.0):
    """A recorded mission of ``steps`` steps of 0.05 s that ends after step ``end`` (frozen after it), first in
    contact at step ``contact``."""
    t = np.minimum(np.arange(steps), end) * 0.05
    mode = np.where(np.arange(steps) < contact, op.APPROACH, op.PUSH)
    mode[contact + 2:] = op.TURN
    qpos = np.zeros((steps, 15))
    qpos[:, 7:11] = [0.2, 1.0, 0.3, 0.0]
    qpos[end:, 8] = 1.449  # joint 2 at its upper limit at the end
    force = np.zeros((steps, 3))
    force[5] = [3.0, 4.0, 0.0]
    normal_force = np.zeros(steps)
    normal_force[min(contact, steps - 1)] = normal
    p_true = np.tile([0.05, 0.0, -0.02], (steps, 1))
    phase = np.linspace(1.0, 0.0, steps)
    return {"time": t, "mode": mode, "qpos": qpos, "force": force, "normal_force": normal_force,
            "p_true": p_true, "phase": phase}


def test_live_steps_stops_where_time_stops():
    assert so.live_steps({"time": np.array([0.0, 0.05, 0.1, 0.1, 0.1])}) == 3
    assert so.live_steps({"time": np.array([0.0, 0.05, 0.1])}) == 3
    assert so.live_steps({"time": np.array([0.0, 0.0])}) == 1


def test_joints_at_limits_names_each_joint_near_a_bound():
    assert so.joints_at_limits([0.0, 1.445, 0.0, 9.0], LIMITS) == ["joint2 upper"]
    assert so.joints_at_limits([-0.43, 0.5, 0.7, 0.0], LIMITS) == ["joint1 lower", "joint3 upper"]  # past a bound too
    assert so.joints_at_limits([0.0, 0.5, 0.0, -99.0], LIMITS) == []  # joint 4 has no limit
    with pytest.raises(ValueError, match="shape"):
        so.joints_at_limits([0.0, 0.5], LIMITS)


def test_mission_facts_at_the_first_contact_and_the_end():
    facts = so.mission_facts(synthetic_trace(), contact_threshold_n=20.0, limits=LIMITS)
    contact, end = facts["contact"], facts["end"]
    assert contact["time_s"] == pytest.approx(0.15) and contact["phase"] == pytest.approx(1.0 - 3 / 9)
    assert contact["by"] == "force" and contact["normal_force_n"] == 50.0
    assert contact["tip_distance_m"] == pytest.approx(np.hypot(0.05, 0.02))
    assert end["time_s"] == pytest.approx(0.35) and end["mode"] == "turn"
    assert end["at_limit"] == ["joint2 upper"] and end["max_force_n"] == pytest.approx(5.0)
    assert end["turn_s"] == pytest.approx(3 * 0.05)  # steps 5, 6, 7 before the end
    quiet = so.mission_facts(synthetic_trace(normal=5.0), contact_threshold_n=20.0, limits=LIMITS)
    assert quiet["contact"]["by"] == "skill end"
    never = synthetic_trace(contact=10)
    assert so.mission_facts(never, 20.0, LIMITS)["contact"] is None


def test_group_medians_count_and_take_medians():
    a = so.mission_facts(synthetic_trace(normal=50.0), 20.0, LIMITS)
    b = so.mission_facts(synthetic_trace(normal=10.0), 20.0, LIMITS)
    g = so.group_medians([a, b])
    assert g["missions"] == 2 and g["contacts_by_force"] == 1
    assert g["contact_normal_force_n"] == pytest.approx(30.0)
    assert g["ended_with_a_joint_at_a_limit"] == 2 and g["end_elbow_rad"] == pytest.approx(0.3)
    assert so.group_medians([])["contact_phase"] is None
