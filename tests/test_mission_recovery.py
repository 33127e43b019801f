"""The mission's learned fault-recovery policy (vjax.mission.recovery) and the traced recovery switch
(vjax.mission.recovery.vehicle_thrust): no mission is compiled here."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv.params import cola2_params
from vjax.mission import execution, layer1
from vjax.mission import mission as M
from vjax.mission import recovery as R

BROKEN = np.array([1.0, 0.0, 1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def configuration():
    return np.asarray(cola2_params().configuration, float)


def _inputs():
    eta = jnp.array([0.3, -0.1, 0.6, 0.0, 0.0, 0.12])
    nu = jnp.array([0.05, -0.02, 0.0, 0.0, 0.0, 0.03])
    target = jnp.array([0.6, 0.0, 0.65, 0.0])
    wrench = jnp.array([12.0, -3.0, 5.0, 1.5])
    valve = jnp.array([1.89, 0.0, 0.725])
    return wrench, eta, nu, target, valve


def _phi(wrench, eta, nu, target, valve, contact, held):
    e_tip, v_tip = R.tip_point_errors(eta, nu, target)
    return R.features(wrench, R.body_errors(eta, target), nu, R.bearing(eta, valve), contact, e_tip, v_tip, held)


def test_reallocation_weights_reproduce_the_health_aware_allocation(configuration):
    """The search's start W0 gives the pseudo-inverse of B diag(h) (thruster 1 dead) on thrusters 0, 4, and the
    heave pair the pseudo-inverse of its (Z, M) columns for M = 0 (independent NumPy least squares)."""
    wrench, eta, nu, target, valve = _inputs()
    phi = _phi(wrench, eta, nu, target, valve, 0.0, 0.0)
    got = np.asarray(R.policy_thrust(R.reallocation_weights(configuration), configuration, wrench, phi))
    b = configuration[[0, 1, 2, 5]] * BROKEN
    want = np.linalg.lstsq(b, np.asarray(wrench), rcond=None)[0]
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    assert got[1] == 0.0


def test_body_errors_and_bearing():
    eta = jnp.array([1.0, 2.0, 0.0, 0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(np.asarray(R.body_errors(eta, jnp.array([1.0, 3.0, 0.0, np.pi / 2 + 0.1]))),
                               [1.0, 0.0, 0.1], atol=1e-6)  # 1 m east is straight ahead when facing east
    np.testing.assert_allclose(float(R.bearing(eta, jnp.array([2.0, 3.0, 0.0]))), -np.pi / 4, atol=1e-6)


def test_traced_recovery_switch_selects_policy_reallocation_or_none(configuration):
    wrench, eta, nu, target, valve = _inputs()
    w = R.learned_weights()
    f = jax.jit(lambda mode, h: R.vehicle_thrust(configuration, wrench, h, mode, eta, nu, target, valve, 0.0))
    h = jnp.asarray(BROKEN)
    np.testing.assert_allclose(np.asarray(f(0.0, h)), np.asarray(execution.allocate(configuration, wrench, h, False)),
                               atol=1e-5)
    np.testing.assert_allclose(np.asarray(f(2.0, h)), np.asarray(execution.allocate(configuration, wrench, h, True)),
                               atol=1e-5)
    phi = _phi(wrench, eta, nu, target, valve, 0.0, 0.0)
    want = np.asarray(R.policy_thrust(w, configuration, wrench, phi))
    np.testing.assert_allclose(np.asarray(f(1.0, h)), want, rtol=1e-5, atol=1e-4)
    assert float(f(1.0, h)[1]) == 0.0
    # the policy was trained for thruster 1: with every thruster healthy the switch re-allocates (= the plain pinv)
    np.testing.assert_allclose(np.asarray(f(1.0, jnp.ones(5))),
                               np.asarray(execution.allocate(configuration, wrench, jnp.ones(5), False)), atol=1e-4)


def _wrench_of(configuration, thrust):
    """(X, Y, N) [N, N m] the thrusters give (the configuration matrix's rows)."""
    return (np.asarray(configuration, float) @ np.asarray(thrust, float))[[0, 1, 5]]


def test_tip_point_control_steers_the_tip_and_pivots_on_it(configuration):
    """tip_point_thrust against an independent NumPy form: free-floating, the (X, Y) the working thrusters give
    is the PD of the tip point's error / velocity in the body frame (P = eta + R(psi) p, its velocity (u - r p_y,
    v + r p_x)); pushing, X is the push; held, the sway force's moment about the tip, -p_x Y, is the yaw PD. Zero
    error and velocity command nothing horizontal; thruster 1 gets nothing; the switch picks it as mode 3."""
    g = R.TipPointGains()
    p = R.grasp_tip_xy()
    assert 1.2 < p[0] < 1.35 and abs(p[1]) < 0.05  # the arm's reach at the grasp pose

    def rot(a):
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    wrench, eta, nu, target, valve = _inputs()
    e_np, nu_np, t_np = np.asarray(eta, float), np.asarray(nu, float), np.asarray(target, float)
    tip_err = rot(e_np[5]).T @ (t_np[:2] + rot(t_np[3]) @ p - e_np[:2] - rot(e_np[5]) @ p)
    v_tip = np.array([nu_np[0] - nu_np[5] * p[1], nu_np[1] + nu_np[5] * p[0]])
    pd = g.kp * tip_err - g.kd * v_tip
    free = np.asarray(R.tip_point_thrust(configuration, wrench, eta, nu, target, 0.0, 0.0))
    assert free[1] == 0.0
    np.testing.assert_allclose(_wrench_of(configuration, free)[:2], pd, rtol=1e-4, atol=1e-3)
    pushing = np.asarray(R.tip_point_thrust(configuration, wrench, eta, nu, target, 1.0, 0.0))
    np.testing.assert_allclose(_wrench_of(configuration, pushing)[:2], [float(wrench[0]), pd[1]], rtol=1e-4, atol=1e-3)
    held = np.asarray(R.tip_point_thrust(configuration, wrench, eta, nu, target, 1.0, 1.0))
    x, y, _ = _wrench_of(configuration, held)
    np.testing.assert_allclose(x, float(wrench[0]), rtol=1e-5)
    np.testing.assert_allclose(-p[0] * y, g.yaw_kp * (t_np[3] - e_np[5]) - g.yaw_kd * nu_np[5], rtol=1e-4, atol=1e-4)
    # the heave pair as the learned policy's: Z delivered, no pitch moment
    np.testing.assert_allclose((configuration @ held)[[2, 4]], [float(wrench[2]), 0.0], atol=1e-4)
    # at the set-point, at rest: nothing horizontal
    at_rest = R.tip_point_thrust(configuration, wrench, target[jnp.array([0, 1, 2, 3, 3, 3])].at[3:5].set(0.0),
                                 jnp.zeros(6), target, 0.0, 0.0)
    np.testing.assert_allclose(np.asarray(at_rest)[[0, 4]], 0.0, atol=1e-4)
    f = jax.jit(lambda h: R.vehicle_thrust(configuration, wrench, h, 3, eta, nu, target, valve, 1.0, held=1.0))
    np.testing.assert_allclose(np.asarray(f(jnp.asarray(BROKEN))), held, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(np.asarray(f(jnp.ones(5))),  # healthy: the re-allocation (= the plain pinv)
                               np.asarray(execution.allocate(configuration, wrench, jnp.ones(5), False)), atol=1e-4)


def test_tip_point_weights_reproduce_tip_point_control(configuration):
    """The learned policy's start (tip_point_weights) is tip-point control written as a linear map of the gated
    features: equal to tip_point_thrust free-floating, pushing and held (inside the policy's saturation)."""
    wrench, eta, nu, target, valve = _inputs()
    w = R.tip_point_weights(configuration)
    for contact, held in ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)):
        got = R.policy_thrust(w, configuration, wrench, _phi(wrench, eta, nu, target, valve, contact, held))
        want = R.tip_point_thrust(configuration, wrench, eta, nu, target, contact, held)
        assert np.all(np.abs(np.asarray(want)[[0, 4]]) < R.U_MAX)
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-4)
    # and the traced switch's learned branch (mode 1) with these weights is the same thrust
    f = R.vehicle_thrust(configuration, wrench, jnp.asarray(BROKEN), 1, eta, nu, target, valve, 1.0, weights=w, held=1.0)
    np.testing.assert_allclose(np.asarray(f), np.asarray(R.tip_point_thrust(configuration, wrench, eta, nu, target,
                                                                            1.0, 1.0)), rtol=1e-5, atol=1e-4)


