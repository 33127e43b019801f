"""ECA 5E Micro kinematics and the eq. 11 pseudo-inverse controller (Carrera et al. 2014): FK against
the closed form and MuJoCo's model, the Jacobian against central differences, reproduction of a
reachable end-effector velocity, joint limits respected, bad inputs."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vjax import arm
from vjax.sim import mjcf
from vjax.sim.frames import FLIP

pytestmark = pytest.mark.usefixtures("x64")

Q_TEST = np.array([[0.3, 0.6, -0.4, 0.2], [1.0, 1.2, 0.3, -1.0], [-0.2, 0.1, -1.0, 2.5]])
DT = 0.01


def test_fk_at_zero_is_the_dh_closed_form():
    for tool in (0.0, mjcf.GRIPPER_LENGTH):
        p, r = arm.forward_kinematics(np.zeros(4), tool=tool)
        a, d = mjcf.DH_A, mjcf.DH_D
        expected = np.asarray(mjcf.ARM_MOUNT_FRD) + np.array([a[0] + a[1] + a[2], 0.0, d[3] + tool])
        np.testing.assert_allclose(np.asarray(p), expected, atol=1e-14)
        np.testing.assert_allclose(np.asarray(r), np.eye(3), atol=1e-14)


@pytest.fixture(scope="module")
def mj():
    model = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(config=mjcf.WorldConfig(arm="actuated", panel=False)))
    return model, mujoco.MjData(model)


def test_fk_matches_the_mujoco_model(mj):
    model, data = mj
    adr = [model.jnt_qposadr[model.joint(n).id] for n in mjcf.JOINT_NAMES]
    for q in Q_TEST:
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0  # vehicle at the origin, identity attitude: world = body (FLU)
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        for site, tool in (("ee_tip", mjcf.GRIPPER_LENGTH), ("ft", 0.0)):
            p, r = arm.forward_kinematics(q, tool=tool)
            sid = model.site(site).id
            np.testing.assert_allclose(np.asarray(p), FLIP @ data.site_xpos[sid], atol=1e-10)
            np.testing.assert_allclose(np.asarray(r), FLIP @ data.site_xmat[sid].reshape(3, 3), atol=1e-10)


def test_jacobian_matches_central_differences():
    h = 1e-6
    for q in Q_TEST:
        jac = np.asarray(arm.position_jacobian(q))
        def fk(x):
            return np.asarray(arm.forward_kinematics(x)[0])
        fd = np.stack([(fk(q + h * e) - fk(q - h * e)) / (2 * h) for e in np.eye(4)], axis=1)
        np.testing.assert_allclose(jac, fd, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(jac[:, 3], 0.0, atol=1e-14)  # the tool lies on the roll axis


def test_pinv_reproduces_a_reachable_velocity():
    q = Q_TEST[0]
    v_ee, v_vehicle = np.array([0.05, -0.02, 0.03]), np.array([0.01, 0.02, -0.01])
    yaw = 0.4
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    omega = np.array([0.0, 0.0, 0.05])
    qd = np.asarray(arm.joint_velocity(q, v_ee, v_vehicle, dt=DT, roll_rate=0.3, rotation=rot,
                                       vehicle_angular_velocity=omega))
    p = np.asarray(arm.forward_kinematics(q)[0])
    target = rot.T @ (v_ee - v_vehicle) - np.cross(omega, p)
    np.testing.assert_allclose(np.asarray(arm.position_jacobian(q)) @ qd, target, atol=1e-12)
    assert qd[3] == pytest.approx(0.3)
    # Integrated over a short time, the tool moves by the commanded relative displacement.
    q1 = q + 1e-4 * qd
    moved = np.asarray(arm.forward_kinematics(q1)[0]) - p
    np.testing.assert_allclose(moved, 1e-4 * target, rtol=1e-3)


def test_blocked_joint_is_nulled_and_the_others_solve_least_squares():
    hi = arm.UPPER[0]
    q = np.array([hi, 0.6, -0.4, 0.0])  # slew at its upper limit
    jac = np.asarray(arm.position_jacobian(q))
    dx = jac[:, 0] * 0.5 + jac[:, 1] * 0.1  # needs a positive slew rate
    qd = np.asarray(arm.joint_velocity(q, dx, np.zeros(3), dt=DT))
    assert qd[0] == 0.0
    lstsq = np.linalg.lstsq(jac[:, 1:3], dx, rcond=None)[0]
    np.testing.assert_allclose(qd[1:3], lstsq, atol=1e-12)
    # Moving away from the limit is free: the unconstrained solution.
    qd_back = np.asarray(arm.joint_velocity(q, -dx, np.zeros(3), dt=DT))
    np.testing.assert_allclose(jac @ qd_back, -dx, atol=1e-12)


def test_limits_hold_over_a_long_push():
    q = np.array([0.3, 0.6, -0.4, 0.0])
    push = np.array([0.0, 0.3, -0.3])  # far beyond reach: the joints run into their limits
    trace = []
    for _ in range(150):
        q = q + DT * np.asarray(arm.joint_velocity(q, push, np.zeros(3), dt=DT))
        trace.append(q.copy())
    trace = np.array(trace)
    assert np.all(trace[:, :3] >= arm.LOWER[:3] - 1e-12) and np.all(trace[:, :3] <= arm.UPPER[:3] + 1e-12)
    at_limit = np.isclose(trace[-1, :3], arm.LOWER[:3]) | np.isclose(trace[-1, :3], arm.UPPER[:3])
    assert at_limit.any()  # the push did reach a limit (the test exercises the clamp)


def test_within_limits():
    np.testing.assert_array_equal(np.asarray(arm.within_limits(np.array([[0.0, 0.0, 0.0, 9.0], [1.6, 0.0, 0.0, 0.0],
                                                                        [0.0, 0.0, -1.3, 0.0]]))), [True, False, False])


def test_vmap_equals_plain_calls():
    batch = jax.vmap(lambda q: arm.forward_kinematics(q)[0])(jnp.asarray(Q_TEST))
    for i, q in enumerate(Q_TEST):
        np.testing.assert_allclose(np.asarray(batch[i]), np.asarray(arm.forward_kinematics(q)[0]), atol=1e-14)
    qd = jax.vmap(lambda q: arm._solve(q, jnp.array([0.01, 0.0, 0.02]), 0.0, DT, mjcf.GRIPPER_LENGTH,
                                       jnp.asarray(arm.LOWER), jnp.asarray(arm.UPPER)))(jnp.asarray(Q_TEST))
    for i, q in enumerate(Q_TEST):
        np.testing.assert_allclose(np.asarray(qd[i]), np.asarray(arm.joint_velocity(q, np.array([0.01, 0.0, 0.02]),
                                                                                    np.zeros(3), dt=DT)), atol=1e-12)


@pytest.mark.parametrize("kwargs, name", [
    (dict(q=np.zeros(3)), "q"),
    (dict(q=np.array([0.0, np.nan, 0.0, 0.0])), "q"),
    (dict(end_effector_velocity=np.array([np.nan, 0.0, 0.0])), "end_effector_velocity"),
    (dict(vehicle_velocity=np.zeros(2)), "vehicle_velocity"),
    (dict(dt=0.0), "dt"),
    (dict(rotation=np.eye(2)), "rotation"),
    (dict(roll_rate=np.zeros(2)), "roll_rate"),
    (dict(lower=np.array([np.nan, 0.0, 0.0, 0.0])), "lower"),
])
def test_bad_inputs_raise_naming_the_argument(kwargs, name):
    args = dict(q=np.zeros(4), end_effector_velocity=np.zeros(3), vehicle_velocity=np.zeros(3), dt=DT)
    args.update(kwargs)
    q, ee, veh = args.pop("q"), args.pop("end_effector_velocity"), args.pop("vehicle_velocity")
    with pytest.raises(ValueError, match=name):
        arm.joint_velocity(q, ee, veh, **args)


def test_all_products_at_full_precision():
    from test_numerics import assert_all_products_full_precision
    assert_all_products_full_precision(lambda q: arm._solve(q, jnp.array([0.01, 0.0, 0.02]), 0.0, DT,
                                                            mjcf.GRIPPER_LENGTH, jnp.asarray(arm.LOWER),
                                                            jnp.asarray(arm.UPPER)), jnp.asarray(Q_TEST[0]))
