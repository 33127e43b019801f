"""The experiments' command line: arguments checked before any work, resumable parts keyed by the full
configuration, --fresh, Ctrl-C. No experiment computes anything here (its work is replaced by stubs)."""

import argparse
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import vjax
from experiments import common, failure_atlas, fault_recovery, fuzzy_tuning, price_variants, reproduce, sweep_fuzzy

ROOT = Path(__file__).resolve().parents[1]


def no_work(*args, **kwargs):
    raise AssertionError("work started before the arguments were checked")


def error_of(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    return err.splitlines()[-1]


def test_unwritable_out_fails_before_any_work(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setattr(sweep_fuzzy, "setup", no_work)
    monkeypatch.setattr(fault_recovery, "cola2_params", no_work)
    for main in (sweep_fuzzy.main, fault_recovery.main, fuzzy_tuning.main, failure_atlas.main, reproduce.main):
        line = error_of(main, ["--quick", "--out", str(blocker / "results")], capsys)
        assert "--out" in line and str(blocker / "results") in line and "cannot" in line, line


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes anywhere")
def test_read_only_out_fails_first(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        monkeypatch.setattr(sweep_fuzzy, "setup", no_work)
        line = error_of(sweep_fuzzy.main, ["--out", str(folder)], capsys)
        assert "cannot write a file there" in line
    finally:
        folder.chmod(0o700)


@pytest.mark.parametrize("value", ["1e20", "-1", str(2**32), "0.5", "seven"])
def test_bad_seed_is_rejected(tmp_path, monkeypatch, capsys, value):
    monkeypatch.setattr(sweep_fuzzy, "setup", no_work)
    line = error_of(sweep_fuzzy.main, ["--seed", value, "--out", str(tmp_path)], capsys)
    assert "--seed" in line and "2**32 - 1" in line and repr(value) in line


def test_seed_range_ends_are_accepted():
    assert common.seed("0") == 0 and common.seed(str(2**32 - 1)) == 2**32 - 1


@pytest.mark.parametrize("main, argv, flag", [
    (sweep_fuzzy.main, ["--target", "-1"], "--target"),
    (sweep_fuzzy.main, ["--target", "0"], "--target"),
    (sweep_fuzzy.main, ["--target", "inf"], "--target"),
    (fault_recovery.main, ["--repeats", "0"], "--repeats"),
    (fault_recovery.main, ["--evaluations", "-100"], "--evaluations"),
    (fuzzy_tuning.main, ["--restarts", "0"], "--restarts"),
    (price_variants.main, ["--seeds", "0"], "--seeds"),
    (price_variants.main, ["--iterations", "-5"], "--iterations"),
])
def test_out_of_range_numbers_are_rejected(tmp_path, monkeypatch, capsys, main, argv, flag):
    monkeypatch.setattr(sweep_fuzzy, "setup", no_work)
    monkeypatch.setattr(fault_recovery, "cola2_params", no_work)
    monkeypatch.setattr(fuzzy_tuning, "tune_rfdm", no_work)
    monkeypatch.setattr(price_variants, "evaluate_variant", no_work)
    line = error_of(main, [*argv, "--out", str(tmp_path)], capsys)
    assert f"argument {flag}: expected" in line and repr(argv[1]) in line


def test_help_shows_defaults_resuming_and_fresh(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "300")  # one option per line
    with pytest.raises(SystemExit) as exit_info:
        sweep_fuzzy.main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert "(default: 0.0044)" in text and "(default: results/sweep_fuzzy)" in text
    assert "--fresh" in text and "Resuming" in text
    assert "well under a minute" not in text


# ------------------------------------------------------------------------------------ parts


def namespace(tmp_path, **settings):
    return argparse.Namespace(out=tmp_path, fresh=False, seed=0, quick=True, **settings)


class Counter:
    def __init__(self, value):
        self.calls, self.value = 0, value

    def __call__(self):
        self.calls += 1
        return self.value


def test_a_part_is_reused_only_with_the_same_configuration(tmp_path, monkeypatch):
    compute = Counter({"x": [1.0, 2.0]})
    parts = common.Parts(namespace(tmp_path), __file__)
    assert parts.get("p", compute, iterations=10) == {"x": [1.0, 2.0]} and compute.calls == 1
    assert common.Parts(namespace(tmp_path), __file__).get("p", compute, iterations=10) == {"x": [1.0, 2.0]}
    assert compute.calls == 1  # reused
    # --out and --fresh are not part of the configuration
    moved = namespace(tmp_path)
    moved.out = tmp_path
    common.Parts(moved, __file__).get("p", compute, iterations=10)
    assert compute.calls == 1
    # a changed run setting, part setting or vjax version recomputes
    common.Parts(namespace(tmp_path, target=0.01), __file__).get("p", compute, iterations=10)
    assert compute.calls == 2
    args = namespace(tmp_path, target=0.01)
    args.seed = 1
    common.Parts(args, __file__).get("p", compute, iterations=10)
    assert compute.calls == 3
    common.Parts(args, __file__).get("p", compute, iterations=11)
    assert compute.calls == 4
    monkeypatch.setattr(vjax, "__version__", vjax.__version__ + ".dev1")
    common.Parts(args, __file__).get("p", compute, iterations=11)
    assert compute.calls == 5
    stored = json.loads((tmp_path / "parts" / "p.json").read_text())
    assert stored["vjax_version"].endswith(".dev1") and stored["config"]["part"] == {"iterations": 11}
    assert stored["config"]["run"] == {"quick": True, "seed": 1, "target": 0.01}


def test_stale_part_is_reported(tmp_path, capsys):
    progress = common.Progress("t")
    common.Parts(namespace(tmp_path), __file__, progress).get("p", Counter(1), iterations=10)
    common.Parts(namespace(tmp_path), __file__, progress).get("p", Counter(1), iterations=20)
    err = capsys.readouterr().err
    assert "stale" in err and "iterations" in err and "10 -> 20" in err


def test_truncated_part_is_recomputed_with_a_warning_naming_it(tmp_path):
    compute = Counter([1, 2, 3])
    common.Parts(namespace(tmp_path), __file__).get("p", compute)
    path = tmp_path / "parts" / "p.json"
    path.write_text(path.read_text()[:25])  # an interrupted copy, a full disk, ...
    with pytest.warns(UserWarning, match=r"p\.json.*unreadable") as record:
        assert common.Parts(namespace(tmp_path), __file__).get("p", compute) == [1, 2, 3]
    assert str(path) in str(record[0].message)
    assert compute.calls == 2
    assert json.loads(path.read_text())["result"] == [1, 2, 3]  # repaired


def test_fresh_recomputes_and_overwrites(tmp_path):
    common.Parts(namespace(tmp_path), __file__).get("p", Counter("old"))
    args = namespace(tmp_path)
    args.fresh = True
    compute = Counter("new")
    assert common.Parts(args, __file__).get("p", compute) == "new" and compute.calls == 1
    assert common.Parts(namespace(tmp_path), __file__).get("p", Counter("unused")) == "new"


def test_part_files_follow_the_umask(tmp_path):
    previous = os.umask(0o022)
    try:
        common.Parts(namespace(tmp_path), __file__).get("p", Counter(1))
    finally:
        os.umask(previous)
    assert stat.S_IMODE(os.stat(tmp_path / "parts" / "p.json").st_mode) == 0o644


# ------------------------------------------------------------------------------- Ctrl-C, resume


def test_ctrl_c_exits_130_with_one_line_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(price_variants, "VARIANTS", {"a": {}, "b": {"outside": "redraw"}})
    calls, interrupt_at = [], [3]

    def interrupted_on_the_third(settings, name, seeds, iterations, seed, options=None):
        calls.append((tuple(settings.items()), name))
        if len(calls) == interrupt_at[0]:
            raise KeyboardInterrupt
        return {"success_rate": 1.0, "median_evaluations_to_success": 10.0, "median_final_gap": 0.0,
                "evaluations_budget": 20}

    monkeypatch.setattr(price_variants, "evaluate_variant", interrupted_on_the_third)
    argv = ["--quick", "--out", str(tmp_path)]
    assert common.cli(price_variants.main, argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and err[-1].startswith("interrupted (Ctrl-C)")
    assert not any("Traceback" in line for line in err)
    assert len(list((tmp_path / "parts").glob("*.json"))) == 2
    assert not list(tmp_path.glob("**/.tmp-*"))
    calls.clear()
    interrupt_at[0] = None
    assert common.cli(price_variants.main, argv) == 0
    redraw = (("outside", "redraw"),)
    assert calls == [(redraw, "hartman3"), (redraw, "shekel5")]  # only the unfinished parts
    assert (tmp_path / "summary.json").exists()


def test_ctrl_c_from_the_shell(tmp_path):
    """The script's own entry point: a KeyboardInterrupt inside main is one line and exit status 130."""
    code = "import sys\nfrom experiments import common\ndef main(argv):\n    raise KeyboardInterrupt\nsys.exit(common.cli(main))\n"
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 130
    assert done.stderr.strip().startswith("interrupted (Ctrl-C)") and len(done.stderr.strip().splitlines()) == 1


def test_reproduce_help_runs_from_the_repository_root():
    done = subprocess.run([sys.executable, "-m", "experiments.reproduce", "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and "--fresh" in done.stdout and "--only" in done.stdout


FAKE_EXPERIMENTS = '''
import os, sys, time
from experiments.common import base_parser, parse_args


def fast(argv=None):
    args = parse_args(base_parser("a fake experiment", "x"), argv)
    (args.out / "done").write_text(str(os.getpid()))
    print(f"table of {args.out.name}")


def slow(argv=None):
    args = parse_args(base_parser("a fake experiment", "x"), argv)
    (args.out / "started").write_text(str(os.getpid()))
    time.sleep(300)
    (args.out / "done").write_text("1")
'''


@pytest.fixture
def fake_experiments(tmp_path, monkeypatch):
    folder = tmp_path / "fake"
    folder.mkdir()
    (folder / "fake_experiments.py").write_text(FAKE_EXPERIMENTS)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", str(folder))
    import fake_experiments

    return fake_experiments


def test_reproduce_runs_experiments_in_parallel_processes(tmp_path, monkeypatch, capsys, fake_experiments):
    monkeypatch.setattr(reproduce, "EXPERIMENTS", {"one": (fake_experiments.fast, []), "two": (fake_experiments.fast, []),
                                                   "three": (fake_experiments.fast, [])})
    assert reproduce.main(["--quick", "--jobs", "2", "--out", str(tmp_path / "all")]) == 0
    out = capsys.readouterr().out
    for name in ("one", "two", "three"):
        assert f"table of {name}" in out
        assert int((tmp_path / "all" / name / "done").read_text()) != os.getpid()  # its own process
    total = [line.split() for line in out.splitlines() if line.strip().startswith("total (wall)")]
    assert len(total) == 1 and total[0][-1] == "ok"  # the summary table's total row


def test_ctrl_c_stops_the_parallel_experiments(tmp_path):
    folder = tmp_path / "fake"
    folder.mkdir()
    (folder / "fake_experiments.py").write_text(FAKE_EXPERIMENTS)
    out = tmp_path / "all"
    code = ("import sys\nimport fake_experiments\nfrom experiments import common, reproduce\n"
            "reproduce.EXPERIMENTS = {'a': (fake_experiments.slow, []), 'b': (fake_experiments.slow, [])}\n"
            f"sys.exit(common.cli(reproduce.main, ['--jobs', '2', '--out', {str(out)!r}]))\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(folder), str(ROOT)]))
    import signal
    import time

    # SIGINT at its default in the child: a shell's background job (``pytest ... &``) inherits SIGINT ignored,
    # and Python then leaves it ignored, so the Ctrl-C below would never arrive
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    started = [out / "a" / "started", out / "b" / "started"]
    deadline = time.monotonic() + 120
    while not all(p.exists() and p.read_text() for p in started):
        assert time.monotonic() < deadline and parent.poll() is None, "the experiments did not start"
        time.sleep(0.2)
    parent.send_signal(signal.SIGINT)
    _, err = parent.communicate(timeout=180)  # generous: under a loaded CI both workers compete
    assert parent.returncode == 130
    assert [line for line in err.splitlines() if "interrupted" in line] == [
        "interrupted (Ctrl-C): finished results and parts are kept; run the same command again to resume"]
    assert "Traceback" not in err
    for p in started:  # the children are gone and did not finish
        with pytest.raises(ProcessLookupError):
            os.kill(int(p.read_text()), 0)
        assert not (p.parent / "done").exists()


def test_reproduce_runs_an_optional_experiment_only_when_named(tmp_path, monkeypatch, capsys, fake_experiments):
    assert set(reproduce.OPTIONAL) == {"valve_mission"} and set(reproduce.OPTIONAL) <= set(reproduce.EXPERIMENTS)
    monkeypatch.setattr(reproduce, "EXPERIMENTS", {"one": (fake_experiments.fast, []), "two": (fake_experiments.fast, [])})
    monkeypatch.setattr(reproduce, "OPTIONAL", ("two",))
    assert reproduce.main(["--quick", "--jobs", "1", "--out", str(tmp_path / "default")]) == 0
    assert (tmp_path / "default" / "one" / "done").exists() and not (tmp_path / "default" / "two").exists()
    assert reproduce.main(["--quick", "--jobs", "1", "--only", "two", "--out", str(tmp_path / "named")]) == 0
    assert (tmp_path / "named" / "two" / "done").exists() and not (tmp_path / "named" / "one").exists()
