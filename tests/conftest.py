import os
import shutil
import tempfile

import jax
import pytest

CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
_OWN_CACHE = "VJAX_TEST_OWN_COMPILATION_CACHE"  # set where this session made the cache (and removes it at the end)


def pytest_configure(config):
    """One persistent compilation cache for the whole test session, shared by the xdist workers and the notebooks'
    kernels (they inherit the environment): a program that several tests, experiments or notebooks compile (the
    same shapes and options) is compiled once. A temporary folder, removed at the end, unless the user set
    ``JAX_COMPILATION_CACHE_DIR``; ``VJAX_NO_COMPILATION_CACHE=1`` turns it off. Programs that compile in under
    0.5 s are not stored (writing them costs more than it saves)."""
    if os.environ.get("VJAX_NO_COMPILATION_CACHE", "") not in ("", "0"):
        return
    if not os.environ.get(CACHE_ENV):
        os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="vjax-test-jax-cache-")
        os.environ[_OWN_CACHE] = os.environ[CACHE_ENV]
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    jax.config.update("jax_compilation_cache_dir", os.environ[CACHE_ENV])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


# The files that take a minute or more of one xdist worker, longest first (JUnit times of a clean-clone run of
# .ci/run, 2026-12-25; the panel world's fused step estimated from a single-process run). A scheduling hint only:
# a stale entry costs time, never a result.
LONGEST_FIRST = (
    "tests/test_experiments.py", "tests/test_mission.py", "tests/test_optim.py", "tests/test_sim.py",
    "tests/test_fused_adjoint.py", "tests/test_dmp.py", "tests/test_sim_fused_panel.py",
    "tests/test_benchmarks.py", "tests/test_sim_fused.py",
    "tests/test_mjx_profile.py", "tests/test_fused.py", "tests/test_fused_rk4.py", "tests/test_closed_loop.py",
    "notebooks/05_complete_mission.ipynb", "tests/test_valve_mission_run.py", "tests/test_mission_layer3.py",
    "tests/test_sim_reach.py",
)


def pytest_collection_modifyitems(session, config, items):
    """xdist's ``--dist loadfile`` hands whole files to its workers in collection order: the long files go first
    (longest-processing-time-first scheduling), so that a run does not end with one worker on a long file while the
    other idles. Only the order of files changes; each file's tests keep theirs (a stable sort). test_mission.py
    runs well before test_valve_mission_run.py and notebook 05, which reuse its compiled mission program through the
    session's compilation cache."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))


@pytest.fixture(scope="module")
def x64():
    """Run a test module in float64 (for tight comparisons), restoring the previous setting after."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


def pytest_sessionfinish(session, exitstatus):
    """A run that collected no tests is a failure, never a pass (pytest's exit code 5 becomes 1); the session's own
    compilation cache is removed (by the process that made it, not by an xdist worker)."""
    if exitstatus == 5:
        session.exitstatus = 1
    own = os.environ.get(_OWN_CACHE)
    if own and not os.environ.get("PYTEST_XDIST_WORKER"):
        shutil.rmtree(own, ignore_errors=True)
