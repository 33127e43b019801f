"""Smoke runs of the benchmark scripts at tiny sizes (CPU): every table is produced, its rates are
positive and finite, and the fast engines agree with the reference engine. Speed itself is never
asserted here (benchmarks/ measures it, on a GPU)."""

import math

import pytest

from benchmarks import fault_recovery as fault_recovery_benchmark
from benchmarks import fossen as fossen_benchmark


@pytest.fixture(scope="module")
def fossen_tables():
    return fossen_benchmark.main(["--quick", "--no-report", "--sizes", "1", "3", "--dtypes", "float32"])


def test_fossen_benchmark_rows(fossen_tables):
    engines = {row[1] for row in fossen_tables.rows}
    assert engines == {"vmap semi_implicit_euler", "vmap rk4", "fleet SoA euler, unroll 1"}  # fused: GPU only
    # every engine measured at every requested size, with the script's 100 steps per call, and a
    # measured (positive, finite) time and NumPy baseline rate in each row
    assert sorted((row[1], row[2]) for row in fossen_tables.rows) == sorted(
        (engine, size) for engine in engines for size in (1, 3))
    for _dtype, _engine, _size, steps, seconds, rate, numpy_rate, speed_up in fossen_tables.rows:
        assert steps == 100
        assert 0 < seconds < math.inf and 0 < rate < math.inf and 0 < numpy_rate < math.inf
        assert 0 < speed_up < math.inf
    assert not fossen_tables.failures


def test_fossen_benchmark_compiled_step_structure(fossen_tables):
    structure = {row[1]: row for row in fossen_tables.structure}
    assert set(structure) == {"vmap semi_implicit_euler", "vmap rk4", "fleet SoA euler, unroll 1"}
    for _dtype, _engine, _size, kernels, bytes_per_step, bound, _rate in structure.values():
        # at least the state (17 floats) is read and written once per vehicle-step
        assert kernels >= 1 and bytes_per_step >= 2 * 17 * 4 and bound > 0
    # RK4 evaluates the dynamics four times a step: more kernels than semi-implicit Euler
    assert structure["vmap rk4"][3] > structure["vmap semi_implicit_euler"][3]


def test_fault_recovery_benchmark_tables():
    tables = fault_recovery_benchmark.main(["--no-report", "--sizes", "4", "--price-iterations", "1", "2",
                                            "--unrolls", "1"])
    assert [row[0] for row in tables["episodes"]] == ["matrix", "fleet"]
    assert tables["episodes"][1][-1] < 1e-3  # fleet costs vs the matrix engine's, relative
    assert [row[0] for row in tables["price"]] == ["matrix", "fleet"]
    assert all(math.isfinite(row[5]) for row in tables["price"])  # ms/iteration (a difference of two timings)
    gradient = {row[0]: row for row in tables["gradient"]}
    assert set(gradient) == {"matrix", "fleet, unroll 1"}
    assert gradient["fleet, unroll 1"][-1] < 1e-3  # the two engines' BPTT gradients agree


def test_mjx_benchmark_plan_orders_goal_rows_first_and_ablations_at_the_largest_n():
    from benchmarks import mjx as mjx_benchmark

    jobs = mjx_benchmark.plan(("vehicle", "vehicle+arm"), [1, 16_384, 32_768], {16_384, 32_768}, capped=True,
                              ablations=("mujoco-line-search", "no-sensors"))
    assert jobs[:3] == [("vehicle+arm", "hydro", 16_384), ("vehicle+arm", "hydro", 32_768), ("generation", None, None)]
    ablations = [job for job in jobs if job[1] in ("mujoco-line-search", "no-sensors")]
    assert ablations == [("vehicle+arm", "mujoco-line-search", 32_768), ("vehicle+arm", "no-sensors", 32_768)]
    assert jobs.index(ablations[0]) > jobs.index(("vehicle+arm", "capped", 32_768))
    assert jobs[-2:] == [("vehicle", "hydro", 1), ("vehicle+arm", "hydro", 1)]  # no stock row at N = 1 (not asked)
    assert len(jobs) == len(set(jobs))
    assert ("generation", None, None) not in mjx_benchmark.plan(("vehicle+arm",), [32_768], {32_768}, capped=False,
                                                                generation=False)
