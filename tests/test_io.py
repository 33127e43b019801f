"""vjax.io: atomic writes with the umask's file mode, JSON errors that name the file, keyed parts."""

import json
import os
import stat

import numpy as np
import pytest

from vjax import io


@pytest.fixture
def umask():
    """Set a umask for one test and restore the previous one."""
    previous = os.umask(0o022)
    try:
        yield lambda mask: os.umask(mask)
    finally:
        os.umask(previous)


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path, umask, mask, expected):
    umask(mask)
    io.write_json(tmp_path / "a.json", {"x": 1})
    io.write_csv(tmp_path / "a.csv", ["h"], [[1]])
    with io.atomic_open(tmp_path / "a.bin", "wb") as f:
        f.write(b"\x00")
    for name in ("a.json", "a.csv", "a.bin"):
        assert mode(tmp_path / name) == expected, name
    # an ordinary open() under the same umask gives the same mode
    with open(tmp_path / "plain", "w"):
        pass
    assert mode(tmp_path / "plain") == expected


def test_figure_mode_follows_the_umask(tmp_path, umask):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    umask(0o022)
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    io.save_figure(fig, tmp_path / "f.png")
    plt.close(fig)
    assert mode(tmp_path / "f.png") == 0o644
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


def test_failed_write_leaves_no_file(tmp_path):
    (tmp_path / "keep.json").write_text('{"old": true}')
    with pytest.raises(RuntimeError):
        with io.atomic_open(tmp_path / "keep.json") as f:
            f.write('{"new": ')
            raise RuntimeError("interrupted")
    assert json.loads((tmp_path / "keep.json").read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.json"]
    with pytest.raises(ValueError, match="mode"):
        with io.atomic_open(tmp_path / "x", "a"):
            pass


def test_read_json_names_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"result": [1, 2')
    with pytest.raises(ValueError, match="broken.json"):
        io.read_json(path)


def test_parts_are_keyed_by_config_version_and_code(tmp_path):
    path = tmp_path / "p.json"
    config = {"run": {"seed": 0, "quick": True}, "part": {"iterations": 10}}
    assert io.load_part(path, config, "1.0", "abc").status == "missing"
    io.store_part(path, config, "1.0", "abc", {"value": [1.5, 2.5]})
    found = io.load_part(path, config, "1.0", "abc")
    assert found.status == "valid" and found.result == {"value": [1.5, 2.5]}
    # the key does not depend on the order of the settings
    reordered = {"part": {"iterations": 10}, "run": {"quick": True, "seed": 0}}
    assert io.load_part(path, reordered, "1.0", "abc").status == "valid"
    other = {"run": {"seed": 1, "quick": True}, "part": {"iterations": 10}}
    stale = io.load_part(path, other, "1.0", "abc")
    assert stale.status == "stale" and "run" in stale.reason and "settings changed" in stale.reason
    assert io.load_part(path, config, "1.1", "abc").reason.startswith("vjax version 1.0 -> 1.1")
    assert "source changed" in io.load_part(path, config, "1.0", "abd").reason
    assert io.part_key(config, "1.0", "abc") != io.part_key(other, "1.0", "abc")


@pytest.mark.parametrize("text", ['{"key": "x", "res', "", "[1, 2]", '{"result": 1}', "\udcff"])
def test_unreadable_parts_are_reported_not_raised(tmp_path, text):
    path = tmp_path / "p.json"
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    found = io.load_part(path, {}, "1.0", "abc")
    assert found.status == "corrupt" and found.result is None
    assert "p.json" in found.reason


def test_source_fingerprint_follows_the_files(tmp_path):
    script = tmp_path / "script.py"
    script.write_text("x = 1\n")
    first = io.source_fingerprint(script)
    assert io.source_fingerprint(script) == first and len(first) == 16
    script.write_text("x = 2\n")
    assert io.source_fingerprint(script) != first


def test_source_fingerprint_follows_shipped_data_files(tmp_path):
    """A result computed with an installed policy (.npz) or tuned RFDMs (.json) must not be reused after others are
    installed; caches, hidden files (an interrupted atomic write's .tmp-*.npz) and other files are not part of it."""
    package = tmp_path / "pkg"
    (package / "sub" / "__pycache__").mkdir(parents=True)
    (package / "a.py").write_text("x = 1\n")
    policy = package / "sub" / "policy.npz"

    def rewrite(path, write):  # new content with a new mtime (equal sizes and a coarse clock must not hide it)
        before = path.stat().st_mtime_ns if path.exists() else 0
        write()
        os.utime(path, ns=(before + 10 ** 9, before + 10 ** 9))

    rewrite(policy, lambda: np.savez(policy, weights=np.zeros(3)))
    first = io.source_fingerprint(package_root=package)
    assert io.source_fingerprint(package_root=package) == first
    for name in ("notes.txt", ".tmp-0a1b.npz", "._a.py", "sub/__pycache__/a.cpython-311.pyc"):
        (package / name).write_bytes(b"not part of the fingerprint")
    assert io.source_fingerprint(package_root=package) == first
    rewrite(policy, lambda: np.savez(policy, weights=np.ones(3)))
    second = io.source_fingerprint(package_root=package)
    assert second != first
    rewrite(package / "a.py", lambda: (package / "a.py").write_text("x = 2\n"))
    third = io.source_fingerprint(package_root=package)
    assert third not in (first, second)
    excluded = io.source_fingerprint(package_root=package, exclude=[policy])
    rewrite(policy, lambda: np.savez(policy, weights=np.full(3, 2.0)))
    assert io.source_fingerprint(package_root=package, exclude=[policy]) == excluded
    assert io.source_fingerprint(package_root=package) != third
    tuned = package / "sub" / "rfdm_tuned.json"  # the installed layer-3 RFDMs are shipped data too
    rewrite(tuned, lambda: tuned.write_text('{"outputs": [1.0]}'))
    fourth = io.source_fingerprint(package_root=package)
    rewrite(tuned, lambda: tuned.write_text('{"outputs": [2.0]}'))
    assert io.source_fingerprint(package_root=package) != fourth
    with pytest.raises(ValueError, match="package_root"):
        io.source_fingerprint(package_root=tmp_path / "missing")
    with pytest.raises(ValueError, match="package_root"):
        io.source_fingerprint(package_root=package / "a.py")


def test_the_installed_recovery_policy_is_in_the_fingerprint_and_mission_recovery_leaves_it_out():
    from pathlib import Path

    from vjax.mission import recovery
    policy = Path(recovery.POLICY_FILE).resolve()
    assert policy.is_relative_to(Path(io.__file__).resolve().parent) and policy.is_file()
    assert io.source_fingerprint(exclude=(recovery.POLICY_FILE,)) != io.source_fingerprint()
