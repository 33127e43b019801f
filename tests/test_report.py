"""experiments/report.py: the reproduction report built from small fake summary.json files."""

import json
import re
from pathlib import Path

import pytest

from experiments import paper_numbers as P
from experiments import report

PNG = bytes.fromhex("89504e470d0a1a0a0000000d4948445200000001000000010806000000" "1f15c4890000000d49444154789c6360000002000154a24f5d0000000049454e44ae426082")


def write(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


@pytest.fixture()
def results(tmp_path):
    # Table II: GD within the tolerance, CEM outside, CMA-ES and GD the two closest
    tol = P.TOLERANCES["table2_abs"]
    table2 = {"Ref vs GD": P.TABLE2_ICRA2013["Ref vs GD"] + 0.5 * tol,
              "Ref vs CEM": P.TABLE2_ICRA2013["Ref vs CEM"] + 2 * tol,
              "Ref vs CMA-ES": 0.01, "Ref vs Price": 0.5}
    write(tmp_path / "fuzzy_tuning" / "summary.json",
          {"tutor": "tsk", "restarts": 1, "table2": table2,
           "optimisers": {"GD": {"iterations": 7, "evaluations": 8, "rmse_vs_ref": 0.04}}})
    (tmp_path / "fuzzy_tuning" / "fig7_surfaces.png").write_bytes(PNG)
    policies = {kind: {opt: {"parameters": n, "success_rate": 0.5 if opt == "SA" else 1.0,
                             "final_distance_median": 0.15}
                       for opt in P.RECOVERY_OPTIMISERS}
                for kind, n in P.POLICY_PARAMETERS.items()}
    policies["state"]["DE"]["parameters"] = 31  # a wrong parameter count is a difference
    write(tmp_path / "fault_recovery" / "summary.json",
          {"task": {"horizon_s": 60.0, "stop_radius_m": 0.2, "repeats": 3, "evaluations_budget": 10},
           "original_controller": {"final_error_healthy_m": 0.05, "final_error_broken_m": 1.5},
           "policies": policies})
    (tmp_path / "fault_recovery" / "fig13_policies.png").write_bytes(PNG)
    (tmp_path / "fault_recovery" / "extra").mkdir()
    (tmp_path / "fault_recovery" / "extra" / "other.png").write_bytes(PNG)  # a figure no row names
    return tmp_path


def rows_by_item(out_dir):
    return {row.item: row for sec in report.build_sections(out_dir) for row in sec.rows}


def test_values_and_verdicts_follow_the_tolerance(results):
    rows = rows_by_item(results)
    gd, cem = rows["Table II Ref vs GD (tutor tsk)"], rows["Table II Ref vs CEM (tutor tsk)"]
    assert gd.verdict == "reproduced" and cem.verdict == "differs"
    assert gd.vjax == f"{P.TABLE2_ICRA2013['Ref vs GD'] + 0.5 * P.TOLERANCES['table2_abs']:.4f}"
    assert gd.paper == "0.0263"
    assert rows["Table II: the two closest to Ref"].verdict == "reproduced"
    assert rows["Table II GD vs CEM (tutor tsk)"].verdict == "not run"  # absent from the fake summary
    assert rows["Fig. 12 original controller"].verdict == "reproduced"
    assert rows["Fig. 13 time policy, Price"].verdict == "reproduced"
    assert rows["Fig. 13 time policy, SA"].verdict == "differs"          # 0.5 < 0.8
    assert rows["Fig. 13 state policy, DE"].verdict == "differs"         # 31 parameters, not 32
    assert rows["Fig. 14 simulated recovery"].verdict == "reproduced"


def test_the_closest_two_differ_when_the_order_does(results):
    path = results / "fuzzy_tuning" / "summary.json"
    data = json.loads(path.read_text())
    data["table2"]["Ref vs Price"] = 0.0
    data["table2"]["Ref vs GD"] = 0.9
    path.write_text(json.dumps(data))
    assert rows_by_item(results)["Table II: the two closest to Ref"].verdict == "differs"


def test_missing_experiments_are_not_run(results):
    rows = rows_by_item(results)
    for item in ("Fig. 2 reaching from 6 demonstrations", "§3.5 reversal mid-way (Fig. 5)",
                 "Fig. 10-11 four valves, success", "LASA shapes: vjax vs movement_primitives",
                 "Table II Ref vs GD (simulated human tutor)"):
        assert rows[item].verdict == "not run", item
        assert rows[item].vjax == "not run", item


def test_markdown_and_html_files(results):
    path = report.write_report(results, setting="quick", device="cpu: fake")
    text = path.read_text()
    assert path == results / "report.md"
    assert "setting**: quick" in text and "cpu: fake" in text
    assert "0.0263" in text and "**not run**" in text
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert "fuzzy_tuning/fig7_surfaces.png" in links and "fault_recovery/fig13_policies.png" in links
    for link in links:
        assert (results / link).is_file(), link
    assert "fault_recovery/fig14_trajectories.png" not in links  # not produced: named, not linked
    assert "Fig. 14 trajectories: not produced" in text
    html = (results / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3  # the two mapped figures and the extra one below
    assert "[fault_recovery/extra/other.png](fault_recovery/extra/other.png)" in text  # every figure is linked


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="out_dir"):
        report.write_report(tmp_path / "missing")
    with pytest.raises(ValueError, match="setting"):
        report.write_report(tmp_path, setting="fast")


def test_cli(results, capsys):
    assert report.main(["--out", str(results), "--full"]) == 0
    assert "setting**: full" in (results / "report.md").read_text()


def test_mission_rows_read_valve_mission_and_persistent_autonomy(results):
    """The complete mission's rows: the EKF, the grasp-and-turn loop, the tank's 80 %, retract-and-resume and the
    persistent-autonomy run, each from its summary (missing ones 'not run')."""
    rows = rows_by_item(results)
    for item in ("§3.1 EKF (constant acceleration, camera + AHRS)", "Fig. 5-6 grasp-and-turn loop with perturbations",
                 "§V valve turning in the tank (complete mission)", "§2 persistent autonomy (tank mission)",
                 "Fig. 5 retract and resume in the closed-loop mission"):
        assert rows[item].verdict == "not run", item
    assert "--only valve_mission" in rows["§V valve turning in the tank (complete mission)"].why  # how to run it
    write(results / "valve_mission" / "summary.json", {
        "trials": 8, "valves": [1], "rfdm": "untuned", "success_rate": 0.75,
        "success_rate_free_valves": {"success_rate": 6 / 7},
        "paper_conditions": {"success_rate": 0.75},  # below the paper's 80 %: differs
        "ablations": {"no_rfdm": {"success_rate": 0.5}},
        "ekf": {"steps": 100, "rmse_ekf_m": {"norm": 0.01}, "gaps_rmse_ekf_m": {"norm": 0.02},
                "gaps_rmse_camera_held_m": {"norm": 0.03}},
        "retract_resume": {"plotted": {"conditions": "random trial 3 of the main run", "outcome": "success",
                                       "segment": {"retreat_s": 1.5}}}})
    write(results / "persistent_autonomy" / "summary.json", {"missions": [
        {"valves_turned": 20, "valve_tasks": 32, "blocked_reported_correctly": 8, "locked_valves": 8,
         "total_time_s": 1800.0}]})
    rows = rows_by_item(results)
    ekf = rows["§3.1 EKF (constant acceleration, camera + AHRS)"]
    assert ekf.verdict == "reproduced" and "0.0200 m (held camera 0.0300 m)" in ekf.vjax
    loop = rows["Fig. 5-6 grasp-and-turn loop with perturbations"]
    assert loop.verdict == "reproduced" and loop.vjax.startswith("0.857")  # 6/7 >= 0.8
    tank = rows["§V valve turning in the tank (complete mission)"]
    assert tank.verdict == "differs" and tank.vjax.startswith("0.750 of 8")
    ablations = rows["ablations of the complete mission (same trials)"]
    assert "main 0.750" in ablations.vjax and "no_rfdm 0.500" in ablations.vjax and "no_ekf not run" in ablations.vjax
    assert rows["Fig. 5 retract and resume in the closed-loop mission"].verdict == "reproduced"
    persistent = rows["§2 persistent autonomy (tank mission)"]
    assert persistent.vjax.startswith("20 of 32 valve tasks turned, 8 of 8") and "30.0 min" in persistent.vjax
    data = json.loads((results / "valve_mission" / "summary.json").read_text())
    data["ekf"]["gaps_rmse_ekf_m"]["norm"] = 0.05  # the EKF worse than the held sample in the gaps: differs
    write(results / "valve_mission" / "summary.json", data)
    assert rows_by_item(results)["§3.1 EKF (constant acceleration, camera + AHRS)"].verdict == "differs"
