"""Quick-mode smoke tests of the experiment scripts: files written, numbers finite, resumable."""

import csv
import json
import math

import pytest

from experiments import fuzzy_tuning, price_variants, reproduce, sweep_fuzzy

TINY = fuzzy_tuning.Budget(session_s=20.0, gd_iterations=60, cem_iterations=10, cem_samples=20, cma_iterations=40,
                           price_iterations=100, price_population=40)


def finite(value):
    return value is not None and math.isfinite(value)


@pytest.mark.parametrize("tutor, restarts", [("tsk", 2), ("human", 1)])
def test_fuzzy_tuning_writes_its_results(tmp_path, monkeypatch, tutor, restarts):
    monkeypatch.setattr(fuzzy_tuning, "QUICK", TINY)
    summaries = fuzzy_tuning.main(["--quick", "--out", str(tmp_path), "--tutor", tutor,
                                   "--restarts", str(restarts), "--rfdm", "both" if tutor == "tsk" else "2"])
    for sub in ([tmp_path, tmp_path / "rfdm3"] if tutor == "tsk" else [tmp_path]):
        for name in ("convergence.csv", "table2.csv", "summary.json", "fig3-6_parameter_convergence.png",
                     "fig7_surfaces.png", "objective_convergence.png", "session.npz"):
            assert (sub / name).stat().st_size > 0, name
        summary = json.loads((sub / "summary.json").read_text())
        assert set(summary["optimisers"]) == {"GD", "GD-Adam", "CEM", "CMA-ES", "Price"}
        for values in summary["optimisers"].values():
            assert finite(values["rmse_vs_ref"]) and values["evaluations"] >= values["iterations"] > 0
            assert len(values["rmse_vs_ref_all"]) == restarts
        with open(sub / "table2.csv") as f:
            rows = list(csv.reader(f))
        assert rows[0][1:5] == ["GD", "CEM", "CMA-ES", "Price"] and rows[1][0] == "Ref"
        assert all(math.isfinite(float(v)) for v in rows[1][1:])
        with open(sub / "convergence.csv") as f:
            conv = list(csv.DictReader(f))
        assert {r["optimiser"] for r in conv} == {"GD", "GD-Adam", "CEM", "CMA-ES", "Price"}
        assert all(math.isfinite(float(r["objective"])) for r in conv)
    assert "rfdm2" in summaries
    assert not list(tmp_path.glob("**/.tmp-*"))


def test_sweep_is_resumable(tmp_path, capsys):
    rows = sweep_fuzzy.main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "sweep.csv").exists() and (tmp_path / "sweep_heatmaps.png").exists()
    assert {r["block"] for r in rows} == {"GD", "CMA-ES", "CEM"}
    assert all(0.0 <= r["success_rate"] <= 1.0 and finite(r["median_final_rmse"]) for r in rows)
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "parts").iterdir()}
    capsys.readouterr()
    again = sweep_fuzzy.main(["--quick", "--out", str(tmp_path)])
    assert again == rows
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "parts").iterdir()} == stamps
    assert "already computed" in capsys.readouterr().err


def test_price_variants_and_reproduce(tmp_path, monkeypatch):
    monkeypatch.setattr(price_variants, "VARIANTS", {"default (biased, project)": {}, "outside=redraw": {"outside": "redraw"}})
    summary = price_variants.main(["--quick", "--out", str(tmp_path / "pv")])
    assert set(summary) == {"default (biased, project)", "outside=redraw"}
    assert summary["outside=redraw"]["hartman3"]["success_rate"] == 1.0
    monkeypatch.setattr(reproduce, "EXPERIMENTS", {"price_variants": (price_variants.main, [])})
    assert reproduce.main(["--quick", "--jobs", "1", "--out", str(tmp_path / "all")]) == 0
    assert (tmp_path / "all" / "price_variants" / "price_variants.csv").exists()


