"""Fourier policies, the eq. 8 cost with its 0.2 m stop, policy search, and sharding over 8 devices."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv.params import cola2_params
from vjax.optim import CMAES
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy, features

BROKEN = jnp.array([1.0, 0.0, 1.0, 1.0, 1.0])


def test_parameter_counts_match_the_chapter():
    assert FourierPolicy(kind="constant", num_outputs=2).num_parameters == 2
    assert FourierPolicy(kind="time", num_outputs=2, order=3).num_parameters == 8
    assert FourierPolicy(kind="state", num_outputs=2, order=3).num_parameters == 32
    assert recovery.working_thrusters(BROKEN) == (0, 4)


def test_fourier_features():
    policy = FourierPolicy(kind="time", order=3, horizon_s=60.0)
    np.testing.assert_allclose(features(policy, jnp.zeros(5), 20.0),
                               [1.0, np.cos(np.pi / 3), np.cos(2 * np.pi / 3), np.cos(np.pi)], atol=1e-6)
    state = FourierPolicy(kind="state", order=2, state_low=(0.0, 0.0), state_high=(2.0, 4.0))
    np.testing.assert_allclose(features(state, jnp.array([1.0, 4.0]), 0.0), [1.0, 0.0, -1.0, -1.0, 1.0], atol=1e-6)


def test_cost_stops_accumulating_within_the_stop_radius():
    params = cola2_params()
    # a task whose target is the start: reached at the first step, so the cost is one step of distance
    task = recovery.RecoveryTask(target_xy=(0.0, 0.0), horizon_s=5.0)
    policy = FourierPolicy(kind="constant", num_outputs=2)
    result = recovery.policy_episode(params, BROKEN, policy, jnp.array([0.8, 0.5]), (0, 4), task)
    assert bool(result.reached) and float(result.end_time) == pytest.approx(task.dt)
    assert float(result.cost) < 0.01
    far = recovery.policy_episode(params, BROKEN, policy, jnp.zeros(2), (0, 4), recovery.RecoveryTask(horizon_s=5.0))
    assert not bool(far.reached)
    assert float(far.cost) == pytest.approx(3.0 * 5.0, rel=0.01)  # it sits 3 m away for 5 s, at rest


def test_policy_search_beats_the_original_controller():
    params = cola2_params()
    task = recovery.RecoveryTask()
    policy = FourierPolicy(kind="time", num_outputs=2)
    objective = recovery.recovery_objective(params, BROKEN, policy, (0, 4), task)
    result = jax.jit(lambda k: CMAES(initial_std=0.3, population_size=8).run(
        k, objective, jnp.zeros(8), 12, (-jnp.ones(8), jnp.ones(8))))(jax.random.key(0))
    episode = recovery.policy_episode(params, BROKEN, policy, result.best_x, (0, 4), task)
    original = recovery.original_controller_episode(params, BROKEN, task, record=False)
    assert float(episode.final_distance) < 0.2 < float(original.final_distance)


def test_gradient_through_the_episode_matches_finite_differences():
    jax.config.update("jax_enable_x64", True)
    try:
        params = cola2_params(jnp.float64)
        task = recovery.RecoveryTask(horizon_s=8.0)
        policy = FourierPolicy(kind="time", num_outputs=2)
        cost = lambda th: recovery.policy_episode(params, BROKEN, policy, th, (0, 4), task).cost  # noqa: E731
        theta = jnp.array([0.3, -0.1, 0.05, 0.02, 0.2, 0.1, -0.05, 0.0], jnp.float64)
        grad = jax.grad(cost)(theta)
        for i in (0, 3, 5):
            e = jnp.zeros(8, jnp.float64).at[i].set(1e-6)
            fd = (cost(theta + e) - cost(theta - e)) / 2e-6
            assert float(grad[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-8)
    finally:
        jax.config.update("jax_enable_x64", False)


def test_recovery_objective_compiles_once_per_configuration(monkeypatch):
    """recovery_objective's objective is traced once per static configuration and shape of thetas:
    calling it again, or building another objective of the same configuration (another health vector:
    an argument, not a constant), does not retrace (the episode's builder runs only while tracing; it
    is counted here). Other vehicle numbers or another P trace again. Values equal direct calls."""
    from vjax.policy import recovery_fleet

    traces = []

    def counted(*args, **kwargs):
        traces.append(1)
        return recovery_fleet.fleet_episodes(*args, **kwargs)

    monkeypatch.setattr(recovery, "fleet_episodes", counted)
    params = cola2_params()
    task = recovery.RecoveryTask(horizon_s=0.7, failure_time_s=0.2)  # a configuration no other test uses
    policy = FourierPolicy(kind="constant", num_outputs=2)
    thetas = jnp.array([[-0.8, 0.3], [0.2, -0.5], [0.0, 0.0]])
    objective = recovery.recovery_objective(params, BROKEN, policy, (0, 4), task, engine="fleet")
    first = objective(thetas)
    second = objective(thetas + 0.1)
    assert len(traces) == 1
    np.testing.assert_allclose(first, recovery_fleet.fleet_episodes(params, BROKEN, policy, thetas, (0, 4), task,
                                                                    engine="fleet").cost, rtol=1e-6)
    assert float(jnp.max(jnp.abs(second - first))) > 1e-3
    partial = (0.5, 0.0, 1.0, 1.0, 0.8)
    other = recovery.recovery_objective(cola2_params(), partial, policy, (0, 4), task, engine="fleet")(thetas)
    assert len(traces) == 1  # same configuration (equal numbers, a new params object), another health
    np.testing.assert_allclose(other, recovery_fleet.fleet_episodes(params, partial, policy, thetas, (0, 4), task,
                                                                    engine="fleet").cost, rtol=1e-6)
    assert float(jnp.max(jnp.abs(other - first))) > 1e-3
    recovery.recovery_objective(cola2_params(mass_kg=190.0), BROKEN, policy, (0, 4), task, engine="fleet")(thetas)
    assert len(traces) == 2  # other vehicle numbers: another configuration
    objective(thetas[:2])
    assert len(traces) == 3  # another P: another shape


def test_progress_curves_and_the_gradient_comparison():
    """experiments.fault_recovery's counting and comparison on synthetic runs: a gradient is two episodes
    simulated (forward + adjoint sweep), GD's last point one; the wall time at a checkpoint is the run's
    times the fraction of iterations done; the success at equal wall time is read off each curve."""
    from experiments import fault_recovery as fr

    iterations, repeats = 40, 2
    index = fr.checkpoint_index(iterations)
    part = {"iterations": iterations, "evaluations": iterations + 1, "wall_s": 4.0,
            "checkpoint_evaluations": [list(index + 1)] * repeats}
    c = fr.CHECKPOINTS
    final = np.full((repeats, c + 1), 1.0)
    final[0, c // 2:] = 0.1  # repeat 0 succeeds from the middle checkpoint on, repeat 1 never
    finite = np.ones((repeats, c + 1), bool)
    gd = fr.progress_curve(part, finite, final, 0.2, gradient=True)
    free = fr.progress_curve(dict(part, wall_s=1.0), finite, final, 0.2, gradient=False)
    np.testing.assert_allclose(gd["episodes_simulated"][:-1], 2 * (index + 1))
    assert gd["episodes_simulated"][-1] == 2 * iterations + 1 and gd["gradient_evaluations"][-1] == iterations + 1
    assert free["episodes_simulated"] == free["evaluations"] and not any(free["gradient_evaluations"])
    np.testing.assert_allclose(gd["wall_s"][:-1], 4.0 * (index + 1) / iterations)
    assert gd["wall_s"][-1] == 4.0
    assert gd["success_rate"][0] == 0.0 and gd["success_rate"][-1] == 0.5
    assert gd["final_distance_median"][-1] == pytest.approx(0.55)
    records = {name: {"curve": curve, "engine": "fleet", "evaluations": part["evaluations"],
                      "wall_s": curve["wall_s"][-1], "success_rate": curve["success_rate"][-1],
                      "final_distance_median": curve["final_distance_median"][-1],
                      "gradient_evaluations": curve["gradient_evaluations"][-1],
                      "episodes_simulated": curve["episodes_simulated"][-1]}
               for name, curve in (("GD-BPTT", gd), ("DE", free))}
    result = fr.comparison({"time": records})["kinds"]["time"]
    assert result["equal_wall_s"] == 1.0 and result["equal_episodes"] == iterations + 1
    # at DE's 1 s, GD has done a quarter of its iterations: before repeat 0's success at the middle
    assert result["methods"]["GD-BPTT"]["success_rate_at_equal_wall"] == 0.0
    assert result["methods"]["DE"]["success_rate_at_equal_wall"] == 0.5
    assert "GD-BPTT" in fr.comparison_table(fr.comparison({"time": records}))


SHARDING_SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    assert jax.device_count() == 8, jax.devices()
    from vjax.auv.params import cola2_params
    from vjax.optim import CMAES
    from vjax.parallel import sharded_vmap
    from vjax.policy import fault_recovery as recovery
    from vjax.policy.fourier import FourierPolicy
    params = cola2_params()
    task = recovery.RecoveryTask(horizon_s=10.0)
    policy = FourierPolicy(kind="constant", num_outputs=2)
    objective = recovery.recovery_objective(params, jnp.array([1.0, 0, 1, 1, 1]), policy, (0, 4), task)
    run = lambda k: CMAES(initial_std=0.3, population_size=6).run(k, objective, jnp.zeros(2), 4, (-jnp.ones(2), jnp.ones(2)))
    keys = jax.random.split(jax.random.key(0), 11)  # not a multiple of 8: padding is exercised
    sharded = sharded_vmap(run)(keys)
    single = jax.jit(jax.vmap(run))(keys)
    assert sharded.best_value.shape == (11,)
    np.testing.assert_allclose(sharded.best_value, single.best_value, rtol=1e-6)
    np.testing.assert_allclose(sharded.best_x, single.best_x, rtol=1e-5, atol=1e-6)
    print("OK", len(sharded.best_value.sharding.device_set) if hasattr(sharded.best_value, "sharding") else 0)
""")


