"""The MJX I-AUV world (vjax.sim) is right: exact added-mass statics, agreement with vjax.auv, analytic
restoring and rise speed, the force-torque sensor against MuJoCo C, valve friction, jit/vmap/grad,
and bad inputs. CPU, float64. MJX compiles slowly on 2 cores, so every world is built once per module
and each compiled function is reused (one vmapped 20 s rollout serves the agreement and restoring tests).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vjax.auv import fossen, integrators
from vjax.auv.params import GRAVITY, cola2_params, geometric_added_mass_params, rigid_body_mass_matrix
from vjax.sim import frames, hydro, mjcf
from vjax.sim.env import World, make_params_batch

pytestmark = pytest.mark.usefixtures("x64")
F64 = jnp.float64
DT_AGREEMENT = 5e-4  # [s] both semi-implicit Euler schemes are converged to < 1e-3 m / rad over 20 s here
T_AGREEMENT = 20.0  # [s]
HOLD = 2.0  # [s] each random command is held this long
CURRENT = jnp.array([0.2, -0.1, 0.05])  # [m/s] NED
HEALTH = jnp.array([1.0, 0.7, 1.0, 1.0, 0.5])
COG_OFFSET = jnp.array([0.02, -0.01, 0.05])  # [m] a CG away from CO (exercises M_RB's coupling)


def stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def start(world, params, eta=None, nu=None):
    state = world.reset(jax.random.PRNGKey(0), params)
    return state.replace(data=world.initial_data(eta=eta, nu=nu))


def rotation_angle(r_a, r_b):
    """Geodesic angle [rad] between rotation matrices ``(..., 3, 3)``."""
    rel = jnp.einsum("...ji,...jk->...ik", r_a, r_b)
    return jnp.arccos(jnp.clip((jnp.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0))


# ---------------------------------------------------------------------------------------------------
# The generated MJCF (MuJoCo C only, no MJX compile)
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("arm", mjcf.ARM_MODES)
def test_mjcf_composite_body_is_the_vehicle_and_thruster_sites_give_b(arm):
    params = cola2_params(F64, cog_m=COG_OFFSET)
    config = mjcf.WorldConfig(arm=arm)
    model = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(params, config))
    data = mujoco.MjData(model)
    if arm == "actuated":
        for name, angle in zip(mjcf.JOINT_NAMES, config.folded_arm):
            data.qpos[model.jnt_qposadr[model.joint(name).id]] = angle
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    # At identity pose qvel = [v; omega] in FLU, so M[:6, :6] = F M_RB F (M_RB about CO, FRD).
    expected = frames.FLIP6 @ np.asarray(rigid_body_mass_matrix(params)) @ frames.FLIP6
    np.testing.assert_allclose(full[:6, :6], expected, atol=1e-9)
    assert model.opt.density == 0 and model.opt.viscosity == 0  # MuJoCo's fluid model is off
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)  # only explicit pairs
    assert model.npair == (5 if arm != "none" else 0)
    # Thruster sites: sum_i [f_i; p_i x f_i] per unit thrust is the configuration matrix B.
    b = np.zeros((6, 5))
    for i in range(5):
        site = model.site(f"thruster{i + 1}")
        p = frames.FLIP @ data.site_xpos[site.id]
        f = frames.FLIP @ data.site_xmat[site.id].reshape(3, 3)[:, 2]
        b[:, i] = np.concatenate([f, np.cross(p, f)])
    np.testing.assert_allclose(b, np.asarray(params.configuration), atol=1e-9)


def test_solver_caps_reach_mujoco_and_mjx_models():
    default = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(config=mjcf.WorldConfig(arm="none", panel=False)))
    capped = World(config=mjcf.WorldConfig(arm="none", panel=False, solver_iterations=4, ls_iterations=3))
    mujoco_own = mujoco.MjModel.from_xml_string("<mujoco/>").opt
    assert (default.opt.iterations, default.opt.ls_iterations) == (mujoco_own.iterations, 8)  # line search capped
    assert mujoco_own.ls_iterations == 50  # the MuJoCo C references below set it back to this
    assert (capped.mj_model.opt.iterations, capped.mj_model.opt.ls_iterations) == (4, 3)
    assert (capped.model.opt.iterations, capped.model.opt.ls_iterations) == (4, 3)


def _folded_data(model, folded_arm):
    """MuJoCo C data of ``model`` at the origin with the arm's joints at ``folded_arm``."""
    data = mujoco.MjData(model)
    for name, angle in zip(mjcf.JOINT_NAMES, folded_arm):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = angle
    return data


def _press_offset(model, folded_arm):
    """MuJoCo world position [m] of the vehicle (level, the arm at ``folded_arm``) at which the end-effector sphere
    presses 1 mm into handle 1's bar."""
    data = _folded_data(model, folded_arm)
    mujoco.mj_kinematics(model, data)
    tip, handle = data.site("ee_tip").xpos.copy(), data.geom("handle1").xpos.copy()
    gap = mjcf.EE_RADIUS + mjcf.HANDLE_RADIUS - 1e-3
    return np.array([handle[0] - gap - tip[0], handle[1] - tip[1], handle[2] - tip[2]])