def test_dmp_reaching_quick(tmp_path):
    from experiments import dmp_reaching

    summary = dmp_reaching.main(["--quick", "--out", str(tmp_path)])
    for name in ("summary.json", "fig2_reaching.png", "fig5_retract.png", "auv8dof.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert summary["reaching_3d"]["final_position_error_m"] < 0.05
    assert summary["retract"]["final_distance_to_first_attractor_m"] < 0.02
    refinement = summary["via_point_refinement"]
    assert refinement["via_point_miss_after_m"] < refinement["via_point_miss_before_m"]
    assert len(summary["auv_8dof"]["valves"]) == 4
    assert all(math.isfinite(v["end_effector_final_error_m"]) for v in summary["auv_8dof"]["valves"])


def test_dmp_lasa_quick(tmp_path, monkeypatch):
    from experiments import dmp_lasa

    monkeypatch.setattr(dmp_lasa, "QUICK_SHAPES", ("Angle", "Worm"))
    summary = dmp_lasa.main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "lasa.csv").exists() and (tmp_path / "lasa_shapes.png").exists()
    rmse = summary["mean_rmse"]
    assert set(rmse) == {"vjax-consistent", "vjax-literal", "vjax-constant", "movement_primitives-mean",
                         "movement_primitives-own"}
    assert all(math.isfinite(v) for v in rmse.values())
    assert rmse["vjax-consistent"] <= rmse["vjax-constant"]


def test_fault_recovery_quick(tmp_path, monkeypatch):
    from experiments import fault_recovery

    monkeypatch.setattr(fault_recovery, "POLICY_KINDS", ("time",))
    summary = fault_recovery.main(["--quick", "--repeats", "2", "--out", str(tmp_path)])
    for name in ("summary.json", "fig12_thruster_commands.png", "fig13_policies.png", "fig14_trajectories.png"):
        assert (tmp_path / name).stat().st_size > 0
    original = summary["original_controller"]
    assert original["final_error_healthy_m"] < 0.2 < original["final_error_broken_m"]
    records = summary["policies"]["time"]
    assert set(records) == {"Price", "SA", "DE", "CMA-ES", "GD-BPTT"}
    for r in records.values():
        assert 0.0 <= r["success_rate"] <= 1.0 and r["evaluations"] > 0 and r["diverged_runs"] == 0
        assert math.isfinite(r["final_distance_mean"]) and r["compile_s"] > 0 and r["wall_s"] > 0
        # what separates methods that all succeed: cost, path length, time and evaluations to success
        assert finite(r["cost_median"]) and r["path_length_median_m"] >= 3.0 - 0.2  # at least start-to-target
        if r["success_rate"] > 0:
            assert 0 < r["evaluations_to_first_success_median"] <= r["evaluations"]
            assert 0 < r["time_to_target_median_s"] <= 60.0
        else:
            assert r["evaluations_to_first_success_median"] is None
    from vjax.policy.recovery_fleet import choose_engine

    assert records["GD-BPTT"]["engine"] == "fleet" and records["DE"]["engine"] == choose_engine("auto")


def test_fault_recovery_resumes_finished_runs(tmp_path, monkeypatch):
    from experiments import fault_recovery

    monkeypatch.setattr(fault_recovery, "POLICY_KINDS", ("constant",))
    argv = ["--quick", "--repeats", "2", "--optimisers", "DE", "--out", str(tmp_path)]
    first = fault_recovery.main(argv)
    assert (tmp_path / "parts" / "run_constant_DE.json").exists()

    def no_search(*args, **kwargs):
        raise AssertionError("a finished run was searched again")

    monkeypatch.setattr(fault_recovery, "search", no_search)
    second = fault_recovery.main(argv)  # from the stored part; the episodes are replayed from best_x
    assert second["policies"] == first["policies"]
    with pytest.raises(AssertionError, match="searched again"):  # another seed is another run
        fault_recovery.main([*argv[:-2], "--seed", "1", "--out", str(tmp_path)])


