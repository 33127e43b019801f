"""experiments.valve_mission's main path end to end on a tiny run: the parts, summary.json, trials.csv and the
figures agree with each other, and a second call reads every part back instead of running a mission."""

import csv
import json

import numpy as np
import pytest

from experiments import valve_mission as vm

TRIALS = 4
HORIZON_S = 60.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One call: 4 trials of main and paper, 60 s, no rendered frames: one compiled program (recorded: at most
    RECORD_MAX trials), the program of tests/test_mission.py's complete missions and notebook 05 (the same lowered
    text: 4 recorded trials of 60 s on valve 1), so that the test session's compilation cache compiles it once."""
    out = tmp_path_factory.mktemp("valve_mission")
    argv = ["--trials", str(TRIALS), "--only", "main", "paper", "--horizon-s", str(HORIZON_S), "--frames", "0",
            "--out", str(out)]
    assert vm.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "trials.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return argv, out, summary, rows


def test_summary_and_trials_csv_agree(run):
    _, out, summary, rows = run
    assert summary["trials"] == TRIALS and summary["horizon_s"] == HORIZON_S
    assert sorted(r["condition"] for r in rows) == ["main"] * TRIALS + ["paper"] * TRIALS
    for name, section in (("main", summary), ("paper", summary["paper_conditions"])):
        mine = [r for r in rows if r["condition"] == name]
        success = np.array([int(r["success"]) for r in mine])
        assert section["success_rate"] == pytest.approx(success.mean())
        lo, hi = section["interval"]
        assert 0.0 <= lo <= section["success_rate"] <= hi <= 1.0
        causes = {}
        for r in mine:
            if not int(r["success"]):
                causes[r["cause"]] = causes.get(r["cause"], 0) + 1
        assert {k: v for k, v in section["failure_causes"].items() if k != "none"} == causes
        for r in mine:  # a success ends inside the horizon; a failure's cause is a named one
            assert 0.0 <= float(r["time_s"]) <= HORIZON_S + 1e-6
            assert (r["cause"] == "none") == bool(int(r["success"]))
    paper = [r for r in rows if r["condition"] == "paper"]
    assert all(float(r["current_mps"]) == 0.0 and float(r["oscillation_m"]) == 0.0 and int(r["blocked"]) == 0
               for r in paper)  # the tank's overrides reached the trials
    main = [r for r in rows if r["condition"] == "main"]
    assert [float(r["dropout"]) for r in main] == [float(r["dropout"]) for r in paper]  # the same draws otherwise


def test_figures_and_episode_sections_are_written(run):
    _, out, summary, _ = run
    for name in ("fig_success_vs_disturbance.png", "fig_episode.png", "fig_reproduction_8dof.png", "fig_ekf.png"):
        assert (out / name).stat().st_size > 0, name
    assert summary["episode"]["source"] == "main run (recorded)"
    assert summary["episode"]["plotted"] in range(TRIALS)
    ekf = summary["ekf"]
    assert ekf["trials"] == [e["trial"] for e in ekf["per_episode"]] and ekf["steps"] > 0
    for which in ("rmse_ekf_m", "rmse_camera_held_m"):  # the pooled RMSE is the step-weighted one of the episodes
        pooled = sum(e["steps"] * e[which]["norm"] ** 2 for e in ekf["per_episode"]) / ekf["steps"]
        assert ekf[which]["norm"] == pytest.approx(np.sqrt(pooled), rel=1e-9)
        assert 0.0 < ekf[which]["norm"] < 0.1  # the camera's noise is 5 mm; a 10 cm error is a broken estimate
    assert any("--frames 0" in n for n in summary["notes"])


def test_the_missions_decide_with_layer_3s_installed_rfdms(run):
    """The default deciders are the tuned pair installed by experiments/mission_tuning.py --install (not typed in);
    the untuned_rfdm ablation, and only it, gets the untuned systems."""
    from vjax.fuzzy import rfdm
    from vjax.fuzzy.tsk import to_vector
    from vjax.mission import layer3

    summary = run[2]
    assert "tuned RFDM-2 / RFDM-3 (layer 3, installed" in summary["rfdm"]
    assert summary["rfdm_tuning"]["source"] == "experiments/mission_tuning.py"
    tuned = layer3.installed_rfdms()
    for name in vm.CONDITIONS:
        got = vm.condition_rfdms(name, tuned)
        want = (rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned()) if name == "untuned_rfdm" else tuned
        for g, w in zip(got, want):
            np.testing.assert_array_equal(np.asarray(to_vector(g)), np.asarray(to_vector(w)), err_msg=name)
    assert "untuned_rfdm" in vm.ABLATIONS
    for batch in vm.RECORDED_BATCHES:  # the recorded batches run main's RFDMs
        assert all(a is b for a, b in zip(vm.condition_rfdms(batch, tuned), tuned))
    with pytest.raises(ValueError, match="name"):
        vm.condition_rfdms("no_such_condition", tuned)


def test_second_call_reads_every_part_back(run, monkeypatch):
    argv, out, first, _ = run

    def no_compile(*args, **kwargs):
        raise AssertionError("a finished part was computed again")

    monkeypatch.setattr(vm, "compile_missions", no_compile)
    assert vm.main(argv) == 0
    second = json.loads((out / "summary.json").read_text())
    for key in ("success_rate", "interval", "failure_causes", "paper_conditions", "parts_s_total"):
        assert second[key] == first[key], key
