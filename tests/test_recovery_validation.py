"""Issue 10: bad input to the recovery episode's entry points (policy_episode, recovery_objective in every
engine, fleet_episodes in every engine, original_controller_episode, RecoveryTask) is refused with a
ValueError/TypeError naming the argument, before anything is traced; nothing here compiles an episode
except the last tests, which check that the checks do not break vmap and that a valid call still runs."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv.params import cola2_params
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import fleet_episodes

BROKEN = (1.0, 0.0, 1.0, 1.0, 1.0)
ENGINES = ("matrix", "fleet", "fused")
PARAMS = cola2_params()
POLICY = FourierPolicy(kind="constant", num_outputs=2)
TASK = recovery.RecoveryTask(horizon_s=1.0)
THETAS = jnp.zeros((3, 2))

BAD_HEALTH = {
    "above one": (1.0, 1.5, 1.0, 1.0, 1.0),
    "negative": (1.0, -0.2, 1.0, 1.0, 1.0),
    "NaN": (1.0, math.nan, 1.0, 1.0, 1.0),
    "one entry": (0.5,),
    "six entries": (1.0,) * 6,
}
BAD_CONTROLLED = {
    "not a thruster": ((0, 9), ValueError, "horizontal"),
    "heave thruster": ((0, 2), ValueError, "horizontal"),
    "repeated": ((0, 0), ValueError, "repeat"),
    "negative index": ((-1, 4), ValueError, "horizontal"),
    "too many": ((0, 1, 4), ValueError, "outputs"),
    "float index": ((0.0, 4), TypeError, "integer"),
    "not a sequence": (4, TypeError, "sequence"),
}
BAD_TARGET = {"three numbers": (1.0, 2.0, 3.0), "NaN": (math.nan, 0.0), "inf": (0.0, math.inf)}


def entry_points(engine):
    """Each entry point as ``call(health, controlled, target_xy, task, thetas)``."""
    objective = lambda h, c, g, t, th: recovery.recovery_objective(PARAMS, h, POLICY, c, t, g, engine)(th)  # noqa: E731
    fleet = lambda h, c, g, t, th: fleet_episodes(PARAMS, h, POLICY, th, c, t, g, engine)  # noqa: E731
    calls = {f"recovery_objective[{engine}]": objective, f"fleet_episodes[{engine}]": fleet}
    if engine == "matrix":
        def single(h, c, g, t, th):
            return recovery.policy_episode(PARAMS, h, POLICY, th[0], c, t, target_xy=g)

        calls["policy_episode"] = single
    return calls


CALLS = {name: call for engine in ENGINES for name, call in entry_points(engine).items()}


@pytest.mark.parametrize("name", CALLS)
@pytest.mark.parametrize("case", BAD_HEALTH)
def test_bad_health(name, case):
    with pytest.raises(ValueError, match="health"):
        CALLS[name](BAD_HEALTH[case], (0, 4), None, TASK, THETAS)


@pytest.mark.parametrize("case", BAD_HEALTH)
def test_bad_health_original_controller(case):
    with pytest.raises(ValueError, match="health"):
        recovery.original_controller_episode(PARAMS, BAD_HEALTH[case], TASK)


@pytest.mark.parametrize("name", CALLS)
@pytest.mark.parametrize("case", BAD_CONTROLLED)
def test_bad_controlled(name, case):
    controlled, error, message = BAD_CONTROLLED[case]
    with pytest.raises(error, match=message):
        CALLS[name](BROKEN, controlled, None, TASK, THETAS)


@pytest.mark.parametrize("name", CALLS)
@pytest.mark.parametrize("case", BAD_TARGET)
def test_bad_target(name, case):
    with pytest.raises(ValueError, match="target_xy"):
        CALLS[name](BROKEN, (0, 4), BAD_TARGET[case], TASK, THETAS)


@pytest.mark.parametrize("name", CALLS)
@pytest.mark.parametrize("thetas", [jnp.zeros((3, 3)), jnp.zeros((3,)), jnp.zeros((2, 3, 2))])
def test_bad_theta_length(name, thetas):
    with pytest.raises(ValueError, match="theta"):
        CALLS[name](BROKEN, (0, 4), None, TASK, thetas if not name.startswith("policy") else thetas[None])


def test_bad_theta_single_episode():
    for theta in (jnp.zeros(3), jnp.zeros((1, 2)), jnp.zeros(())):
        with pytest.raises(ValueError, match=r"theta must have shape \(2,\)"):
            recovery.policy_episode(PARAMS, BROKEN, POLICY, theta, (0, 4), TASK)


@pytest.mark.parametrize("name", [n for n in CALLS if n.startswith("fleet")])
def test_batched_health_and_targets_of_the_wrong_batch(name):
    with pytest.raises(ValueError, match="health"):
        CALLS[name](jnp.ones((4, 5)), (0, 4), None, TASK, THETAS)
    with pytest.raises(ValueError, match="target_xy"):
        CALLS[name](BROKEN, (0, 4), jnp.zeros((4, 2)), TASK, THETAS)
    objective = recovery.recovery_objective(PARAMS, jnp.ones((4, 5)), POLICY, (0, 4), TASK)  # one per policy
    with pytest.raises(ValueError, match="health"):
        objective(THETAS)  # 3 policies, 4 health rows
    with pytest.raises(ValueError, match="health"):
        recovery.recovery_objective(PARAMS, jnp.ones((4, 6)), POLICY, (0, 4), TASK)
    with pytest.raises(ValueError, match="health"):
        recovery.recovery_objective(PARAMS, jnp.full((4, 5), 1.5), POLICY, (0, 4), TASK)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_failure_time(value):
    with pytest.raises(ValueError, match="failure_time_s"):
        recovery.RecoveryTask(failure_time_s=value)


@pytest.mark.parametrize("value", [-0.1, 60.5])
def test_failure_time_outside_the_episode(value):
    with pytest.raises(ValueError, match="failure_time_s"):
        recovery.RecoveryTask(failure_time_s=value)


def test_bad_task_fields():
    with pytest.raises(ValueError, match="target_xy"):
        recovery.RecoveryTask(target_xy=(math.nan, 0.0))
    with pytest.raises(ValueError, match="target_xy"):
        recovery.RecoveryTask(target_xy=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="target_velocity"):
        recovery.RecoveryTask(target_velocity=(0.0, math.inf))
    with pytest.raises(ValueError, match="depth_m"):
        recovery.RecoveryTask(depth_m=math.nan)
    with pytest.raises(ValueError, match="integrator"):
        recovery.RecoveryTask(integrator="euler")
    with pytest.raises(TypeError, match="failure_time_s"):
        recovery.RecoveryTask(failure_time_s="2")
    with pytest.raises(TypeError, match="dt"):
        recovery.RecoveryTask(dt=True)
    assert recovery.RecoveryTask(target_xy=[1, 2]).target_xy == (1.0, 2.0)  # hashable: a jit static argument
    hash(recovery.RecoveryTask(target_xy=np.array([1.0, 2.0])))


@pytest.mark.parametrize("name", CALLS)
def test_task_of_the_wrong_type(name):
    with pytest.raises(TypeError, match="task"):
        CALLS[name](BROKEN, (0, 4), None, {"horizon_s": 1.0}, THETAS)


@pytest.mark.parametrize("engine", ["fleet", "fused"])
def test_component_engines_refuse_traced_params(engine):  # RK4 they run (tests/test_fused_rk4.py)
    with pytest.raises(ValueError, match="params must be concrete"):
        jax.vmap(lambda m: fleet_episodes(PARAMS.replace(mass_kg=m), BROKEN, POLICY, THETAS, (0, 4), TASK,
                                          engine=engine).cost)(jnp.array([170.0, 180.0]))


def test_bad_engine_and_params():
    with pytest.raises(ValueError, match="engine"):
        recovery.recovery_objective(PARAMS, BROKEN, POLICY, (0, 4), TASK, engine="gpu")
    with pytest.raises(ValueError, match="mass"):
        recovery.policy_episode(cola2_params(mass_kg=-180.0), BROKEN, POLICY, jnp.zeros(2), (0, 4), TASK)
    with pytest.raises(TypeError, match="policy"):
        recovery.policy_episode(PARAMS, BROKEN, "constant", jnp.zeros(2), (0, 4), TASK)


def test_working_thrusters_checks_health():
    assert recovery.working_thrusters(BROKEN) == (0, 4)
    with pytest.raises(ValueError, match="health"):
        recovery.working_thrusters((1.0, 2.0, 1.0, 1.0, 1.0))


def test_shape_checks_run_under_vmap_and_valid_calls_still_run():
    """Under vmap the values are tracers: the shape is still checked, the values are not (they are
    unknown); a valid vmapped call runs and equals the unbatched one."""
    with pytest.raises(ValueError, match="health"):
        jax.vmap(lambda h: recovery.policy_episode(PARAMS, h, POLICY, jnp.zeros(2), (0, 4), TASK).cost)(
            jnp.ones((2, 6)))
    with pytest.raises(ValueError, match="target_xy"):
        jax.vmap(lambda g: recovery.policy_episode(PARAMS, BROKEN, POLICY, jnp.zeros(2), (0, 4), TASK,
                                                   target_xy=g).cost)(jnp.ones((2, 3)))
    health = jnp.array([BROKEN, (1.0, 1.0, 1.0, 1.0, 0.5)])
    theta = jnp.array([0.3, -0.2])
    batched = jax.vmap(lambda h: recovery.policy_episode(PARAMS, h, POLICY, theta, (0, 4), TASK).cost)(health)
    single = [float(recovery.policy_episode(PARAMS, h, POLICY, theta, (0, 4), TASK).cost) for h in health]
    np.testing.assert_allclose(batched, single, rtol=1e-6)