def test_failure_atlas_quick(tmp_path):
    from experiments import failure_atlas

    reachable = failure_atlas.main(["--quick", "--out", str(tmp_path)])
    assert reachable.shape == (8,)
    assert (tmp_path / "atlas.png").read_bytes()[:4] == b"\x89PNG"
    rows = list(csv.DictReader(open(tmp_path / "atlas.csv")))
    assert len(rows) == 8 and all(math.isfinite(float(r["final_distance_m"])) for r in rows)


def test_fault_recovery_falls_back_when_the_fused_kernel_does_not_compile(monkeypatch):
    from experiments import fault_recovery
    from vjax.auv.params import cola2_params
    from vjax.optim import DifferentialEvolution
    from vjax.policy import recovery_fleet
    from vjax.policy.fault_recovery import RecoveryTask

    def unsupported(*args, **kwargs):
        raise NotImplementedError("no Triton lowering for this primitive")

    monkeypatch.setattr(recovery_fleet, "adjoint_rollout", unsupported)  # the fused engine's Pallas rollout
    with pytest.warns(UserWarning, match="falling back to the fleet engine"):
        *_, wall, compile_s, engine = fault_recovery.search(
            cola2_params(), "constant", "DE", DifferentialEvolution(population_size=4), 2, 2, 0,
            RecoveryTask(horizon_s=2.0), engine="fused")
    assert engine == "fleet" and wall > 0 and compile_s > 0