def test_cg_solver_reaches_both_models_and_solves_the_same_contact_problem():
    """WorldConfig.solver="CG" builds a model whose MuJoCo C and MJX options say CG, and at a pressed contact
    (the end-effector 1 mm into handle 1, the arm at its folded stops) MuJoCo C's CG and Newton solvers give
    the same accelerations and constraint forces (one convex problem, both converged)."""
    cg = World(config=mjcf.WorldConfig(arm="actuated", panel=True, solver="CG"))
    assert cg.mj_model.opt.solver == mujoco.mjtSolver.mjSOL_CG
    assert int(cg.model.opt.solver) == int(mujoco.mjtSolver.mjSOL_CG)
    newton = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(config=mjcf.WorldConfig(arm="actuated", panel=True)))
    assert newton.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    results = []
    for model in (cg.mj_model, newton):
        model.opt.ls_iterations, model.opt.tolerance = 50, 1e-12
        data = _folded_data(model, cg.config.folded_arm)
        data.qpos[:3] += _press_offset(model, cg.config.folded_arm)
        data.qfrc_applied[0] = 30.0  # thrust pushing the vehicle into the handle
        mujoco.mj_forward(model, data)
        assert data.ncon == 1 and data.nefc > 1
        results.append((data.qacc.copy(), data.efc_force.copy()))
    (qacc_cg, force_cg), (qacc_newton, force_newton) = results
    np.testing.assert_allclose(qacc_cg, qacc_newton, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(force_cg, force_newton, rtol=1e-5, atol=1e-6)
    assert np.abs(force_newton).max() > 1.0  # a real push


def test_frames_round_trip_and_velocity_jacobian():
    rng = np.random.default_rng(1)
    for _ in range(5):
        eta = jnp.asarray(np.concatenate([rng.normal(size=3), rng.uniform(-1.2, 1.2, 3)]))
        qpos = frames.eta_to_qpos(eta)
        np.testing.assert_allclose(frames.qpos_to_eta(qpos), eta, atol=1e-12)
        # R_mj = P R_ned P and the quaternion represent the same rotation.
        r_ned = fossen.rotation_matrix(eta[3], eta[4], eta[5])
        np.testing.assert_allclose(frames.qpos_rotation_ned(qpos), r_ned, atol=1e-12)
        nu = jnp.asarray(rng.normal(size=6))
        qvel = frames.nu_to_qvel(qpos, nu)
        np.testing.assert_allclose(frames.qvel_to_nu(qpos, qvel), nu, atol=1e-12)
        # qvel[:3] is the world-frame velocity: P (R_ned v_body) in z-up axes.
        np.testing.assert_allclose(qvel[:3], frames.FLIP @ (r_ned @ nu[:3]), atol=1e-12)


def test_pose_to_quaternion_at_every_angle_including_yaw_pi():
    """eta_to_qpos gives a unit quaternion of R_b^n at every attitude: yaw = +-pi (the vehicle facing
    south, where a trace-based matrix-to-quaternion formula returns the identity), roll = pi, and random
    angles over the whole circle."""
    rng = np.random.default_rng(2)
    angles = [(0.0, 0.0, np.pi), (0.1, -0.2, -np.pi), (np.pi, 0.0, 0.0), (0.0, 0.0, np.pi - 1e-9)]
    angles += [tuple(a) for a in rng.uniform(-np.pi, np.pi, (20, 3))]
    for phi, theta, psi in angles:
        qpos = frames.eta_to_qpos(jnp.array([1.0, -2.0, 3.0, phi, theta, psi]))
        assert abs(float(jnp.linalg.norm(qpos[3:])) - 1.0) < 1e-12
        np.testing.assert_allclose(frames.qpos_rotation_ned(qpos), fossen.rotation_matrix(phi, theta, psi),
                                   atol=1e-12)


# ---------------------------------------------------------------------------------------------------
# A small world: the vehicle alone, with a CG offset (statics, jit/vmap/grad, bad inputs)
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def alone(x64):
    return World(cola2_params(F64, cog_m=COG_OFFSET), mjcf.WorldConfig(arm="none", panel=False, timestep=0.01))


@pytest.fixture(scope="module")
def alone_sparse(x64):
    return World(cola2_params(F64, cog_m=COG_OFFSET),
                 mjcf.WorldConfig(arm="none", panel=False, timestep=0.01, jacobian="sparse"))


def _static_accelerations(world):
    """nu' of a vehicle at rest, tilted, neutrally buoyant with CB = CG, under a body wrench, for both sets."""
    tau = jnp.array([10.0, -20.0, 30.0, 5.0, -7.0, 9.0])
    eta = jnp.array([1.0, 2.0, 3.0, 0.3, -0.2, 0.7])
    vehicle = world.vehicle
    forward = jax.jit(lambda d, p, q: hydro.forward(world.model, d, world.layout,
                                                     hydro.vehicle_params(world.vehicle, p), p, jnp.zeros(5), q))
    out = []
    for make in (cola2_params, geometric_added_mass_params):
        added = make(F64).added_mass
        p = world.default_params(added_mass=added, buoyancy_n=vehicle.mass_kg * GRAVITY, cob_m=vehicle.cog_m)
        d = world.initial_data(eta=eta)
        qfrc = jnp.zeros(world.mj_model.nv).at[:6].set(frames.velocity_jacobian(d.qpos[3:7]).T @ tau)
        d = forward(d, p, qfrc)
        nu_dot = frames.velocity_jacobian(d.qpos[3:7]) @ d.qacc[:6]
        expected = jnp.linalg.solve(rigid_body_mass_matrix(vehicle) + added, tau)
        out.append((nu_dot, expected))
    return out


def test_vehicle_at_rest_accelerates_at_mass_inverse_times_wrench(alone):
    """Fails loudly if MJX's private mass matrix (d._impl.M, 3.17.0) moves or stops being what
    factor_m/solve read: without the added mass the acceleration would be M_RB^-1 tau."""
    for nu_dot, expected in _static_accelerations(alone):
        np.testing.assert_allclose(nu_dot, expected, rtol=1e-10, atol=1e-12)
        rigid_only = jnp.linalg.solve(rigid_body_mass_matrix(alone.vehicle), jnp.array([10.0, -20, 30, 5, -7, 9]))
        assert float(jnp.max(jnp.abs(rigid_only - expected))) > 1e-2  # the added mass matters here


def test_sparse_mass_matrix_gives_the_same_statics(alone_sparse):
    assert alone_sparse.layout.sparse and alone_sparse.layout.mass_adr.size == 21  # lower triangle of 6 x 6
    for nu_dot, expected in _static_accelerations(alone_sparse):
        np.testing.assert_allclose(nu_dot, expected, rtol=1e-10, atol=1e-12)


def test_vmap_and_jit_agree_with_single_calls(alone):
    params = make_params_batch(alone, 2, health=jnp.array([[1.0, 1, 1, 1, 1], [0.3, 1, 0.5, 1, 0.0]]),
                               current_ned=jnp.array([[0.0, 0, 0], [0.3, -0.2, 0.1]]))
    states = stack([start(alone, jax.tree.map(lambda x: x[i], params), nu=jnp.array([0.2, 0, 0, 0, 0, 0.1]))
                    for i in range(2)])
    actions = jnp.array([[[-40.0, 20, -30, 10, 50]] * 3, [[60.0, -50, 20, 30, -40]] * 3]).at[:, 1].multiply(-0.5)
    batched_final, batched = jax.jit(jax.vmap(alone.rollout))(states, actions)
    for i in range(2):
        final, single = alone.rollout(jax.tree.map(lambda x: x[i], states), actions[i])
        np.testing.assert_allclose(batched["qpos"][i], single["qpos"], atol=1e-12)
        np.testing.assert_allclose(batched["observation"][i], single["observation"], atol=1e-12)
        np.testing.assert_allclose(batched_final.info["thrust_n"][i], final.info["thrust_n"], atol=1e-12)
        assert int(final.info["steps"]) == 3 and not bool(final.done)
    # The two worlds differ (their parameters are vmapped leaves, not shared constants).
    assert float(jnp.max(jnp.abs(batched["qpos"][0] - batched["qpos"][1]))) > 1e-5


def test_grad_of_rollout_wrt_added_mass_matches_finite_differences(alone):
    base = alone.default_params(current_ned=jnp.array([0.1, 0.2, 0.0]))
    state = start(alone, base)
    actions = jnp.tile(jnp.array([-30.0, -10.0, 20.0, -20.0, 60.0]), (20, 1))

    def final_sway(m_a):
        p = base.replace(added_mass=base.added_mass.at[1, 1].set(m_a))
        final, _ = alone.rollout(state.replace(params=p), actions)
        return final.data.qpos[1] + 0.3 * final.data.qpos[5]  # sway position and a quaternion entry

    value_and_grad = jax.jit(jax.value_and_grad(final_sway))
    m_a, h = 90.0, 1e-2
    _, grad = value_and_grad(m_a)
    fd = (value_and_grad(m_a + h)[0] - value_and_grad(m_a - h)[0]) / (2 * h)
    assert abs(float(grad)) > 1e-6
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


ORDER_T = 4.0  # [s]
ORDER_HOLD = 1.0  # [s]
ORDER_DTS = (8e-3, 4e-3, 2e-3)  # [s]
ORDER_NU0 = jnp.array([0.3, -0.1, 0.1, 0.05, -0.05, 0.1])


@pytest.fixture(scope="module")
def convergence(alone):
    """Final poses after ORDER_T of 3 random command sequences (held ORDER_HOLD), with current and reduced
    health, at each dt of ORDER_DTS: MJX (World.physics_step with the MuJoCo time step a traced leaf of the
    model, so one compile serves every dt), vjax.auv semi-implicit Euler at the same dt, and vjax.auv RK4 at
    dt = 5e-4 (converged: its error is O(dt^4))."""
    params = alone.default_params(current_ned=CURRENT, health=HEALTH)
    commands = jnp.asarray(np.random.default_rng(5).uniform(-60.0, 60.0, (3, int(ORDER_T / ORDER_HOLD), 5)))
    vehicle = hydro.vehicle_params(alone.vehicle, params)

    def mjx_final(dt, n, hold, command):
        model = alone.model.replace(opt=alone.model.opt.replace(timestep=dt))
        constants = hydro.step_constants(model, alone.layout, alone.vehicle, params, dt)
        body = lambda i, c: alone.physics_step(c[0], c[1], params, command[i // hold], None, constants)  # noqa: E731
        return jax.lax.fori_loop(0, n, body, (alone.initial_data(nu=ORDER_NU0), jnp.zeros(5)))[0].qpos

    def auv_final(dt, n, hold, command, step):
        body = lambda i, s: step(vehicle, s, command[i // hold], HEALTH, dt, CURRENT)  # noqa: E731
        return jax.lax.fori_loop(0, n, body, integrators.initial_state(nu=ORDER_NU0, dtype=F64)).eta

    mjx_run = jax.jit(jax.vmap(mjx_final, in_axes=(None, None, None, 0)))
    auv_run = jax.jit(jax.vmap(auv_final, in_axes=(None, None, None, 0, None)), static_argnums=4)
    counts = lambda dt: (int(round(ORDER_T / dt)), int(round(ORDER_HOLD / dt)))  # noqa: E731
    rk4 = auv_run(5e-4, *counts(5e-4), commands, integrators.rk4_step)
    runs = [(mjx_run(dt, *counts(dt), commands), auv_run(dt, *counts(dt), commands, integrators.semi_implicit_euler_step))
            for dt in ORDER_DTS]
    # The traced time step is the World's own: at the compiled dt it gives World.rollout's result exactly.
    state = start(alone, params, nu=ORDER_NU0)
    _, trajectory = alone.rollout(state, jnp.tile(commands[0, 0], (3, 1)))
    same = mjx_run(alone.config.timestep, 3, 3, commands[:1])[0]
    return runs, rk4, float(jnp.max(jnp.abs(same - trajectory["qpos"][-1])))


def _pose_errors(qpos, eta):
    """(largest position [m], largest attitude [rad]) differences of MuJoCo poses and vjax.auv poses."""
    position = jnp.max(jnp.linalg.norm(frames.vec_mj_to_ned(qpos[..., :3]) - eta[..., :3], axis=-1))
    rotation = jax.vmap(frames.qpos_rotation_ned)(qpos)
    reference = jax.vmap(lambda e: fossen.rotation_matrix(e[3], e[4], e[5]))(eta)
    return float(position), float(jnp.max(rotation_angle(rotation, reference)))


def test_difference_to_vjax_auv_shrinks_at_first_order_and_agrees_with_rk4(convergence):
    """Both schemes are first order, so their difference halves with dt (measured order from 3 dts); the
    MJX world's own error (against converged RK4) is first order too and small at the smallest dt."""
    runs, rk4, same = convergence
    assert same == 0.0
    euler = np.array([_pose_errors(q, e) for q, e in runs])  # (dt, [position, angle])
    against_rk4 = np.array([_pose_errors(q, rk4) for q, _ in runs])
    for errors in (euler, against_rk4):
        order = np.log2(errors[:-1] / errors[1:])  # (dt pairs, [position, angle])
        assert np.all((0.7 < order) & (order < 1.4)), order
    assert np.all(against_rk4[-1] < 1e-3), against_rk4[-1]  # the 1e-3 m / 1e-3 rad at dt = 2e-3 s
    assert float(jnp.max(jnp.linalg.norm(rk4[:, :3], axis=-1))) > 0.5  # the vehicles travel


def _dot_precisions(jaxpr) -> list:
    found = []
    for equation in jaxpr.eqns:
        if equation.primitive.name == "dot_general":
            found.append(equation.params["precision"])
        for value in equation.params.values():
            for inner in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(inner, "jaxpr", inner)
                if hasattr(inner, "eqns"):
                    found.extend(_dot_precisions(inner))
    return found


def test_every_matrix_product_of_a_step_is_at_full_precision(alone):
    """MJX's own products included (traced under jax.default_matmul_precision): TF32 on a GPU otherwise."""
    state = start(alone, alone.default_params())
    precisions = _dot_precisions(jax.make_jaxpr(alone._step)(state, jnp.zeros(5)).jaxpr)
    assert len(precisions) > 10
    low = [p for p in precisions if p is None or any(q != jax.lax.Precision.HIGHEST for q in p)]
    assert not low, f"{len(low)} of {len(precisions)} products below full precision"


def test_bad_inputs_raise_value_errors(alone):
    with pytest.raises(ValueError, match="unknown parameter"):
        alone.default_params(added_mas=jnp.zeros((6, 6)))
    with pytest.raises(ValueError, match="health"):
        alone.default_params(health=jnp.array([1.0, 1.0, 1.2, 1.0, 1.0]))
    with pytest.raises(ValueError, match="health"):
        alone.default_params(health=jnp.ones(4))
    with pytest.raises(ValueError, match="added_mass.*semi-definite"):
        alone.default_params(added_mass=-jnp.eye(6))
    with pytest.raises(ValueError, match="added_mass.*symmetric"):
        alone.default_params(added_mass=jnp.zeros((6, 6)).at[0, 1].set(5.0))
    with pytest.raises(ValueError, match="linear_damping"):
        alone.default_params(linear_damping=-jnp.ones(6))
    with pytest.raises(ValueError, match="current_ned"):
        alone.default_params(current_ned=jnp.array([0.0, jnp.nan, 0.0]))
    with pytest.raises(ValueError, match="mass"):
        World(cola2_params(F64, mass_kg=-180.0), mjcf.WorldConfig(arm="none", panel=False))
    with pytest.raises(ValueError, match="mass_kg"):
        mjcf.build_mjcf(cola2_params(F64, mass_kg=10.0), mjcf.WorldConfig(arm="locked"))  # lighter than the arm
    with pytest.raises(ValueError, match="arm"):
        mjcf.WorldConfig(arm="folded")
    with pytest.raises(ValueError, match="folded_arm"):
        mjcf.WorldConfig(folded_arm=(0.0, 3.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="solver_iterations"):
        mjcf.WorldConfig(solver_iterations=0)
    with pytest.raises(ValueError, match="ls_iterations"):
        mjcf.WorldConfig(ls_iterations=2.5)
    with pytest.raises(ValueError, match="solver"):
        mjcf.WorldConfig(solver="PGS")
    state = start(alone, alone.default_params())
    with pytest.raises(ValueError, match="action"):
        alone.step(state, jnp.zeros(4))
    with pytest.raises(ValueError, match="action"):
        alone.step(state, jnp.full(5, jnp.nan))
    with pytest.raises(ValueError, match="action"):
        alone.rollout(state, jnp.zeros(5))
    with pytest.raises(ValueError, match="qvel"):
        alone.step(state.replace(data=state.data.replace(qvel=state.data.qvel.at[2].set(jnp.nan))), jnp.zeros(5))
    with pytest.raises(ValueError, match="params"):
        alone.reset(jax.random.PRNGKey(0), make_params_batch(alone, 3))  # a batch needs vmap
    with pytest.raises(ValueError, match="health"):
        make_params_batch(alone, 2, health=jnp.ones((3, 5)))
    with pytest.raises(TypeError, match="params"):
        alone.reset(jax.random.PRNGKey(0), {"health": jnp.ones(5)})


# ---------------------------------------------------------------------------------------------------
# The vehicle with its arm folded and locked, 20 s at dt = 5e-4: one vmapped rollout of 10 worlds
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def locked(x64):
    world = World(cola2_params(F64), mjcf.WorldConfig(arm="locked", panel=False, timestep=DT_AGREEMENT))
    rollout = jax.jit(jax.vmap(lambda s, a: world.rollout(s, a)[1]["qpos"]))
    return world, rollout


def _commands(seed, n_sequences, n_steps):
    rng = np.random.default_rng(seed)
    hold = int(round(HOLD / DT_AGREEMENT))
    values = rng.uniform(-60.0, 60.0, size=(n_sequences, n_steps // hold + 1, 5))
    return jnp.asarray(np.repeat(values, hold, axis=1)[:, :n_steps])


@pytest.fixture(scope="module")
def agreement(locked):
    world, rollout = locked
    n = int(round(T_AGREEMENT / DT_AGREEMENT))
    commands = _commands(0, 10, n)
    sets = [geometric_added_mass_params(F64)] * 5 + [cola2_params(F64)] * 5
    states = stack([start(world, world.default_params(added_mass=v.added_mass, current_ned=CURRENT, health=HEALTH,
                                                      arm_drag=jnp.zeros(6)))
                    for v in sets])
    qpos = rollout(states, commands)

    def reference(vehicle, command):
        config = integrators.SimulationConfig(dt=DT_AGREEMENT, num_steps=n, integrator="semi_implicit_euler")
        controller = lambda k, v, t: (k + 1, command[k])  # noqa: E731
        states, _ = integrators.simulate(vehicle, integrators.initial_state(dtype=F64), controller, jnp.asarray(0),
                                         HEALTH, config, CURRENT)
        return states.eta

    eta = jnp.stack([jax.jit(reference)(v, c) for v, c in zip(sets, commands)])
    return qpos, eta


def test_locked_arm_vehicle_follows_vjax_auv_over_20_s_with_current(agreement):
    qpos, eta = agreement
    position = frames.vec_mj_to_ned(qpos[..., :3])
    rotation = jax.vmap(jax.vmap(frames.qpos_rotation_ned))(qpos)
    reference = jax.vmap(jax.vmap(lambda e: fossen.rotation_matrix(e[3], e[4], e[5])))(eta)
    position_error = float(jnp.max(jnp.abs(position - eta[..., :3])))
    angle_error = float(jnp.max(rotation_angle(rotation, reference)))
    assert position_error < 1e-3, position_error
    assert angle_error < 1e-3, angle_error
    # The runs are not trivial: metres travelled and large attitude changes.
    assert float(jnp.max(jnp.abs(eta[:, -1, :3]))) > 2.0
    assert float(jnp.max(jnp.abs(eta[..., 3:5]))) > 0.3


@pytest.fixture(scope="module")
def restoring(locked):
    """Roll and pitch oscillations of a neutrally buoyant, undamped vehicle (both sets), and the free rise of
    the buoyant vehicle (both sets), padded to the rollout's batch of 10 with still-water command runs."""
    world, rollout = locked
    n = int(round(T_AGREEMENT / DT_AGREEMENT))
    weight = float(world.vehicle.mass_kg) * GRAVITY
    states, cases = [], []
    for make in (cola2_params, geometric_added_mass_params):
        added = make(F64).added_mass
        neutral = world.default_params(added_mass=added, buoyancy_n=weight, linear_damping=jnp.zeros(6),
                                       quadratic_damping=jnp.zeros(6), arm_drag=jnp.zeros(6))
        for axis in (3, 4):
            states.append(start(world, neutral, eta=jnp.zeros(6).at[axis].set(0.05)))
            cases.append(("oscillation", make, axis))
        states.append(start(world, world.default_params(added_mass=added, arm_drag=jnp.zeros(6))))
        cases.append(("rise", make, None))
    commands = jnp.zeros((10, n, 5)).at[6:].set(_commands(1, 4, n))
    for _ in range(4):
        states.append(start(world, world.default_params()))
    return rollout(stack(states), commands), cases, world


def _zero_crossings(t, x):
    i = np.nonzero(np.sign(x[:-1]) != np.sign(x[1:]))[0]
    return t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])


def test_tilted_neutral_vehicle_oscillates_at_the_small_angle_frequency(restoring):
    qpos, cases, world = restoring
    t = DT_AGREEMENT * np.arange(1, qpos.shape[1] + 1)
    bg = -float(world.vehicle.cob_m[2])  # CB 4 cm above CG
    weight = float(world.vehicle.mass_kg) * GRAVITY
    checked = 0
    for k, (kind, make, axis) in enumerate(cases):
        if kind != "oscillation":
            continue
        angle = np.asarray(jax.vmap(frames.qpos_to_eta)(qpos[k]))[:, axis]
        inertia = float(world.vehicle.inertia_kgm2[axis - 3, axis - 3]) + float(make(F64).added_mass[axis, axis])
        omega = np.sqrt(weight * bg / inertia)  # small-angle roll/pitch: (I + A) phi'' = -W BG phi
        crossings = _zero_crossings(t, angle)
        period = 2 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
        assert len(crossings) >= 4
        np.testing.assert_allclose(2 * np.pi / period, omega, rtol=1e-3)
        np.testing.assert_allclose(np.max(np.abs(angle)), 0.05, rtol=1e-3)  # no damping: amplitude kept
        checked += 1
    assert checked == 4


def test_buoyant_vehicle_rises_at_the_analytic_terminal_speed(restoring):
    qpos, cases, world = restoring
    excess = float(world.vehicle.buoyancy_n) - float(world.vehicle.mass_kg) * GRAVITY  # +19.6 N
    d_l, d_q = float(world.vehicle.linear_damping[2]), float(world.vehicle.quadratic_damping[2])
    terminal = (-d_l + np.sqrt(d_l ** 2 + 4 * d_q * excess)) / (2 * d_q)  # d_l w + d_q w^2 = B - W
    for k, (kind, _, _) in enumerate(cases):
        if kind != "rise":
            continue
        z = np.asarray(qpos[k, :, 2])  # MuJoCo z up
        speed = (z[-1] - z[-101]) / (100 * DT_AGREEMENT)
        np.testing.assert_allclose(speed, terminal, rtol=1e-4)
        assert np.max(np.abs(np.asarray(qpos[k, :, 4:7]))) < 1e-9  # upright: it rises without turning


# ---------------------------------------------------------------------------------------------------
# The whole world: arm, panel, contact, force-torque sensor, valves (one compiled step)
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def full(x64):
    return World(cola2_params(F64), mjcf.WorldConfig(arm="actuated", panel=True, timestep=0.002))


def _c_model_with_point_added_mass(world, added_mass_kg):
    """MuJoCo C model equal to the MJX world with COLA2's added mass diag(m_a I, 0) at CO: a welded point
    mass m_a at the body origin adds exactly diag(m_a I, 0) to the free joint's block of M (its velocity is
    qvel[:3]); gravcomp = 1 cancels its weight. Invweights are copied so the constraint softness matches."""
    xml = world.xml
    close = xml.rindex("</body>", 0, xml.index('<body name="panel"'))
    point = (f'<body name="added_mass" gravcomp="1"><inertial pos="0 0 0" mass="{added_mass_kg}" '
             'diaginertia="1e-9 1e-9 1e-9"/></body>\n')
    model = mujoco.MjModel.from_xml_string(xml[:close] + point + xml[close:])
    source = world.mj_model
    for b in range(source.nbody):
        model.body_invweight0[model.body(source.body(b).name).id] = source.body_invweight0[b]
    model.dof_invweight0[:] = source.dof_invweight0
    model.opt.ls_iterations = 50  # MuJoCo's own line search: the reference of the world's capped one (8)
    return model


def test_ft_sensor_reads_the_contact_force_as_mujoco_c_does(full):
    assert np.allclose(np.asarray(full.default_params().added_mass), np.diag([90.0, 90, 90, 0, 0, 0]))
    m = full.mj_model
    # Place the vehicle so the end-effector sphere presses 1 mm into handle 1's bar, thrusters pushing forward.
    position = _press_offset(m, full.config.folded_arm)
    params = full.default_params()
    state = start(full, params, eta=jnp.concatenate([frames.vec_mj_to_ned(jnp.asarray(position)), jnp.zeros(3)]))
    state = state.replace(info=dict(state.info, thrust_n=jnp.array([-15.0, -15.0, 0.0, 0.0, 0.0])))
    action = jnp.concatenate([jnp.zeros(5), jnp.asarray(full.config.folded_arm)])
    after = jax.device_get(full.step(state, action).data)  # sensors and applied forces of the pre-step state
    ft_mjx = np.asarray(full.ft_reading(after))

    model = _c_model_with_point_added_mass(full, 90.0)
    valves = m.jnt_dofadr[[m.joint(f"valve{i + 1}").id for i in range(4)]]
    model.dof_frictionloss[valves] = np.asarray(params.valve_friction_nm)
    model.dof_damping[valves] = np.asarray(params.valve_damping_nms)
    c = mujoco.MjData(model)
    before = jax.device_get(state.data)
    c.qpos[:], c.qvel[:], c.ctrl[:] = before.qpos, before.qvel, np.asarray(action[5:])
    c.qfrc_applied[:] = after.qfrc_applied  # hull hydrodynamics and thrust, as MJX used them
    for b in range(m.nbody):
        c.xfrc_applied[model.body(m.body(b).name).id] = after.xfrc_applied[b]  # buoyancy, arm drag
    mujoco.mj_forward(model, c)
    ft_c = np.concatenate([c.sensor("ft_force").data, c.sensor("ft_torque").data])
    touching = {model.geom(c.contact[0].geom1).name, model.geom(c.contact[0].geom2).name}
    assert c.ncon == 1 and touching == {"ee", "handle1"}
    np.testing.assert_allclose(ft_mjx[:3], ft_c[:3], atol=2e-3)  # MJX vs C solver and collision: ~1e-4 relative
    np.testing.assert_allclose(ft_mjx[3:], ft_c[3:], atol=2e-4)
    assert np.linalg.norm(ft_c[:3]) > 3.0  # a real push

    # What the sensor reads: the wrist's force on the gripper subtree, by Newton's law for the gripper (C):
    # F_ft = m_g (a_g - g) - F_contact - buoyancy - drag (world frame); mj_objectAcceleration reports a - g
    # (mj_rnePostConstraint gives the world body the acceleration -g, as an accelerometer reads).
    gripper = model.body("gripper").id
    force6 = np.zeros(6)
    mujoco.mj_contactForce(model, c, 0, force6)
    contact = c.contact[0]
    on_geom2 = contact.frame.reshape(3, 3).T @ force6[:3]  # contact frame normal points from geom1 to geom2
    on_gripper = -on_geom2 if model.geom_bodyid[contact.geom1] == gripper else on_geom2
    accel = np.zeros(6)
    mujoco.mj_objectAcceleration(model, c, mujoco.mjtObj.mjOBJ_BODY, gripper, accel, 0)
    mass = model.body_mass[gripper]
    expected = mass * accel[3:] - on_gripper - c.xfrc_applied[gripper, :3]
    ft_world = c.site("ft").xmat.reshape(3, 3) @ ft_c[:3]
    np.testing.assert_allclose(ft_world, expected, atol=1e-8)


def test_valve_turns_against_its_friction_and_a_blocked_valve_does_not(full):
    friction = jnp.array([1.0, 1.0, 1.0, 1.0])
    damping = jnp.array([1.0, 1.0, 1.0, 2.0])
    locked = jnp.array([0.0, 0.0, 1.0, 0.0])  # valve 3 blocked
    params = full.default_params(valve_friction_nm=friction, valve_damping_nms=damping, valve_locked=locked)
    state = start(full, params)
    torque = np.array([3.0, 0.5, 3.0, 4.0])  # [N m]; valve 2 below its friction
    dofs = full.layout.valve_dofs
    state = state.replace(info=dict(state.info, qfrc_external=jnp.zeros(full.mj_model.nv).at[dofs].set(torque)))
    action = jnp.concatenate([jnp.zeros(5), jnp.asarray(full.config.folded_arm)])
    for _ in range(200):  # 0.4 s
        state = full.step(state, action)
    speed = np.asarray(state.data.qvel[dofs])
    angle = np.asarray(state.data.qpos[full._valve_qpos])
    # Slipping: J w' = tau - f - b w, steady w = (tau - f) / b (time constant J / b = 0.01 s).
    expected = (torque - np.asarray(friction)) / np.asarray(damping)
    np.testing.assert_allclose(speed[[0, 3]], expected[[0, 3]], rtol=1e-2)
    np.testing.assert_allclose(angle[[0, 3]], expected[[0, 3]] * 0.4, rtol=0.05)
    assert abs(angle[1]) < 1e-3  # below its friction: holds (MuJoCo's soft friction creeps ~1e-3 rad/s per N m)
    assert abs(angle[2]) < 1e-4  # blocked: the collapsed range holds it


def test_buoyancy_of_the_folded_vehicle_and_arm_link_drag(full):
    """The arm-link model against MuJoCo C's kinematics (no MJX compile): with the arm folded, hull and link
    buoyancy add up to B acting at the vehicle's CB (Fossen's g(eta)); each arm body's drag is
    -c |v_r| v_r at its COM with v_r its COM velocity (mj_objectVelocity) relative to the current."""
    from mujoco import mjx

    m = full.mj_model
    params = full.default_params(current_ned=jnp.array([0.3, -0.2, 0.1]))
    c = mujoco.MjData(m)
    c.qpos[:7] = np.asarray(frames.eta_to_qpos(jnp.array([1.0, -2.0, 3.0, 0.2, -0.3, 0.5])))
    c.qpos[full._arm_qpos] = full.config.folded_arm
    rng = np.random.default_rng(3)
    c.qvel[:] = rng.normal(size=m.nv) * 0.3
    mujoco.mj_forward(m, c)
    xfrc = np.asarray(hydro.body_wrenches(full.model, mjx.put_data(m, c), full.layout, params))
    bodies = full.layout.arm_bodies
    # Drag: remove the (known) buoyancy of each arm body and compare with the quadratic law.
    lift = float(params.arm_buoyancy_ratio) * GRAVITY * m.body_mass[bodies]
    current = frames.FLIP @ np.asarray(params.current_ned)
    for k, b in enumerate(bodies):
        velocity = np.zeros(6)
        mujoco.mj_objectVelocity(m, c, mujoco.mjtObj.mjOBJ_BODY, b, velocity, 0)
        relative = velocity[3:] - current
        drag = -float(params.arm_drag[k]) * np.linalg.norm(relative) * relative
        np.testing.assert_allclose(xfrc[b, :3] - np.array([0, 0, lift[k]]), drag, atol=1e-9)
        np.testing.assert_allclose(xfrc[b, 3:], 0.0, atol=1e-12)
    # Buoyancy: total B up, moment about CO = (R cb) x B with the arm folded (drag removed).
    force, moment = np.zeros(3), np.zeros(3)
    origin = c.xpos[full.layout.vehicle_body]
    for b in [full.layout.vehicle_body, *bodies]:
        f = xfrc[b, :3] if b == full.layout.vehicle_body else np.array([0, 0, lift[list(bodies).index(b)]])
        tau = xfrc[b, 3:] if b == full.layout.vehicle_body else np.zeros(3)
        force += f
        moment += tau + np.cross(c.xipos[b] - origin, f)
    buoyancy = float(params.buoyancy_n)
    np.testing.assert_allclose(force, [0, 0, buoyancy], atol=1e-9)
    cb_world = c.xmat[full.layout.vehicle_body].reshape(3, 3) @ (frames.FLIP @ np.asarray(params.cob_m))
    np.testing.assert_allclose(moment, np.cross(cb_world, [0, 0, buoyancy]), atol=1e-9)


# ---------------------------------------------------------------------------------------------------
# The actuated arm on a free vehicle, hydrodynamics off (no added mass, damping or drag; buoyancy = weight)
# ---------------------------------------------------------------------------------------------------
ARM_STEPS = 500  # 1 s at dt = 2 ms
ARM_OFFSET = np.array([0.4, -0.5, 0.5, 0.6])  # [rad] from the folded pose, away from its joint limits


def _hydro_off(world):
    return world.default_params(added_mass=jnp.zeros((6, 6)), linear_damping=jnp.zeros(6),
                                quadratic_damping=jnp.zeros(6), arm_drag=jnp.zeros(6),
                                buoyancy_n=world.vehicle.mass_kg * GRAVITY)


@pytest.fixture(scope="module")
def arm_swing(full):
    """The folded arm driven to new position targets (thrusters off), ARM_STEPS MJX steps of the full
    world from rest 1 m south of the start (far from the panel): states before each step."""
    target = np.asarray(full.config.folded_arm) + ARM_OFFSET
    action = jnp.concatenate([jnp.zeros(5), jnp.asarray(target)])
    state = start(full, _hydro_off(full), eta=jnp.array([-1.0, 0, 0, 0, 0, 0]))
    states = []
    for _ in range(ARM_STEPS):
        states.append(jax.device_get(state.data))
        state = full.step(state, action)
    return states, jax.device_get(state.data), target


def test_position_servos_reach_their_targets_and_the_vehicle_recoils_about_a_fixed_centre_of_mass(full, arm_swing):
    """Net external force zero (buoyancy = weight, no drag): the system's centre of mass stays where it was
    while the arm swings; the vehicle moves the other way (the arm's reaction). The servos (kp = 200 N m/rad,
    kv = 20 N m s/rad: time constants <= 0.1 s) settle on their targets within 1 s."""
    states, final, target = arm_swing
    np.testing.assert_allclose(final.qpos[full._arm_qpos], target, atol=1e-4)
    assert np.max(np.abs(final.qvel[full._arm_dofs])) < 1e-3
    vehicle = full.layout.vehicle_body
    com_moved = np.linalg.norm(states[-1].subtree_com[vehicle] - states[1].subtree_com[vehicle])
    recoil = np.linalg.norm(states[-1].qpos[:3] - states[0].qpos[:3])
    # Without the reaction the centre of mass would move with the arm's: m_arm |dr_arm| / M, about the recoil.
    m = full.mj_model
    arm_mass = float(m.body_subtreemass[m.body("arm_base").id])
    arm_com = lambda d: d.subtree_com[m.body("arm_base").id] - d.qpos[:3]  # noqa: E731
    shift = arm_mass * np.linalg.norm(arm_com(states[-1]) - arm_com(states[1])) / float(m.body_subtreemass[vehicle])
    assert recoil > 1e-3 and abs(recoil / shift - 1) < 0.2, (recoil, shift)
    assert com_moved < 0.05 * recoil, (com_moved, recoil)  # semi-implicit Euler's O(dt) momentum error


def test_arm_and_vehicle_step_as_mujoco_c_does(full, arm_swing):
    """The first 100 steps of the swing against MuJoCo C's mj_step on the same model from the same state,
    with the buoyancy of vjax.sim.hydro (hull share at its centre, each link's at its COM) computed here in
    NumPy at every step: the coupled arm-vehicle dynamics (mass matrix, servo torques, joint-limit rows)
    are MuJoCo's."""
    states, _, target = arm_swing
    m, layout = mujoco.MjModel.from_xml_string(full.xml), full.layout
    m.opt.ls_iterations = 50  # MuJoCo's own line search: the reference of the world's capped one (8)
    params = _hydro_off(full)
    hull, centre = (np.asarray(x) for x in hydro.hull_buoyancy(layout, params))
    lift = float(params.arm_buoyancy_ratio) * GRAVITY * m.body_mass[layout.arm_bodies]
    c = mujoco.MjData(m)
    c.qpos[:], c.qvel[:], c.ctrl[:] = states[0].qpos, states[0].qvel, target
    v = layout.vehicle_body
    worst = 0.0
    for k in range(1, 101):
        mujoco.mj_kinematics(m, c)
        mujoco.mj_comPos(m, c)
        c.xfrc_applied[:] = 0.0
        point = c.xpos[v] + c.xmat[v].reshape(3, 3) @ centre
        c.xfrc_applied[v] = np.concatenate([[0, 0, hull], np.cross(point - c.xipos[v], [0, 0, hull])])
        c.xfrc_applied[layout.arm_bodies, 2] = lift
        mujoco.mj_step(m, c)
        worst = max(worst, np.max(np.abs(c.qpos - states[k].qpos)))
    moved = np.max(np.abs(states[100].qpos - states[0].qpos))
    assert moved > 0.05  # the joints travel
    assert worst < 1e-6 * max(1.0, moved), worst