def test_recovery_validation(tmp_path):
    with pytest.raises(ValueError, match="recovery"):
        M.MissionConfig(recovery=4)
    assert M.MissionConfig(recovery=3).recovery == 3
    with pytest.raises(ValueError, match="path"):
        R.learned_weights(str(tmp_path / "none.npz"))
    configuration = cola2_params().configuration
    wrench, eta, nu, target, valve = _inputs()
    good = dict(configuration=configuration, wrench=wrench, health=jnp.asarray(BROKEN), recovery=1, eta=eta, nu=nu,
                target=target, valve_ned=valve, contact=0.0)
    for name, bad, match in (("health", jnp.array([1.0, 1.5, 1.0, 1.0, 1.0]), "health"),
                             ("health", jnp.ones(4), "health"), ("recovery", 4, "recovery"),
                             ("wrench", jnp.zeros(6), "wrench"), ("eta", jnp.zeros(3), "eta")):
        with pytest.raises(ValueError, match=match):
            R.vehicle_thrust(**dict(good, **{name: bad}))
    with pytest.raises(ValueError, match="wrench: expected finite"):
        R.vehicle_thrust(**dict(good, wrench=jnp.array([1.0, np.nan, 0.0, 0.0])))
    for name, bad in (("kp", -1.0), ("yaw_kd", float("nan"))):
        with pytest.raises(ValueError, match=name):
            R.TipPointGains(**{name: bad})
    for name, bad in (("target", jnp.zeros(3)), ("nu", jnp.zeros(5)), ("configuration", np.zeros((6, 4))),
                      ("eta", jnp.full(6, np.nan))):
        args = dict(configuration=configuration, wrench=wrench, eta=eta, nu=nu, target=target, contact=0.0, held=0.0)
        with pytest.raises(ValueError, match=name):
            R.tip_point_thrust(**dict(args, **{name: bad}))
    phi_args = dict(wrench=wrench, error=jnp.zeros(3), nu=nu, bearing_rad=0.1, contact=0.0, tip_error=jnp.zeros(2),
                    tip_velocity=jnp.zeros(2), held=1.0)
    assert R.features(**phi_args).shape == (R.NUM_FEATURES,)
    for name, bad in (("wrench", jnp.zeros(3)), ("error", jnp.zeros(2)), ("tip_velocity", jnp.zeros(3)),
                      ("contact", jnp.zeros(2)), ("bearing_rad", float("nan"))):
        with pytest.raises(ValueError, match=name):
            R.features(**dict(phi_args, **{name: bad}))
    with pytest.raises(ValueError, match="phi"):
        R.policy_thrust(R.learned_weights(), configuration, wrench, jnp.zeros(R.NUM_FEATURES + 1))
    with pytest.raises(ValueError, match="weights"):
        R.check_weights(np.zeros((2, 3)))
    for name, bad in (("force_gain", -1.0), ("dt", 0.0), ("batch", 0), ("current_max_mps", float("nan")),
                      ("oscillation_hz", (0.25, 0.05)), ("oscillation_hz", (0.1,)), ("valve_ned", (1.0, 0.0))):
        with pytest.raises(ValueError, match=name):
            R.TrainingTask(**{name: bad})
    assert R.TrainingTask(face_m=-0.05).face_m == -0.05  # a signed position


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="~30 s on 2 CPU cores (the episode's compile); VJAX_SLOW_TESTS=1 runs it")
def test_tip_point_start_grips_and_aligns_in_the_onboard_model():
    """On two on-board episodes (seed 7; one substep per control step, for a cheap compile) the health-aware
    re-allocation turns the vehicle ~1 rad off the valve axis (the surge-yaw coupling of thruster 0) and never
    grips (the outcome term w_fail is paid); tip-point control, the searches' start, written as the linear policy
    (tip_point_weights), ends both held and aligned within the turn gate's tolerance, with no failure."""
    skill, _, _ = layer1.recorded_skill()
    task = R.TrainingTask(batch=2, horizon_s=32.0, substeps=1)
    params = cola2_params()
    cond = R.sample_training_conditions(jax.random.PRNGKey(7), task)
    w = jnp.asarray(R.tip_point_weights(params.configuration), jnp.float32)
    run = jax.jit(jax.vmap(lambda s, c, o, p: R.episode_cost(w, skill, task, params, s, c, o, p, record=True),
                           in_axes=(0, 0, 0, None)))
    for use_policy in (False, True):
        cost, trace = run(*cond, use_policy)
        yaw, grip, failed = (np.asarray(trace[k])[:, -1] for k in ("eta", "grip", "failed"))
        yaw = yaw[:, 5]
        if use_policy:
            assert (grip == 1).all() and (np.abs(yaw) < task.yaw_tolerance_rad).all() and not failed.any(), (yaw, grip)
            assert (np.asarray(cost) < task.w_fail).all(), cost
        else:
            assert (grip == 0).all() and (np.abs(yaw) > 0.52).all(), (yaw, grip)
            assert (np.asarray(cost) > task.w_fail).all(), cost