def test_valve_mission_statistics_against_scipy_and_by_hand():
    """experiments.valve_mission's Wilson interval against scipy's binomtest, and its cause counts, bins and
    episode picks on hand-made outcomes (no mission is compiled: CI time; the missions themselves are
    covered by tests/test_mission.py)."""
    import numpy as np
    from scipy.stats import binomtest

    from experiments import valve_mission as vm
    from experiments.common import success_rate, wilson_interval

    for k, n in ((0, 7), (3, 16), (800, 1000), (16, 16)):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)
        rate = success_rate(np.arange(n) < k)
        assert (rate["successes"], rate["n"]) == (k, n) and rate["success_rate"] == pytest.approx(k / n)
        assert rate["interval"] == pytest.approx([ci.low, ci.high], abs=1e-9)
    assert math.isnan(success_rate([])["success_rate"])
    for n in range(1, 200):  # the interval holds the rate (rounding left it a few ulps inside at 0 and n of n)
        for k in (0, n // 3, n):
            low, high = wilson_interval(k, n)
            assert low <= k / n <= high
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0
    causes = [0, 4, 4, 5, 1, 0]
    names = vm.M.CAUSES
    assert vm.cause_counts(causes) == {names[0]: 2, names[1]: 1, names[4]: 2, names[5]: 1}
    values = [0.0, 0.01, 0.02, 0.03, 0.04, 0.05]
    success = [True, False, True, True, False, False]
    bins = vm.binned_rates(np.array(values), np.array(success), np.array([0.0, 0.025, 0.05]))
    assert [b["n"] for b in bins] == [3, 3]  # the last edge is inclusive
    assert [b["success_rate"] for b in bins] == [pytest.approx(2 / 3), pytest.approx(1 / 3)]
    picks = vm.pick_episodes({"success": [False, False, True, False], "cause": [4, 5, 0, 5]}, count=4)
    assert picks == [2, 1, 0, 3]  # first success, first blocked valve, first other failure, the rest
    # many trials on the CPU run in vmapped chunks (one vmapped program of 256+ trials never returned there)
    assert vm.batch_size_for(1000, "cpu") == vm.CPU_CHUNK == 32
    assert vm.batch_size_for(vm.CPU_CHUNK, "cpu") is None and vm.batch_size_for(1000, "gpu") is None
    with pytest.raises(ValueError, match="trials"):
        vm.batch_size_for(0, "cpu")
    # every broken-thruster condition breaks the thruster, the tank's on the tank's trials
    for name, (overrides, broken, _) in vm.CONDITIONS.items():
        assert broken == ("broken" in name), name
        assert (overrides.get("current_max_mps") == 0.0) == name.startswith("paper"), name


def test_mission_recovery_cost_ranks_failures_by_how_close_they_came():
    """The in-world search's cost: 0 for a success, 1 + 0.25 (1 - exp(-closest / 0.1)) for a failure (by hand)."""
    import numpy as np
    from experiments import mission_recovery as mr
    cost = mr.trial_cost([True, False, False, False], [0.5, 0.0, 0.1, 10.0])
    np.testing.assert_allclose(cost, [0.0, 1.0, 1.0 + 0.25 * (1 - math.exp(-1.0)), 1.25], rtol=1e-12, atol=1e-12)
    assert mr.trial_cost([False], [np.nan])[0] == 1.25  # a non-finite distance is costed as the farthest
    for success, closest in (([], []), ([True, False], [0.1]), ([1, 0], [0.1, 0.2]), ([False], [-0.1])):
        with pytest.raises(ValueError, match="trial_cost"):
            mr.trial_cost(success, closest)


def test_valve_mission_paired_time_compares_only_trials_both_turned():
    """The ablations' time cost: differences over the trials both conditions turned (by hand)."""
    import numpy as np
    from experiments import valve_mission as vm
    main = {"success": [True, True, False, True], "time_s": [30.0, 40.0, 90.0, 20.0]}
    other = {"success": [True, False, True, True], "time_s": [33.0, 90.0, 50.0, 21.0]}
    got = vm.paired_time(main, other)
    half = 1.96 * np.std([3.0, 1.0], ddof=1) / np.sqrt(2)
    assert got["n"] == 2 and got["median_s"] == 2.0 and got["mean_s"] == 2.0
    np.testing.assert_allclose(got["mean_interval_s"], [2.0 - half, 2.0 + half], rtol=1e-12)
    assert vm.paired_time(main, {"success": [False] * 4, "time_s": [0.0] * 4}) is None


def test_valve_mission_strong_oscillation_redraws_only_the_oscillation():
    """The strong-oscillation trials: amplitude and frequency inside the top of the range, everything else (and
    the arrays' dtypes, so the compiled program) the main trials', the same draws for the same seed."""
    import jax
    import numpy as np
    from experiments import valve_mission as vm
    from vjax.mission import mission as M
    _, base = vm.trial_inputs(0, 64, M.MissionConfig())
    strong = vm.strong_oscillation(base, 0)
    (m_lo, m_hi), (hz_lo, hz_hi) = vm.STRONG_OSCILLATION
    amp, hz = np.asarray(strong.oscillation_m), np.asarray(strong.oscillation_hz)
    assert (m_lo <= amp).all() and (amp <= m_hi).all() and (hz_lo <= hz).all() and (hz <= hz_hi).all()
    assert amp.std() > 0.1 * (m_hi - m_lo) and hz.std() > 0.1 * (hz_hi - hz_lo)  # drawn, not a constant
    assert (np.asarray(base.oscillation_m) < m_lo).mean() > 0.5  # the nominal draws were mostly below: changed
    for name in M.Conditions._fields:
        a, b = getattr(base, name), getattr(strong, name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.weak_type == b.weak_type, name
        if name not in ("oscillation_m", "oscillation_hz"):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    again = vm.strong_oscillation(base, 0)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool((a == b).all()), strong, again))
    assert not np.array_equal(np.asarray(vm.strong_oscillation(base, 1).oscillation_m), amp)
    with pytest.raises(ValueError, match="ranges"):
        vm.strong_oscillation(base, 0, ((0.05, 0.04), (0.2, 0.25)))
    with pytest.raises(ValueError, match="ranges"):
        vm.strong_oscillation(base, 0, ((0.04, float("nan")), (0.2, 0.25)))
    with pytest.raises(ValueError, match="seed"):
        vm.strong_oscillation(base, -1)
    with pytest.raises(ValueError, match="conditions.health"):
        vm.strong_oscillation(base._replace(health=base.health.at[0, 0].set(1.5)), 0)  # health outside [0, 1]
