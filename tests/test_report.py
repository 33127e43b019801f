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
