"""vjax.sim.fused on the panel world: the end-effector's contacts with the valve handles and the panel face, the
valves' friction-loss and limit rows, solved by the fused step's Newton iterations, against the MJX world's own
step (float64).

The reference is :meth:`vjax.sim.env.World.physics_step` with MuJoCo's default line search (50 iterations, so
that MJX's Newton solver converges to its tolerance). The worlds press the end-effector on a locked valve's
handle, off-centre on a free valve's handle (it turns against its friction), on the panel face, and one floats
free; a current, degraded thrusters and different valve frictions."""

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vjax.sim import frames, mjcf
from vjax.sim import fused as fused_module
from vjax.sim.env import World, make_params_batch
from vjax.sim.fused import FusedArmWorld

pytestmark = pytest.mark.usefixtures("x64")

N, STEPS = 6, 20
CURRENT = np.array([0.1, -0.05, 0.0])  # [m/s] NED
LOCKED = np.array([1.0, 0.0, 0.0, 0.0])  # valve 1 blocked
FRICTION = np.array([1.0, 0.3, 2.0, 1.0])  # [N m]
DEPTH = 2e-3  # [m] the sphere's initial penetration
FAST_COMPILE = {"xla_backend_optimization_level": 0}  # 20 steps of 6 worlds: the compile is the test's time


@pytest.fixture(scope="module")
def world():
    return World(config=mjcf.WorldConfig(arm="actuated", panel=True, ls_iterations=50))


@pytest.fixture(scope="module")
def one_world_params(world):
    return dict(current_ned=jnp.asarray(CURRENT), valve_locked=jnp.asarray(LOCKED),
                valve_friction_nm=jnp.asarray(FRICTION))


@pytest.fixture(scope="module")
def fused(world, one_world_params):
    return FusedArmWorld(world, world.default_params(**one_world_params), compiler_options=FAST_COMPILE)


def _vehicle_offsets(world):
    """NED positions [m] of the level vehicle (arm folded) that put the end-effector sphere DEPTH into: handle 1's
    centre (twice), handle 2's bar 4 cm from its centre (twice: a torque about the valve's axis), the panel face
    between the valves; and one 30 cm short of handle 1."""
    m = world.mj_model
    data = mujoco.MjData(m)
    data.qpos[world._arm_qpos] = world.config.folded_arm
    mujoco.mj_kinematics(m, data)
    centre, radius = data.geom("ee").xpos.copy(), mjcf.EE_RADIUS
    out = []
    for name, along, lateral in (("handle1", 0.0, 0.0), ("handle1", 0.0, 0.005), ("handle2", 0.04, 0.0),
                                 ("handle2", -0.04, 0.0), ("panel_face", 0.0, 0.0), ("handle1", 0.0, 0.0)):
        geom = data.geom(name)
        axes = geom.xmat.reshape(3, 3)
        if name == "panel_face":
            normal = axes[:, 2]
            target = geom.xpos + normal * (radius - DEPTH)
        else:
            normal = np.array([-1.0, 0.0, 0.0])  # the handles face the vehicle (MuJoCo -x)
            target = geom.xpos + axes[:, 2] * along + np.array([0.0, 0.0, lateral]) + normal * (
                radius + mjcf.HANDLE_RADIUS - DEPTH)
        out.append(target - centre)
    out[-1] = out[-1] + np.array([-0.3, 0.0, 0.0])
    return np.asarray(frames.vec_mj_to_ned(jnp.asarray(np.asarray(out))))


@pytest.fixture(scope="module")
def worlds(world):
    rng = np.random.default_rng(5)
    eta = np.zeros((N, 6))
    eta[:, :3] = _vehicle_offsets(world)
    nu = np.zeros((N, 6))
    nu[:, 0] = rng.uniform(0.0, 0.05, N)  # surging into the contact
    nu[:, 1:] = rng.normal(0, 0.01, (N, 5))  # (the tip is 1.4 m from the vehicle's origin: level starts)
    arm = np.tile(np.asarray(world.config.folded_arm), (N, 1))
    data = jax.vmap(lambda e, v, a: world.initial_data(eta=e, nu=v, arm_qpos=a))(
        jnp.asarray(eta), jnp.asarray(nu), jnp.asarray(arm))
    command = np.array([-30.0, -30.0, 0.0, 0.0, 0.0]) + rng.uniform(-5, 5, (N, 5))
    action = np.concatenate([command, arm + rng.uniform(-0.05, 0.05, (N, 4))], axis=1)
    health = rng.uniform(0.5, 1.0, (N, 5))
    return (data.qpos, data.qvel, jnp.asarray(command * 0.8), jnp.asarray(action), jnp.asarray(health))


