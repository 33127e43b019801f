"""The extended DMP: fitting, reproduction, reversal, frames, metrics, transformations, bad input."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.data.demonstrations import valve_reaching_demonstrations
from vjax.dmp import (
    DMPConfig,
    RolloutConfig,
    TargetFrame,
    dtw_distance,
    fit_dmp,
    fit_from_arrays,
    initial_state,
    manipulator_command,
    points_from_frame,
    points_to_frame,
    prepare_demonstrations,
    reproduce,
    rollout,
    time_aligned_rmse,
    wrap_angle,
)
from vjax.dmp.model import equilibrium, local_quadratic_derivatives
from vjax.dmp.refine import refine_attractors, via_point_error

pytestmark = pytest.mark.usefixtures("x64")


@pytest.fixture(scope="module")
def demos():
    return valve_reaching_demonstrations(jax.random.key(0), num_demos=4, num_dofs=3)


@pytest.fixture(scope="module")
def model(demos):
    return fit_dmp(*demos, DMPConfig(num_gaussians=15, kp_min=20.0, kp_max=200.0))


def smooth_curve(num=300, duration=3.0):
    t = np.linspace(0, duration, num)
    u = t / duration
    s = u**3 * (10 - 15 * u + 6 * u**2)
    return t, np.stack([np.cos(np.pi * s) - 1, 0.5 * np.sin(np.pi * s)], axis=1)


def test_single_demonstration_reproduced_with_many_gaussians():
    t, x = smooth_curve()
    model = fit_dmp([t], [x], DMPConfig(num_gaussians=40, kp_min=100.0, kp_max=400.0))
    dt = t[1] - t[0]
    path = reproduce(model, x[0], RolloutConfig(num_steps=len(t), dt=dt)).position
    length = np.sum(np.linalg.norm(np.diff(x, axis=0), axis=1))
    assert float(time_aligned_rmse(path, jnp.asarray(x))) < 0.01 * length


def test_converges_to_goal_from_random_starts(model):
    config = RolloutConfig(num_steps=int(2.0 * float(model.duration) / 0.01), dt=0.01)
    starts = model.attractors[0] + jax.random.uniform(jax.random.key(1), (16, 3), minval=-0.3, maxval=0.3)
    finals = jax.jit(jax.vmap(lambda s: rollout(model, initial_state(model, s), config).position[-1]))(starts)
    assert float(jnp.max(jnp.linalg.norm(finals - model.goal, axis=-1))) < 5e-3


def test_retracting_returns_to_the_first_attractor(model):
    steps = int(2.0 * float(model.duration) / 0.01)
    switch = int(0.5 * float(model.duration) / 0.01)
    decision = np.concatenate([np.ones(switch), -np.ones(steps - switch)])
    start = np.asarray(model.attractors[0]) + np.array([0.05, -0.05, 0.02])
    traj = reproduce(model, start, RolloutConfig(num_steps=steps, dt=0.01), decision=decision)
    first = equilibrium(model, 0.0)  # the first attractor of the mixture (where the skill starts)
    assert float(traj.phase[-1]) == pytest.approx(1.0)
    assert float(jnp.linalg.norm(traj.position[-1] - first)) < 2e-3
    assert float(jnp.linalg.norm(traj.position[switch] - first)) > 0.2  # it had gone far


def test_switching_direction_is_smooth_without_phase_reset(model):
    steps = 600
    decision = np.sign(np.sin(np.linspace(0, 6 * np.pi, steps)))  # switches 5 times
    traj = reproduce(model, np.asarray(model.attractors[0]), RolloutConfig(num_steps=steps, dt=0.01), decision=decision)
    log_phase = np.log(np.asarray(traj.phase))
    assert np.max(np.abs(np.diff(log_phase))) <= float(model.alpha) * 0.01 + 1e-12  # never jumps
    assert np.max(np.linalg.norm(np.diff(np.asarray(traj.velocity), axis=0), axis=1)) < 0.2  # bounded accel * dt


def test_learned_stiffness_is_spd_within_range(model):
    k = np.asarray(model.stiffness)
    np.testing.assert_allclose(k, np.swapaxes(k, 1, 2), atol=1e-9)
    eig = np.linalg.eigvalsh(k)
    assert eig.min() >= 20.0 - 1e-6 and eig.max() <= 200.0 + 1e-6
    assert np.isclose(eig.min(), 20.0) and np.isclose(eig.max(), 200.0)


def test_consistent_variant_beats_literal_with_a_wide_range(demos):
    errors = {}
    for method in ("literal", "consistent"):
        m = fit_dmp(*demos, DMPConfig(num_gaussians=15, kp_min=10.0, kp_max=1000.0, method=method))
        config = RolloutConfig(num_steps=int(float(m.duration) / 0.01), dt=0.01)
        errors[method] = np.mean([float(time_aligned_rmse(reproduce(m, p[0], config).position, jnp.asarray(p)))
                                  for p in demos[1]])
    assert errors["consistent"] < errors["literal"]


def test_translating_the_target_translates_the_reproduction(model):
    config = RolloutConfig(num_steps=300, dt=0.01)
    local_start = np.asarray(model.attractors[0]) + 0.05
    paths = []
    for frame in (TargetFrame(jnp.array([1.0, 2.0, 3.0]), jnp.array(0.3)),
                  TargetFrame(jnp.array([1.5, 1.0, 3.2]), jnp.array(0.3))):
        world_start = points_from_frame(jnp.asarray(local_start), frame)
        local = points_to_frame(world_start, frame)
        paths.append(points_from_frame(reproduce(model, np.asarray(local), config).position, frame))
    np.testing.assert_allclose(paths[1] - paths[0], np.broadcast_to([0.5, -1.0, 0.2], paths[0].shape), atol=1e-9)


def test_angle_dimension_wraps_across_pi():
    t = np.linspace(0.0, 2.0, 200)
    u = t / 2.0
    angle = wrap_angle(2.9 + 0.6 * (u**3 * (10 - 15 * u + 6 * u**2)))  # 2.9 -> 3.5 = -2.78: crosses +pi
    model = fit_dmp([t], [np.asarray(angle)[:, None]], DMPConfig(num_gaussians=20, kp_min=50, kp_max=200,
                                                                 angle_dims=(0,)))
    path = reproduce(model, np.array([2.9]), RolloutConfig(num_steps=300, dt=0.01)).position[:, 0]
    steps = np.abs(np.asarray(wrap_angle(jnp.diff(path))))
    assert steps.max() < 0.05  # no 2 pi detour
    assert abs(float(wrap_angle(path[-1] - (3.5 - 2 * np.pi)))) < 0.01
    # started across the cut, it still takes the short way
    other = reproduce(model, np.array([-3.1]), RolloutConfig(num_steps=300, dt=0.01)).position[:, 0]
    assert abs(float(wrap_angle(other[-1] - (3.5 - 2 * np.pi)))) < 0.01


def test_jit_vmap_agree_with_plain_call(model):
    config = RolloutConfig(num_steps=100, dt=0.01)
    starts = jnp.asarray(model.attractors[0]) + jnp.array([[0.0, 0.1, 0.0], [0.1, 0.0, -0.1]])
    plain = [rollout(model, initial_state(model, s), config).position for s in starts]
    jitted = jax.jit(lambda s: rollout(model, initial_state(model, s), config).position)
    batched = jax.vmap(jitted)(starts)
    for i in range(2):
        np.testing.assert_allclose(jitted(starts[i]), plain[i], atol=1e-12)
        np.testing.assert_allclose(batched[i], plain[i], atol=1e-12)


def test_grad_through_rollout_matches_finite_differences(model):
    config = RolloutConfig(num_steps=80, dt=0.01)
    start = jnp.asarray(model.attractors[0]) + 0.05

    def final_x(attractors):
        m = model.replace(attractors=attractors)
        return rollout(m, initial_state(m, start), config).position[-1, 0]

    grad = jax.grad(final_x)(model.attractors)
    h = 1e-6
    for i, d in [(0, 0), (1, 0), (2, 1), (3, 2)]:
        e = jnp.zeros_like(model.attractors).at[i, d].set(h)
        fd = (final_x(model.attractors + e) - final_x(model.attractors - e)) / (2 * h)
        assert float(grad[i, d]) == pytest.approx(float(fd), rel=1e-5, abs=1e-9)


def test_refinement_passes_a_via_point(model):
    config = RolloutConfig(num_steps=200, dt=0.01)
    start = jnp.asarray(model.attractors[0])
    base = rollout(model, initial_state(model, start), config).position[100]
    via = base + jnp.array([0.0, 0.0, 0.04])
    refined, losses = refine_attractors(model, lambda m: via_point_error(m, start, 100, via, config), 150, 1e-2)
    after = rollout(refined, initial_state(refined, start), config).position[100]
    assert float(jnp.linalg.norm(after - via)) < 0.25 * 0.04
    assert float(losses[-1]) < float(losses[0])


def test_fit_vmaps_over_skills(demos):
    config = DMPConfig(num_gaussians=8)
    a = prepare_demonstrations(*demos, config=config)
    b = prepare_demonstrations(demos[0], [p + 1.0 for p in demos[1]], config=config)
    stacked = jax.tree.map(lambda x, y: jnp.stack([x, y]), a, b)
    batched = jax.vmap(lambda d: fit_from_arrays(d, config))(stacked)
    single = fit_from_arrays(b, config)
    np.testing.assert_allclose(batched.attractors[1], single.attractors, atol=1e-8)
    np.testing.assert_allclose(batched.attractors[1] - batched.attractors[0], 1.0, atol=1e-6)


def test_local_quadratic_differentiator_is_exact_on_quadratics():
    t = jnp.sort(jax.random.uniform(jax.random.key(2), (40,))) * 2.0  # uneven time stamps
    x = (1.0 + 2.0 * t - 3.0 * t**2)[:, None]
    p, v, a = local_quadratic_derivatives(t, x, jnp.ones(40), 3)
    np.testing.assert_allclose(p, x, atol=1e-9)
    np.testing.assert_allclose(v[:, 0], 2.0 - 6.0 * t, atol=1e-5)
    np.testing.assert_allclose(a[:, 0], -6.0, atol=1e-4)


def brute_force_dtw(a, b):
    n, m = len(a), len(b)
    d = np.full((n + 1, m + 1), np.inf)
    d[0, 0] = 0.0
    for i, j in itertools.product(range(1, n + 1), range(1, m + 1)):
        d[i, j] = np.linalg.norm(a[i - 1] - b[j - 1]) + min(d[i - 1, j], d[i, j - 1], d[i - 1, j - 1])
    return d[n, m]


@pytest.mark.parametrize("n, m", [(1, 1), (5, 7), (9, 4), (12, 12)])
def test_dtw_matches_brute_force(n, m):
    rng = np.random.default_rng(n * 13 + m)
    a, b = rng.standard_normal((n, 2)), rng.standard_normal((m, 2))
    assert float(dtw_distance(jnp.asarray(a), jnp.asarray(b))) == pytest.approx(brute_force_dtw(a, b), rel=1e-12)


def test_manipulator_command_is_the_velocity_difference():
    np.testing.assert_allclose(manipulator_command(jnp.array([0.2, 0.0, 0.1]), jnp.array([0.05, 0.1, 0.0])),
                               [0.15, -0.1, 0.1])


def test_bad_input_is_rejected(model):
    t, x = smooth_curve(20)
    with pytest.raises(ValueError, match="NaN or inf"):
        fit_dmp([t], [np.where(np.arange(20)[:, None] == 3, np.nan, x)])
    with pytest.raises(ValueError, match="same D"):
        fit_dmp([t, t], [x, np.zeros((20, 3))])
    with pytest.raises(ValueError, match="at least 2"):
        fit_dmp([t[:1]], [x[:1]])
    with pytest.raises(ValueError, match="K"):
        DMPConfig(num_gaussians=0)
    with pytest.raises(ValueError, match="kp_min"):
        DMPConfig(kp_min=300.0, kp_max=100.0)
    with pytest.raises(ValueError, match="> 0"):
        DMPConfig(kp_min=-1.0)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        reproduce(model, np.zeros(3), RolloutConfig(num_steps=10), decision=np.full(10, 1.5))
    with pytest.raises(ValueError, match="increasing"):
        fit_dmp([t[::-1]], [x])
    with pytest.raises(ValueError, match="dt"):
        RolloutConfig(dt=float("nan"))


def test_contact_flag_and_goal_tolerance_stop_the_reproduction(model):
    steps = 400
    contact = np.zeros(steps, bool)
    contact[150:] = True  # the F/T sensor touches the valve at step 150
    start = np.asarray(model.attractors[0])
    traj = reproduce(model, start, RolloutConfig(num_steps=steps, dt=0.01), contact=jnp.asarray(contact))
    assert not bool(traj.done[149]) and bool(traj.done[150])
    np.testing.assert_array_equal(np.asarray(traj.position[150:]), np.broadcast_to(traj.position[150], (250, 3)))
    long = int(2.0 * float(model.duration) / 0.01)
    goal = reproduce(model, start, RolloutConfig(num_steps=long, dt=0.01, goal_tolerance=0.01))
    first = int(np.argmax(np.asarray(goal.done)))
    assert bool(goal.done[-1]) and 0 < first < long - 1
    assert float(jnp.linalg.norm(goal.position[first] - model.goal)) <= 0.01
    np.testing.assert_array_equal(np.asarray(goal.position[-1]), np.asarray(goal.position[first]))


def test_chunked_fit_equals_vmapped_fit(demos):
    from vjax.dmp import fit_many

    config = DMPConfig(num_gaussians=6)
    base = prepare_demonstrations(*demos, config=config)
    batch = jax.tree.map(lambda x: jnp.stack([x, x + 0.5 * (x.ndim == 3), x]), base)
    chunked = fit_many(batch, config, chunk_size=2)  # 3 skills in chunks of 2: a remainder chunk
    vmapped = jax.vmap(lambda d: fit_from_arrays(d, config))(batch)
    np.testing.assert_allclose(chunked.attractors, vmapped.attractors, atol=1e-9)
    np.testing.assert_allclose(chunked.stiffness, vmapped.stiffness, atol=1e-7)


def test_as_many_gaussians_as_distinct_samples_still_fits():
    """Issue 10: the limit K <= distinct sample times is exact, not conservative: at K = T the fit is
    determined (finite, reproduces the curve), at K = T + 1 it is refused."""
    t, x = smooth_curve(num=40, duration=2.0)
    config = DMPConfig(num_gaussians=40, kp_min=100.0, kp_max=400.0)
    model = fit_dmp([t], [x], config)
    assert np.all(np.isfinite(np.asarray(model.attractors))) and np.all(np.isfinite(np.asarray(model.stiffness)))
    assert float(jnp.max(jnp.abs(model.attractors))) < 3.0  # the data lie in [-2, 0.5]: no runaway attractors
    path = reproduce(model, x[0], RolloutConfig(num_steps=len(t), dt=t[1] - t[0])).position
    length = np.sum(np.linalg.norm(np.diff(x, axis=0), axis=1))
    assert float(time_aligned_rmse(path, jnp.asarray(x))) < 0.05 * length
    with pytest.raises(ValueError, match=r"config\.num_gaussians: expected K <= 40"):
        fit_dmp([t], [x], DMPConfig(num_gaussians=41, kp_min=100.0, kp_max=400.0))
