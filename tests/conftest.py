import jax
import pytest


@pytest.fixture(scope="module")
def x64():
    """Run a test module in float64 (for tight comparisons), restoring the previous setting after."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


def pytest_sessionfinish(session, exitstatus):
    """A run that collected no tests is a failure, never a pass (pytest's exit code 5 becomes 1)."""
    if exitstatus == 5:
        session.exitstatus = 1