@pytest.fixture(scope="module")
def reference(world, worlds, one_world_params):
    """World.physics_step for STEPS steps: the qpos path, final qvel and thrust, and per step the contact rows'
    total normal-direction force (the efc rows after the friction and limit rows are the contacts')."""
    qpos, qvel, thrust, action, health = worlds
    data = jax.vmap(lambda q, v: world.initial_data().replace(qpos=q, qvel=v))(qpos, qvel)
    params = make_params_batch(world, N, health=health, **{k: jnp.broadcast_to(v, (N,) + v.shape)
                                                            for k, v in one_world_params.items()})
    n_other = int(np.sum(world.mj_model.dof_frictionloss > 0) + np.sum(world.mj_model.jnt_limited))

    def run(d, thrust):
        constants = jax.vmap(world.step_constants)(params)

        def one(d, t, p, a, c):
            d, t = world.physics_step(d, t, p, a, None, c, sensors=False)
            return d, t, jnp.sum(d._impl.efc_force[n_other:])

        def body(carry, _):
            d, t, contact = jax.vmap(one)(carry[0], carry[1], params, action, constants)
            return (d, t), (d.qpos, contact)

        return jax.lax.scan(body, (d, thrust), None, length=STEPS)

    (d, t), (path, contact) = jax.jit(run)(data, thrust)
    return dict(path=np.asarray(path).swapaxes(0, 1), qvel=np.asarray(d.qvel), thrust=np.asarray(t),
                contact=np.asarray(contact).T)


@pytest.fixture(scope="module")
def fused_run(fused, worlds):
    """The XLA form's episode: every MuJoCo step's qpos (one action held, one substep a control step)."""
    qpos, qvel, thrust, action, health = worlds
    actions = jnp.broadcast_to(action[:, None], (N, STEPS, action.shape[1]))
    return fused.episode(qpos, qvel, thrust, actions, health, substeps=1)


def test_reference_presses_handles_and_the_panel_and_turns_only_the_free_valve(reference):
    contact = reference["contact"]
    assert np.all(contact[:5, 0] > 1.0) and np.all(contact[5] == 0.0)  # [N]: pressed worlds, the free one
    valves = reference["path"][:, -1, 11:15]
    assert np.max(np.abs(valves[:2, 0])) < 1e-4  # the locked valve holds (its limit row)
    assert np.all(np.abs(valves[2:4, 1]) > 1e-4)  # pushed off-centre, the free valve turns against its friction
    assert np.sign(valves[2, 1]) != np.sign(valves[3, 1])  # either side of its axis


def test_fused_panel_step_follows_the_mjx_world(fused_run, reference):
    qpos, qvel, thrust, path = (np.asarray(x) for x in fused_run)
    scale = np.maximum(1.0, np.abs(reference["path"]))
    np.testing.assert_array_less(np.abs(path - reference["path"]) / scale, 1e-9)
    np.testing.assert_allclose(qvel, reference["qvel"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(thrust, reference["thrust"], rtol=0, atol=1e-9)


def test_float32_step_stays_as_near_the_float64_reference_as_mjx_float32(fused, worlds, reference):
    """float32, the GPU's dtype: a regression test. Before the solver stopped at MuJoCo's tolerance, float32
    rounding in its gradient kept moving the light arm joints after convergence (1e-2 rad/s after 50 steps of the
    benchmark's pressed worlds, docs/benchmarks.md, twenty-fourth session). Measured on these worlds (2026-12-25):
    MJX's own float32 step ends within 1.9e-5 of this float64 reference in qvel (|qvel| up to 0.6) and 3.6e-7 in
    qpos, the fused float32 step within 1.7e-5 and 4.1e-7, the solver before the stop 2.4e-4 in qvel."""
    qpos, qvel, _ = fused.rollout(*(jnp.asarray(x, jnp.float32) for x in worlds), num_steps=STEPS)
    assert qvel.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(qvel), reference["qvel"], rtol=0, atol=5e-5)
    np.testing.assert_allclose(np.asarray(qpos), reference["path"][:, -1], rtol=0, atol=1.5e-6)


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="about 70-80 s on 2 CPU cores (interpret mode compiles the step a second time); the "
                           "kernel wrapper is CI-tested on the arm world (test_sim_fused.py); with the panel the XLA "
                           "form is the one to use (the kernel's GPU compile did not finish in 8.5 minutes, "
                           "docs/benchmarks.md); VJAX_SLOW_TESTS=1 runs it")