def test_structured_weights_start_at_tip_point_and_add_heading_forces(configuration):
    """theta = 0 is tip-point control; a log-scale multiplies its column; a heading term adds 100 N/rad x theta
    of surge / sway force per radian of heading error (through the working thrusters' pseudo-inverse); traced
    under jit as called directly."""
    w0 = np.asarray(R.structured_weights(jnp.zeros(R.NUM_THETA), configuration))
    np.testing.assert_allclose(w0, R.tip_point_weights(configuration), rtol=1e-6, atol=1e-7)
    k = R.TIP_COLUMNS.index("(1-c) pex")
    theta = np.zeros(R.NUM_THETA, np.float32)
    theta[k] = np.log(2.0)
    theta[len(R.TIP_COLUMNS) + 2] = 0.3  # Y from the heading error (the second pair's first column)
    w = np.asarray(R.structured_weights(jnp.asarray(theta), configuration))
    col = R.FEATURES.index("(1-c) pex")
    np.testing.assert_allclose(w[:, col], 2.0 * w0[:, col], rtol=1e-6)
    phi = np.zeros(R.NUM_FEATURES)
    phi[R.FEATURES.index("epsi")] = 0.1
    forces = _wrench_of(configuration, _on_working(R.U_MAX * (w @ phi)))  # only the heading error is nonzero
    np.testing.assert_allclose(forces[:2], [0.0, 100.0 * 0.3 * 0.1], atol=1e-4)
    jitted = jax.jit(lambda th: R.structured_weights(th, configuration))(jnp.asarray(theta))
    np.testing.assert_allclose(np.asarray(jitted), w, rtol=1e-6)
    with pytest.raises(ValueError, match="theta"):
        R.structured_weights(jnp.zeros(R.NUM_THETA + 1), configuration)
    with pytest.raises(ValueError, match="theta"):
        R.structured_weights(jnp.full(R.NUM_THETA, np.nan), configuration)
    for bad in (np.zeros((6, 4)), np.full((6, 5), np.nan)):
        with pytest.raises(ValueError, match="configuration"):
            R.structured_weights(jnp.zeros(R.NUM_THETA), bad)
        with pytest.raises(ValueError, match="configuration"):
            R.tip_point_weights(bad)
    wrench, eta, nu, target, valve = _inputs()
    for name, bad in (("eta", jnp.zeros(5)), ("nu", jnp.full(6, np.inf)), ("target", jnp.zeros(3))):
        args = dict(eta=eta, nu=nu, target=target)
        with pytest.raises(ValueError, match=name):
            R.tip_point_errors(**dict(args, **{name: bad}))


