"""Hybrid force/motion control (chapter §3.6 eq. 2) on a mass pushing a stiff spring wall: the commanded
force is held in steady state, the motion axes track their references (steady error c v / K_P without
feedforward, none with it); the law's algebra; bad inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import force_control as fc

pytestmark = pytest.mark.usefixtures("x64")

MASS, DRAG = 20.0, 200.0           # [kg], linear water drag [N s/m] per axis
WALL_Z, WALL_K = 0.1, 2.0e4        # wall position [m] along the approach axis z, stiffness [N/m]
DT, STEPS = 1e-3, 3000             # semi-implicit Euler, 3 s
START_Z = 0.095                    # 5 mm off the wall
F_DES, V_REF = 10.0, 0.05          # [N] normal force; sway reference speed [m/s]
KP_MOTION, KD_MOTION = 2000.0, 300.0


def simulate(force_gain, feedforward_drag: bool):
    selection = fc.approach_selection(2)
    desired = jnp.zeros(6).at[2].set(F_DES)
    gain = jnp.full(6, force_gain)
    kp, kd = jnp.full(6, KP_MOTION), jnp.full(6, KD_MOTION)

    def step(carry, k):
        x, v = carry
        t = k * DT
        x_ref = jnp.array([0.0, V_REF * t, 0.0])
        v_ref = jnp.array([0.0, V_REF, 0.0])
        contact = WALL_K * jnp.maximum(x[2] - WALL_Z, 0.0)  # force the end-effector exerts on the wall
        measured = jnp.zeros(6).at[2].set(contact)
        pose_error = jnp.concatenate([x_ref - x, jnp.zeros(3)])
        velocity_error = jnp.concatenate([v_ref - v, jnp.zeros(3)])
        feedforward = jnp.concatenate([DRAG * v_ref, jnp.zeros(3)]) * feedforward_drag
        command = fc._law(selection, desired, measured, gain, pose_error, velocity_error, kp, kd, feedforward)[:3]
        force = command - DRAG * v - jnp.array([0.0, 0.0, contact])  # frictionless wall: normal reaction only
        v = v + DT * force / MASS
        x = x + DT * v
        return (x, v), (x, contact)

    start = (jnp.array([0.0, 0.0, START_Z]), jnp.zeros(3))
    _, (xs, contacts) = jax.lax.scan(step, start, jnp.arange(STEPS, dtype=jnp.float64))
    return xs, contacts


@pytest.fixture(scope="module")
def runs():
    sim = jax.jit(simulate, static_argnums=1)
    return {(k, ff): tuple(np.asarray(a) for a in sim(k, ff)) for k in (0.0, 1.0, 3.0) for ff in (False, True)}


@pytest.mark.parametrize("force_gain", [0.0, 1.0, 3.0])
def test_commanded_force_held_on_a_stiff_wall(runs, force_gain):
    xs, contacts = runs[(force_gain, False)]
    assert contacts[:10].max() == 0.0 and contacts.max() > 0  # starts in free space, reaches the wall
    late = contacts[-500:]  # the last 0.5 s
    np.testing.assert_allclose(late, F_DES, rtol=1e-4)
    np.testing.assert_allclose(xs[-1, 2], WALL_Z + F_DES / WALL_K, rtol=1e-6)


def test_higher_force_gain_settles_faster(runs):
    def settle(k):
        err = np.abs(runs[(k, False)][1] - F_DES) / F_DES
        return np.nonzero(err > 0.02)[0].max()
    assert settle(3.0) < settle(1.0) < settle(0.0)


def test_motion_axes_track_their_references(runs):
    t = np.arange(1, STEPS + 1) * DT  # row k of xs is the state after step k, at (k + 1) DT
    xs, _ = runs[(1.0, False)]
    # PD on a ramp under linear drag: the steady lag is c v / K_P (5 mm here); x stays at 0.
    lag = V_REF * t[-500:] - xs[-500:, 1]
    np.testing.assert_allclose(lag, DRAG * V_REF / KP_MOTION, rtol=0, atol=1e-6)
    np.testing.assert_allclose(xs[:, 0], 0.0, atol=1e-15)
    xs_ff, _ = runs[(1.0, True)]
    np.testing.assert_allclose(V_REF * t[-500:] - xs_ff[-500:, 1], 0.0, atol=1e-6)


def test_law_algebra():
    sel = fc.turning_selection()
    desired = jnp.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    measured = jnp.array([1.0, -2.0, 7.0, 0.3, 0.1, -0.2])
    gain = jnp.array([0.5, 0.5, 2.0, 1.0, 1.0, 1.0])
    e, ed = jnp.arange(6.0) * 0.1, jnp.ones(6) * 0.2
    kp, kd = jnp.full(6, 100.0), jnp.full(6, 10.0)
    out = np.asarray(fc.hybrid_force_motion(sel, desired, measured, gain, e, ed, kp, kd))
    force = np.asarray(desired + gain * (desired - measured))
    # the chapter (§3.6): "forces and torques are controlled in the 5-axes while motion is controlled
    # around the z-axis in order to turn the valve": rotation about z is index 5 of (x, y, z, roll, pitch, yaw)
    np.testing.assert_array_equal(np.asarray(sel), [1, 1, 1, 1, 1, 0])
    np.testing.assert_allclose(out[[0, 1, 2, 3, 4]], force[[0, 1, 2, 3, 4]], rtol=1e-14)
    assert out[2] == pytest.approx(10.0 + 2.0 * 3.0)
    assert out[5] == pytest.approx(100.0 * 0.5 + 10.0 * 0.2)  # about z: motion control turns the valve
    np.testing.assert_array_equal(np.asarray(fc.approach_selection(2)), [0, 0, 1, 0, 0, 0])


@pytest.mark.parametrize("change, name", [
    (dict(selection=jnp.full(6, 0.5)), "selection"),
    (dict(selection=jnp.ones(5)), "selection"),
    (dict(desired_wrench=jnp.full(6, jnp.nan)), "desired_wrench"),
    (dict(measured_wrench=jnp.zeros(3)), "measured_wrench"),
    (dict(force_gain=jnp.full(6, -1.0)), "force_gain"),
    (dict(feedforward=jnp.zeros(4)), "feedforward"),
])
def test_bad_inputs_raise_naming_the_argument(change, name):
    args = dict(selection=fc.approach_selection(), desired_wrench=jnp.zeros(6), measured_wrench=jnp.zeros(6),
                force_gain=jnp.ones(6), pose_error=jnp.zeros(6), velocity_error=jnp.zeros(6),
                position_gain=jnp.ones(6), velocity_gain=jnp.ones(6))
    args.update(change)
    with pytest.raises(ValueError, match=name):
        fc.hybrid_force_motion(**args)
    with pytest.raises(ValueError, match="axis"):
        fc.approach_selection(3)
