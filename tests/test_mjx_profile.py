"""benchmarks/mjx_profile.py on the CPU (the vehicle world, 4 worlds, 2 steps): the MJX stages it times in turn
reproduce one ``mjx.step``, the shares add up, and the profiler trace yields kernels and a busy fraction."""

import json

import numpy as np
import pytest

from benchmarks import mjx_profile


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("mjx_profile")
    return mjx_profile.main(["--config", "vehicle", "--quick", "--no-report", "--out", str(out)]), out


def test_the_stages_compose_to_mjx_step_and_the_shares_add_up(result):
    res, out = result
    assert res["stages_vs_step_max_abs"] < 1e-6
    stages = res["rows"][:len(mjx_profile.STAGES)]
    assert [r[0] for r in stages] == [name for name, _ in mjx_profile.STAGES]
    np.testing.assert_allclose(sum(r[2] for r in stages), 100.0, rtol=1e-9)
    total = res["rows"][len(mjx_profile.STAGES)]
    assert total[0] == "sum of the stages" and total[1] == pytest.approx(sum(r[1] for r in stages))
    assert json.loads((out / "mjx_profile.json").read_text())["n"] == 4


def test_the_whole_steps_are_traced(result):
    res, _ = result
    assert set(res["traced"]) == {"stock mjx.step (whole)", "hydro World.physics_step (whole)"}
    for t in res["traced"].values():
        assert t["kernels_per_step"] > 0 and 0 < t["device_busy_us_per_step"] <= t["wall_us_per_step"] * 1.5
    assert all(v > 0 for v in res["world_steps_per_s"].values())


def test_bad_sizes_raise():
    with pytest.raises(ValueError, match="--n"):
        mjx_profile.main(["--n", "0", "--no-report"])