def test_pallas_kernel_equals_the_xla_form(fused, worlds, fused_run):
    qpos, qvel, thrust, action, health = worlds
    actions = jnp.broadcast_to(action[:, None], (N, 2, action.shape[1]))
    kernel = fused.episode(qpos, qvel, thrust, actions, health, substeps=1, backend="pallas", interpret=True)
    np.testing.assert_allclose(np.asarray(kernel[3]), np.asarray(fused_run[3])[:, :2], rtol=0, atol=1e-12)


def test_panel_world_inputs_are_checked(world, fused, worlds):
    qpos, qvel, thrust, action, health = worlds
    with pytest.raises(ValueError, match="15"):
        fused.rollout(qpos[:, :11], qvel, thrust, action, health, num_steps=1)
    with pytest.raises(ValueError, match="14"):
        fused.rollout(qpos, qvel[:, :10], thrust, action, health, num_steps=1)
    with pytest.raises(ValueError, match="solver_iterations"):
        FusedArmWorld(world, solver_iterations=0)
    with pytest.raises(ValueError, match="ls_iterations"):
        FusedArmWorld(world, ls_iterations=0)
    with pytest.raises(ValueError, match="unroll_line_search"):
        FusedArmWorld(world, unroll_line_search=1)
    with pytest.raises(ValueError, match="compiler_options"):
        FusedArmWorld(world, compiler_options=[("xla_backend_optimization_level", 0)])


def test_newton_solve_minimises_the_primal_cost_with_the_line_search_looped_or_unrolled():
    """The solver alone on a 3-dof problem in 3 worlds: an inequality row pushing in each, a friction-loss row
    beyond its quadratic zone in two and within it in one, a second inequality row pushing in one world only.
    Its acceleration is scipy's minimiser of MuJoCo's primal cost, and unrolling the line search changes nothing."""
    from scipy.optimize import minimize

    mass = np.array([[2.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 0.5]])
    qfrc = np.array([[1.0, -2.0, 0.5], [0.2, 0.4, -1.5], [-3.0, 1.0, 2.0]])  # (dof, world)
    jacs = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, -1.0], [0.3, 0.0, 1.0]])
    arefs, ds, frictions = np.array([0.4, -0.1, -5.0]), np.array([50.0, 20.0, 10.0]), (None, 0.7, None)
    lower = [[jnp.asarray(mass[i, j]) for j in range(i + 1)] for i in range(3)]
    rows = [(list(jacs[r]), arefs[r], ds[r], frictions[r]) for r in range(3)]
    forces = [np.asarray(fused_module._newton_solve(lower, fused_module._cholesky(lower), list(jnp.asarray(qfrc)),
                                                    rows, 20, 20, 1e-12, unroll=unroll)) for unroll in (False, True)]
    np.testing.assert_allclose(forces[1], forces[0], rtol=0, atol=1e-12)

    def cost(a, f):
        a0 = np.linalg.solve(mass, f)
        total = 0.5 * (a - a0) @ mass @ (a - a0)
        for jac, aref, d, friction in rows:
            x = jac @ a - aref
            if friction is None:
                total += 0.5 * d * x * x * (x < 0)
            else:  # quadratic within |x| < friction / d, linear beyond
                rf = friction / d
                total += 0.5 * d * x * x if abs(x) < rf else friction * abs(x) - 0.5 * rf * friction
        return total

    for w in range(3):
        qacc = np.linalg.solve(mass, qfrc[:, w] + forces[0][:, w])
        best = minimize(cost, np.linalg.solve(mass, qfrc[:, w]), args=(qfrc[:, w],), method="Nelder-Mead",
                        options=dict(xatol=1e-12, fatol=1e-15, maxiter=20000)).x
        np.testing.assert_allclose(qacc, best, rtol=0, atol=1e-6)
        assert cost(qacc, qfrc[:, w]) <= cost(best, qfrc[:, w]) + 1e-12