def _on_working(u):
    """``(5,)`` thrust with ``u (2,)`` on the working horizontal thrusters."""
    out = np.zeros(5)
    out[list(R.WORKING)] = u
    return out


def test_policy_file_round_trip_and_stale_features(tmp_path, configuration):
    w = R.tip_point_weights(configuration)
    path = str(tmp_path / "policy.npz")
    R.save_policy(path, w, theta=np.zeros(R.NUM_THETA), seed=3)
    np.testing.assert_allclose(R.learned_weights(path), w.astype(np.float32))
    stale = str(tmp_path / "stale.npz")
    np.savez(stale, weights=np.zeros((2, 14)), features=np.array(["a"] * 14))
    with pytest.raises(ValueError, match="features"):
        R.learned_weights(stale)
    with pytest.raises(ValueError, match="weights"):
        R.save_policy(str(tmp_path / "bad.npz"), np.full((2, R.NUM_FEATURES), np.nan))


def test_training_task_draws_the_missions_disturbances():
    """The on-board training episodes use the mission's own randomisation and push (one source of truth: the
    defaults of MissionConfig), so a change there cannot leave the policy trained on other conditions."""
    task, config = R.TrainingTask(), M.MissionConfig()
    shared = ("start_std_m", "start_yaw_std", "current_max_mps", "oscillation_max_m", "oscillation_hz",
              "desired_force_n", "force_gain", "push_damping_nspm", "capture_radius_m", "dt")
    assert {f: getattr(task, f) for f in shared} == {f: getattr(config, f) for f in shared}