def test_sharded_repeats_equal_single_device_on_8_cpu_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=8", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SHARDING_SCRIPT], env=env, capture_output=True, text=True,
                         timeout=600, cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("OK")


def test_no_import_cycle_in_vjax():
    """No vjax module imports (at module level or inside a function) one that imports it back, directly
    or through others: the recovery episode's engines build on the episode, not on each other."""
    import ast
    import pathlib

    root = pathlib.Path(recovery.__file__).resolve().parents[2]
    graph = {}
    for path in (root / "vjax").rglob("*.py"):
        module = ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("vjax"):
                targets.add(node.module)
                targets.update(f"{node.module}.{a.name}" for a in node.names)  # from vjax.x import module
            elif isinstance(node, ast.Import):
                targets.update(a.name for a in node.names if a.name.startswith("vjax"))
        graph[module] = targets
    graph = {m: {t for t in targets if t in graph and t != m and not m.startswith(t + ".")}
             for m, targets in graph.items()}  # a package's own submodules import it first, by design
    assert "vjax.policy.recovery_fleet" in graph["vjax.policy.fault_recovery"]  # the graph sees the edges

    def cycle_from(node, stack, seen):
        for nxt in sorted(graph[node]):
            if nxt in stack:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in seen:
                seen.add(nxt)
                found = cycle_from(nxt, stack + [nxt], seen)
                if found:
                    return found
        return None

    seen = set()
    for module in sorted(graph):
        if module not in seen:
            seen.add(module)
            assert cycle_from(module, [module], seen) is None, cycle_from(module, [module], set())
