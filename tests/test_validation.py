"""Bad input gets a clear ValueError at the public boundary."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import apprenticeship, tutor
from vjax.fuzzy import RFDM2_RULES, RuleBase, force_torque_level, make_params
from vjax.optim import CMAES, GradientDescent, ModifiedPrice, make_optimiser


def test_rule_table_must_match_the_sets():
    with pytest.raises(ValueError, match="9 cells"):
        RuleBase(num_sets=(3, 3), table=(0, 1, 2), num_outputs=3)
    with pytest.raises(ValueError, match="outside"):
        RuleBase(num_sets=(2,), table=(0, 5), num_outputs=3)
    with pytest.raises(ValueError, match="at least one input"):
        RuleBase(num_sets=(), table=(), num_outputs=1)


def test_non_positive_or_nan_parameters():
    with pytest.raises(ValueError, match=r"params\.widths\[0\]: expected values in \(0, inf\)"):
        make_params([(0, 0.5, 1), (0, 0.5, 1)], [(0.3, 0.0, 0.3), (0.3,) * 3], (1, 0, -1), RFDM2_RULES)
    with pytest.raises(ValueError, match="finite"):
        make_params([(0, np.nan, 1), (0, 0.5, 1)], [(0.3,) * 3, (0.3,) * 3], (1, 0, -1), RFDM2_RULES)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        make_params([(0, 1), (0, 0.5, 1)], [(0.3,) * 2, (0.3,) * 3], (1, 0, -1), RFDM2_RULES)


def test_objective_rejects_bad_data():
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.zeros((10, 3)), np.zeros(10))
    with pytest.raises(ValueError, match="NaN or inf"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.full((10, 2), np.nan), np.zeros(10))
    with pytest.raises(ValueError, match="targets"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.zeros((10, 2)), np.zeros(9))
    with pytest.raises(ValueError, match="targets"):
        apprenticeship.tuning_objective(RFDM2_RULES, np.zeros((3, 2)), np.array([0.0, np.inf, 1.0]))


def test_optimiser_arguments():
    objective = lambda x: jnp.sum(x**2, -1)  # noqa: E731
    with pytest.raises(ValueError, match="unknown optimiser"):
        make_optimiser("newton")
    with pytest.raises(ValueError, match="budget"):
        GradientDescent().run(None, objective, jnp.zeros(2), 0)
    with pytest.raises(ValueError, match="flat vector"):
        CMAES().run(jax.random.key(0), objective, jnp.zeros((2, 2)), 5)
    with pytest.raises(ValueError, match="NaN"):
        CMAES().run(jax.random.key(0), objective, jnp.array([0.0, jnp.nan]), 5)
    with pytest.raises(ValueError, match="box"):
        ModifiedPrice().run(jax.random.key(0), objective, jnp.zeros(2), 5)
    with pytest.raises(ValueError, match="expected every lower bound < its upper bound"):
        ModifiedPrice().run(jax.random.key(0), objective, jnp.zeros(2), 5, (jnp.ones(2), jnp.zeros(2)))
    with pytest.raises(ValueError, match="selection"):
        ModifiedPrice(selection="best").run(jax.random.key(0), objective, jnp.zeros(2), 5, (-jnp.ones(2), jnp.ones(2)))
    with pytest.raises(ValueError, match=r"GD\.method: expected one of"):
        GradientDescent(method="newton").run(None, objective, jnp.zeros(2), 5)


def test_session_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown tutor"):
        tutor.simulate_session(jax.random.key(0), tutor.SessionConfig(duration_s=5.0), "robot")
    with pytest.raises(ValueError, match="drop_probability"):
        tutor.SessionConfig(drop_probability=1.5)
    with pytest.raises(ValueError, match="num_inputs"):
        tutor.simulate_session(jax.random.key(0), tutor.SessionConfig(duration_s=5.0), "tsk", num_inputs=4)
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a tutor session"):
        tutor.load_session(tmp_path / "other.npz")


def test_force_torque_level_eq3():
    # |F| = 6 N, |T| = 0.9 N m -> (6 + 10 * 0.9) / 30 = 0.5; saturates at 1
    assert float(force_torque_level(jnp.array([0.0, 6.0, 0.0]), jnp.array([0.9, 0.0, 0.0]))) == pytest.approx(0.5)
    assert float(force_torque_level(jnp.array([100.0, 0, 0]), jnp.zeros(3))) == 1.0
    # Euclidean norms, not sums of components: |(3, 4, 0)| = 5 N, |(0, 0.12, 0.16)| = 0.2 N m -> (5 + 2) / 30
    gamma = force_torque_level(jnp.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]), jnp.array([[0.0, 0.12, 0.16]] * 2))
    np.testing.assert_allclose(gamma, [7.0 / 30.0, 2.0 / 30.0], rtol=1e-6)


def test_force_torque_level_weighs_the_bending_moments():
    force, torque = jnp.array([0.0, 6.0, 0.0]), jnp.array([1.2, 0.3, -0.4])
    # w 0: |T| = |T_x| = 1.2 -> (6 + 12) / 30; w 1: |T| = 1.3 -> (6 + 13) / 30 (the default, eq. 3 as printed)
    assert float(force_torque_level(force, torque, bending_weight=0.0)) == pytest.approx(18.0 / 30.0)
    assert float(force_torque_level(force, torque)) == pytest.approx(19.0 / 30.0)
    rng = np.random.default_rng(0)
    f, t = 5 * rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    for w in (0.0, 0.3, 1.0):
        t_w = np.sqrt(t[:, 0] ** 2 + w ** 2 * (t[:, 1] ** 2 + t[:, 2] ** 2))
        np.testing.assert_allclose(force_torque_level(f, t, bending_weight=w),
                                   np.clip((np.linalg.norm(f, axis=-1) + 10 * t_w) / 30, 0, 1), rtol=1e-5)
    grad = jax.grad(lambda x: force_torque_level(x[:3], x[3:], bending_weight=0.0))(jnp.zeros(6))
    assert np.all(np.isfinite(grad))
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="bending_weight"):
            force_torque_level(force, torque, bending_weight=bad)


# --- issue 10: every silent wrong result becomes a ValueError/TypeError naming the argument -------------

from vjax import validation  # noqa: E402
from vjax.auv import controller as auv_controller  # noqa: E402
from vjax.auv import integrators  # noqa: E402
from vjax.auv.params import (  # noqa: E402
    RK4_REAL_AXIS_LIMIT,
    cola2_params,
    stable_time_step,
    terminal_speeds,
    validate_health,
)
from vjax.dmp import (  # noqa: E402
    DMPConfig,
    DMPModel,
    Demonstrations,
    RolloutConfig,
    TargetFrame,
    dtw_distance,
    final_point_error,
    fit_dmp,
    manipulator_command,
    points_to_frame,
    pose8_from_frame,
    reproduce,
    rollout,
    swept_error_area,
    time_aligned_rmse,
)
from vjax.dmp import initial_state as dmp_initial_state  # noqa: E402
from vjax.dmp.metrics import resample  # noqa: E402
from vjax.dmp.model import check_supported_gaussians, distinct_sample_times  # noqa: E402
from vjax.dmp.rollout import RolloutState, validate_decision  # noqa: E402
from vjax.fuzzy import (  # noqa: E402
    RFDM3_RULES,
    TSKParams,
    from_vector,
    input_grid,
    memberships,
    normalised_firing_strengths,
    output_surface,
    rfdm2_untuned,
    rfdm_inputs_3,
    tsk_output,
)


def test_shared_checks_message_format_and_tracing_rule():
    with pytest.raises(ValueError, match=r"^health: expected shape \(5,\) \(one per thruster\), got shape \(1,\)$"):
        validation.check_shape("health", np.ones(1), (5,), what="one per thruster")
    with pytest.raises(ValueError, match=r"^x: expected finite values, got 1 NaN or inf entries \(first at index 2\)$"):
        validation.check_finite("x", [0.0, 1.0, np.nan])
    with pytest.raises(ValueError, match=r"^h: expected values in \[0, 1\], got 2\.0$"):
        validation.check_range("h", 2.0, 0.0, 1.0)
    with pytest.raises(TypeError, match="^a: expected a numeric array, got NoneType$"):
        validation.check_shape("a", None, (3,))
    with pytest.raises(TypeError, match="n: expected an integer, got bool"):
        validation.check_int("n", True)

    def traced(x):  # inside jit: the shape is checked, the values (unknown) are not
        validation.check_shape("x", x, (..., 2))
        validation.check_finite("x", x)
        validation.check_range("x", x, 0.0, 1.0)
        return x * 2

    np.testing.assert_array_equal(jax.jit(traced)(jnp.array([np.nan, 5.0])), [np.nan, 10.0])
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 2\)"):
        jax.jit(traced)(jnp.zeros(3))


def test_shared_checks_for_choices_keys_shapes_and_real_arrays():
    with pytest.raises(ValueError, match=r"^mode: expected one of \('a', 'b'\) \(the variant\), got 'c'$"):
        validation.check_choice("mode", "c", ("a", "b"), what="the variant")
    with pytest.raises(ValueError, match=r"^mode: expected one of \('a', 'b'\), got \[1\]$"):
        validation.check_choice("mode", [1], ("a", "b"))  # unhashable: refused, not a crash
    validation.check_choice("mode", "b", ("a", "b"))
    with pytest.raises(ValueError, match=r"^g: expected shape \(2,\) or \(4, 2\) \(x, y\), got shape \(3, 2\)$"):
        validation.check_shape_in("g", np.zeros((3, 2)), [(2,), (4, 2)], what="x, y")
    assert validation.check_shape_in("g", np.zeros((4, 2)), [(2,), (4, 2)]) == (4, 2)
    with pytest.raises(TypeError, match=r"^f: expected a function \(P, D\) -> \(P,\), got int$"):
        validation.check_callable("f", 3, "(P, D) -> (P,)")
    with pytest.raises(TypeError, match=r"^w: expected real numbers, got bool True$"):
        validation.check_real_array("w", True)
    with pytest.raises(TypeError, match=r"^w: expected real numbers, got dtype complex"):
        validation.check_real_array("w", np.ones(2, complex))
    with pytest.raises(ValueError, match=r"^w: expected values in \(0, inf\), got \[ 1\., -1\.\] \(1 outside"):
        validation.check_real_array("w", np.array([1.0, -1.0]), 0.0, lo_open=True)
    with pytest.raises(ValueError, match=r"^n: expected an integer >= 1 \(the budget\), got 0$"):
        validation.check_int("n", 0, 1, what="the budget")
    with pytest.raises(ValueError, match=r"^t: expected values in \[0, 2\] \(\[s\]\), got 3\.0$"):
        validation.check_real("t", 3, 0.0, 2.0, what="[s]")
    validation.check_key("key", jax.random.key(0))
    validation.check_key("key", jax.random.PRNGKey(0))
    validation.check_key("keys", jax.random.split(jax.random.key(0), 3), batch_ndim=1)
    validation.check_key("keys", jnp.zeros((3, 2), jnp.uint32), batch_ndim=1)
    with pytest.raises(TypeError, match=r"^key: expected a PRNG key \(jax\.random\.key\(seed\)\), got int 0$"):
        validation.check_key("key", 0)
    with pytest.raises(TypeError, match=r"^key: expected a PRNG key .*got an array of dtype float32 and shape \(2,\)$"):
        validation.check_key("key", np.zeros(2, np.float32))
    with pytest.raises(ValueError, match=r"^key: expected one PRNG key of shape \(\) .*got a batch of shape \(3,\)$"):
        validation.check_key("key", jax.random.split(jax.random.key(0), 3))
    with pytest.raises(ValueError, match=r"^keys: expected a 1-D batch of PRNG keys, got one key$"):
        validation.check_key("keys", jax.random.key(0), batch_ndim=1)

    def traced(x, key):  # inside jit: dtype and shape checks run, value checks do not
        validation.check_real_array("x", x, 0.0, 1.0)
        validation.check_key("key", key)
        return x * 2

    np.testing.assert_array_equal(jax.jit(traced)(jnp.array([5.0]), jax.random.key(0)), [10.0])
    with pytest.raises(TypeError, match="x: expected real numbers, got dtype bool"):
        jax.jit(traced)(jnp.array([True]), jax.random.key(0))


# fuzzy ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rfdm2():
    return rfdm2_untuned()


@pytest.mark.parametrize("columns", [1, 3])
def test_tsk_output_wrong_number_of_input_columns(rfdm2, columns):
    # JAX clamps x[..., 2] to the last column: without the check, 3 columns silently drop one, 1 reuses it
    with pytest.raises(ValueError, match=rf"x: expected shape \(\.\.\., 2\).*got shape \(4, {columns}\)"):
        tsk_output(rfdm2, RFDM2_RULES, np.zeros((4, columns)))
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 2\)"):  # also inside the user's jit
        jax.jit(lambda x: tsk_output(rfdm2, RFDM2_RULES, x))(jnp.zeros((4, columns)))


def test_tsk_output_nan_input(rfdm2):
    with pytest.raises(ValueError, match=r"x: expected finite values, got 1 NaN or inf entries \(first at index \(1, 0\)\)"):
        tsk_output(rfdm2, RFDM2_RULES, np.array([[0.1, 0.2], [np.nan, 0.5]]))


@pytest.mark.parametrize("width, message", [(0.0, r"values in \(0, inf\)"), (-0.2, r"values in \(0, inf\)"),
                                            (np.nan, "finite")])
def test_tsk_params_built_directly_with_a_bad_width(rfdm2, width, message):
    bad = TSKParams(centres=rfdm2.centres, widths=(rfdm2.widths[0], rfdm2.widths[1].at[1].set(width)),
                    outputs=rfdm2.outputs)
    x = np.array([[0.2, 0.5]])
    for call in (lambda: tsk_output(bad, RFDM2_RULES, x), lambda: output_surface(bad, RFDM2_RULES, x),
                 lambda: normalised_firing_strengths(bad, x), lambda: memberships(bad, x)):
        with pytest.raises(ValueError, match=r"params\.widths\[1\]: expected " + message):
            call()


def test_other_fuzzy_entry_points(rfdm2):
    with pytest.raises(ValueError, match=r"grid: expected shape \(N, 2\)"):
        output_surface(rfdm2, RFDM2_RULES, np.zeros(2))
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 2\)"):
        normalised_firing_strengths(rfdm2, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="params: expected 3 centre and 3 width arrays"):
        tsk_output(rfdm2, RFDM3_RULES, np.zeros((5, 3)))
    with pytest.raises(TypeError, match="rules: expected a RuleBase, got NoneType"):
        tsk_output(rfdm2, None, np.zeros((5, 2)))
    with pytest.raises(TypeError, match="params: expected a TSKParams, got dict"):
        tsk_output({}, RFDM2_RULES, np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"theta: expected shape \(\.\.\., 15\).*got shape \(14,\)"):
        from_vector(jnp.zeros(14), RFDM2_RULES)
    with pytest.raises(ValueError, match="theta: expected finite values"):
        from_vector(jnp.zeros(15).at[3].set(jnp.nan), RFDM2_RULES)
    with pytest.raises(ValueError, match=r"theta \(widths of input 0"):  # exp(-200) underflows to width 0
        from_vector(jnp.zeros(15, jnp.float32).at[6].set(-200.0), RFDM2_RULES)
    with pytest.raises(ValueError, match="centres: expected 2 arrays"):
        make_params([(0, 0.5, 1)], [(0.3,) * 3], (1, 0, -1), RFDM2_RULES)
    with pytest.raises(ValueError, match=r"params\.outputs: expected shape \(3,\)"):
        make_params([(0, 0.5, 1)] * 2, [(0.3,) * 3] * 2, (1, 0), RFDM2_RULES)
    with pytest.raises(ValueError, match="points_per_axis: expected an integer >= 2, got 1"):
        input_grid(2, 1)
    with pytest.raises(TypeError, match="num_inputs: expected an integer"):
        input_grid(2.0, 5)
    with pytest.raises(ValueError, match="fixed: input index 2 out of range"):
        input_grid(2, 5, {2: 0.5})
    with pytest.raises(ValueError, match=r"fixed\[1\]: expected finite values"):
        input_grid(2, 5, {1: float("nan")})
    with pytest.raises(ValueError, match=r"force_n: expected shape \(\.\.\., 3\)"):
        force_torque_level(np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="gamma: expected finite values"):
        rfdm_inputs_3(0.5, 0.2, float("nan"))
    np.testing.assert_allclose(input_grid(2, 3, {0: 0.25})[:, 0], 0.25)  # the valid call still works


# auv -----------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def vehicle():
    return cola2_params()


def short_run(params, health=None, state=None, command=None, config=None, controller=None, memory=None,
              current=None):
    config = config or integrators.SimulationConfig(dt=0.1, num_steps=3)
    state = integrators.initial_state() if state is None else state
    controller = controller or integrators.constant_command(jnp.zeros(5) if command is None else command)
    health = jnp.ones(5) if health is None else health
    return integrators.simulate(params, state, controller, memory, health, config, current)


@pytest.mark.parametrize("health, message", [
    ([1, 2.0, 1, 1, 1], r"health: expected values in \[0, 1\]"),
    ([1, -1.0, 1, 1, 1], r"health: expected values in \[0, 1\]"),
    ([1, np.nan, 1, 1, 1], r"health: expected finite values in \[0, 1\]"),
    ([0.5], r"health: expected shape \(5,\).*got shape \(1,\)"),  # would broadcast to every thruster
    ([[1.0] * 5] * 2, r"health: expected shape \(5,\)"),
])
def test_simulate_rejects_bad_health(vehicle, health, message):
    with pytest.raises(ValueError, match=message):
        short_run(vehicle, health=jnp.asarray(health))


def test_simulate_health_shape_is_checked_inside_jit(vehicle):
    with pytest.raises(ValueError, match=r"health: expected shape \(5,\)"):
        jax.jit(lambda h: short_run(vehicle, health=h))(jnp.ones(1))


def test_simulate_rejects_a_bad_initial_state(vehicle):
    nan_pose = integrators.VehicleState(eta=jnp.zeros(6).at[2].set(jnp.nan), nu=jnp.zeros(6), thrust=jnp.zeros(5))
    with pytest.raises(ValueError, match=r"state\.eta: expected finite values.*index 2"):
        short_run(vehicle, state=nan_pose)
    nan_velocity = integrators.VehicleState(eta=jnp.zeros(6), nu=jnp.zeros(6).at[5].set(jnp.inf), thrust=jnp.zeros(5))
    with pytest.raises(ValueError, match=r"state\.nu: expected finite values"):
        short_run(vehicle, state=nan_velocity)
    short_pose = integrators.VehicleState(eta=jnp.zeros(4), nu=jnp.zeros(6), thrust=jnp.zeros(5))
    with pytest.raises(ValueError, match=r"state\.eta: expected shape \(6,\).*got shape \(4,\)"):
        short_run(vehicle, state=short_pose)
    with pytest.raises(ValueError, match=r"^eta: expected shape \(6,\)"):
        integrators.initial_state(eta=np.zeros(5))
    with pytest.raises(ValueError, match=r"^nu: expected shape \(6,\)"):
        integrators.initial_state(nu=np.zeros(7))
    with pytest.raises(ValueError, match="^nu: expected finite values"):
        integrators.initial_state(nu=[0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match=r"current_ned: expected shape \(3,\)"):
        short_run(vehicle, current=jnp.zeros(2))
    with pytest.raises(TypeError, match="state: expected a VehicleState"):
        short_run(vehicle, state=(jnp.zeros(6), jnp.zeros(6)))


@pytest.mark.parametrize("override, message", [
    (dict(mass_kg=-180.0), r"VehicleParams\.mass_kg: expected values in \(0, inf\).*got -180"),
    (dict(inertia_kgm2=np.diag([-34.2, 48.1, 40.7])), r"VehicleParams\.inertia_kgm2: expected a positive definite"),
    (dict(inertia_kgm2=np.array([[34.2, 5, 0], [0, 48.1, 0], [0, 0, 40.7]])), r"inertia_kgm2: expected a symmetric"),
    (dict(thruster_time_constant_s=-0.1), r"VehicleParams\.thruster_time_constant_s: expected values in \[0, inf\)"),
    (dict(quadratic_damping=np.array([163.0, -600, 600, 80, 80, 80])), r"VehicleParams\.quadratic_damping"),
    (dict(thrust_min_n=np.full(5, 10.0)), r"VehicleParams\.thrust_min_n: expected values in \(-inf, 0\)"),
    (dict(buoyancy_n=float("nan")), r"VehicleParams\.buoyancy_n: expected finite values"),
    (dict(cog_m=np.zeros(2)), r"cog_m: expected shape \(3,\)"),
])
def test_non_physical_vehicle_parameters(override, message):
    with pytest.raises(ValueError, match=message):
        cola2_params(**override)


def test_unknown_vehicle_parameter_override():
    with pytest.raises(TypeError, match=r"unknown VehicleParams override\(s\) \['mas_kg'\]"):
        cola2_params(mas_kg=180.0)


def test_stability_bound_closed_forms(vehicle):
    # at rest, no restoring, diagonal M (CG at the origin): explicit velocity update, dt < 2 m_ii / d_l,i;
    # the smallest is roll: 2 * 34.2 kg m^2 / 10 N m s
    assert stable_time_step(vehicle, speeds=np.zeros(6), restoring=False)[0] == pytest.approx(2 * 34.2 / 10, rel=1e-5)
    # with restoring: the roll oscillator k = 0.04 m * B / I_x, c = 10 / I_x; dt^2 k + 2 dt c = 4
    k, c = 0.04 * 182.0 * 9.81 / 34.2, 10.0 / 34.2
    assert stable_time_step(vehicle, speeds=np.zeros(6))[0] == pytest.approx((-c + np.sqrt(c * c + 4 * k)) / k, rel=1e-5)
    # at speed the damping Jacobian is d_l + 2 d_q v: sway at its terminal speed (thrust 104.7 N = damping)
    v = terminal_speeds(vehicle)[1]
    assert 40 * v + 600 * v**2 == pytest.approx(104.7, rel=1e-5)
    sway_only = np.zeros(6)
    sway_only[1] = v
    bound, reason = stable_time_step(vehicle.replace(linear_damping=jnp.asarray([40.0, 40, 40, 1e-3, 1e-3, 1e-3])),
                                     speeds=sway_only, restoring=False)
    assert bound == pytest.approx(2 * 270.0 / (40 + 2 * 600 * v), rel=1e-5) and "sway" in reason
    # RK4: the thruster lag, dt <= 2.785 tau
    assert stable_time_step(vehicle, "rk4")[0] == pytest.approx(RK4_REAL_AXIS_LIMIT * 0.1, rel=1e-6)


def test_rk4_just_above_the_bound_diverges_and_just_below_does_not(vehicle):
    bound = stable_time_step(vehicle, "rk4")[0]
    command = jnp.array([-104.7, -104.7, 0.0, 0.0, 0.0])  # full surge

    @jax.jit
    def final_speed(dt):
        def body(state, _):
            return integrators.rk4_step(vehicle, state, command, jnp.ones(5), dt), None

        state, _ = jax.lax.scan(body, integrators.initial_state(), None, length=300)
        return state.nu[0]

    assert np.isfinite(float(final_speed(0.95 * bound)))
    assert not np.isfinite(float(final_speed(1.05 * bound)))


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_simulate_rejects_an_unstable_step(vehicle, integrator):
    bound = stable_time_step(vehicle, integrator)[0]
    config = integrators.SimulationConfig(dt=1.2 * bound, num_steps=3, integrator=integrator)
    with pytest.raises(ValueError, match=r"config\.dt: expected a step <= .* stability bound"):
        short_run(vehicle, config=config)
    with pytest.raises(ValueError, match=r"config\.dt"):  # a fast initial velocity lowers the bound
        short_run(vehicle, state=integrators.initial_state(nu=[0, 0, 5.0, 0, 0, 0]),
                  config=integrators.SimulationConfig(dt=0.95 * bound, num_steps=3, integrator=integrator))


def test_controller_with_four_commands_is_caught_before_the_scan(vehicle):
    with pytest.raises(ValueError, match=r"controller's command: expected shape \(5,\).*got shape \(4,\)"):
        short_run(vehicle, controller=lambda memory, state, time: (memory, jnp.zeros(4)))
    with pytest.raises(ValueError, match=r"^command: expected shape \(5,\)"):
        integrators.constant_command(jnp.zeros(4))
    with pytest.raises(TypeError, match=r"controller: expected it to return a pair"):
        short_run(vehicle, controller=lambda memory, state, time: jnp.zeros(5))
    with pytest.raises(ValueError, match="controller: the memory it returns must match controller_state"):
        short_run(vehicle, controller=lambda memory, state, time: (jnp.zeros(2), jnp.zeros(5)))


def test_pid_controller_target(vehicle):
    with pytest.raises(ValueError, match=r"target: expected shape \(4,\).*got shape \(2,\)"):
        auv_controller.pid_controller(vehicle, jnp.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="target: expected finite values"):
        auv_controller.pid_controller(vehicle, jnp.array([1.0, 0.0, jnp.nan, 0.0]))
    with pytest.raises(ValueError, match=r"dt: expected values in \(0, inf\)"):
        auv_controller.pid_controller(vehicle, jnp.zeros(4), dt=0.0)
    with pytest.raises(ValueError, match=r"VehicleParams\.mass_kg"):
        auv_controller.pid_controller(vehicle.replace(mass_kg=jnp.asarray(-1.0)), jnp.zeros(4))


def test_validate_health_batches_and_messages():
    np.testing.assert_array_equal(validate_health(np.ones((3, 5))), np.ones((3, 5)))
    with pytest.raises(ValueError, match=r"health: expected shape \(\.\.\., 5\)"):
        validate_health(np.ones(4))


# dmp -----------------------------------------------------------------------------------------------------

def curve(num: int, duration: float = 1.0, dims: int = 2):
    t = np.linspace(0.0, duration, num)
    return t, np.stack([np.sin(np.pi * t / duration + k) for k in range(dims)], axis=1)


def test_distinct_sample_times_counts_aligned_stamps():
    # 50 samples over 1 s and 30 over 2 s, aligned to 1.5 s: stamps k/49 and j/29 of the duration meet only
    # at the two ends (49 and 29 are coprime), so 50 + 30 - 2 distinct times
    time = np.zeros((2, 50))
    time[0], time[1, :30], time[1, 30:] = np.linspace(0, 1, 50), np.linspace(0, 2, 30), 2.0
    mask = np.zeros((2, 50))
    mask[0], mask[1, :30] = 1.0, 1.0
    zeros = jnp.zeros((2, 50, 2))
    demos = Demonstrations(time=jnp.asarray(time), position=zeros, velocity=zeros, acceleration=zeros,
                           mask=jnp.asarray(mask))
    assert int(distinct_sample_times(demos, DMPConfig())) == 78
    check_supported_gaussians(demos, DMPConfig(num_gaussians=78))
    with pytest.raises(ValueError, match="config.num_gaussians: expected K <= 78.*got K = 79"):
        check_supported_gaussians(demos, DMPConfig(num_gaussians=79))
    batch = jax.tree.map(lambda a: jnp.stack([a, a]), demos)
    np.testing.assert_array_equal(distinct_sample_times(batch, DMPConfig()), [78, 78])


def test_rank_of_the_regression_matrix_is_min_of_gaussians_and_distinct_times():
    # the derivation behind the limit: H (N, K), rows the normalised Gaussians h_k(t_j), has rank min(K, n_t)
    times = np.repeat(np.linspace(0.0, 1.0, 8), 2)  # 16 rows, 8 distinct times
    for k, expected in ((5, 5), (8, 8), (12, 8)):
        centres, width = np.linspace(0.0, 1.0, k), 1.0 / k
        g = np.exp(-0.5 * ((times[:, None] - centres) / width) ** 2)
        h = g / g.sum(axis=1, keepdims=True)
        assert np.linalg.matrix_rank(h) == expected


def test_fit_dmp_with_more_gaussians_than_the_data_support():
    t, x = curve(50, dims=3)
    with pytest.raises(ValueError, match=r"config\.num_gaussians: expected K <= 50.*got K = 200"):
        fit_dmp([t], [x], DMPConfig(num_gaussians=200))
    with pytest.raises(ValueError, match=r"config\.num_gaussians: expected K <= 50.*got K = 51"):
        fit_dmp([t], [x], DMPConfig(num_gaussians=51))


def test_fit_dmp_bad_demonstrations():
    t, x = curve(20)
    with pytest.raises(ValueError, match=r"positions\[0\]: expected finite values, got 1 NaN"):
        fit_dmp([t], [np.where(np.arange(20)[:, None] == 3, [np.nan, 0.0], x)])
    with pytest.raises(ValueError, match=r"times\[1\]: expected finite values"):
        fit_dmp([t, np.where(np.arange(20) == 5, np.nan, t)], [x, x])
    with pytest.raises(ValueError, match=r"positions, times: need M >= 1"):
        fit_dmp([], [])
    with pytest.raises(ValueError, match=r"positions\[0\]: expected at least 2 samples, got 0"):
        fit_dmp([t[:0]], [x[:0]])
    with pytest.raises(ValueError, match="positions: every demonstration must be .* same D >= 1"):
        fit_dmp([t, t], [x, np.zeros((20, 3))])
    with pytest.raises(ValueError, match="positions: every demonstration must be .* same D >= 1"):
        fit_dmp([t], [x[:, :0]])
    with pytest.raises(ValueError, match=r"times\[0\]: expected shape \(20,\)"):
        fit_dmp([t[:10]], [x])
    with pytest.raises(TypeError, match="times: expected a sequence"):
        fit_dmp(t, x)  # one demonstration passed without the list
    with pytest.raises(ValueError, match=r"velocities\[0\]: expected shape \(20, 2\)"):
        fit_dmp([t], [x], velocities=[np.zeros((20, 3))])
    with pytest.raises(ValueError, match=r"accelerations\[0\]: expected finite values"):
        fit_dmp([t], [x], velocities=[np.zeros((20, 2))], accelerations=[np.full((20, 2), np.inf)])
    with pytest.raises(TypeError, match="config: expected a DMPConfig"):
        fit_dmp([t], [x], config={"num_gaussians": 5})


@pytest.fixture(scope="module")
def skill():
    """A two-attractor 2-D skill built by hand (no fit, no compilation)."""
    return DMPModel(time_centres=jnp.array([0.0, 1.0]), time_width=jnp.asarray(0.5),
                    attractors=jnp.array([[0.0, 0.0], [1.0, 0.5]]), stiffness=jnp.tile(100.0 * jnp.eye(2), (2, 1, 1)),
                    damping=jnp.tile(20.0 * jnp.eye(2), (2, 1, 1)), alpha=jnp.asarray(4.6), duration=jnp.asarray(1.0))


def test_reproduce_bad_start_and_decision(skill):
    config = RolloutConfig(num_steps=10, dt=0.01)
    with pytest.raises(ValueError, match=r"^start: expected finite values"):
        reproduce(skill, [0.0, np.nan], config)
    with pytest.raises(ValueError, match=r"^start_velocity: expected finite values"):
        reproduce(skill, [0.0, 0.0], config, start_velocity=[np.nan, 0.0])
    with pytest.raises(ValueError, match=r"^start_velocity: expected shape \(2,\)"):
        reproduce(skill, [0.0, 0.0], config, start_velocity=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"^start: expected shape \(2,\)"):
        reproduce(skill, [0.0, 0.0, 0.0], config)
    with pytest.raises(ValueError, match=r"decision: expected a constant or a sequence of shape \(10,\).*\(9,\)"):
        reproduce(skill, [0.0, 0.0], config, decision=np.ones(9))
    with pytest.raises(ValueError, match=r"decision: expected finite values in \[-1, 1\]"):
        reproduce(skill, [0.0, 0.0], config, decision=np.full(10, np.nan))
    with pytest.raises(ValueError, match=r"decision: expected values in \[-1, 1\]"):
        reproduce(skill, [0.0, 0.0], config, decision=1.5)
    with pytest.raises(ValueError, match=r"contact: expected shape \(10,\)"):
        reproduce(skill, [0.0, 0.0], config, contact=np.zeros(9, bool))
    with pytest.raises(ValueError, match=r"model\.time_width: expected values in \(0, inf\)"):
        reproduce(skill.replace(time_width=jnp.asarray(0.0)), [0.0, 0.0], config)
    with pytest.raises(ValueError, match=r"model\.attractors: expected finite values"):
        reproduce(skill.replace(attractors=skill.attractors.at[1, 0].set(jnp.nan)), [0.0, 0.0], config)


def test_exported_rollout_bad_state(skill):
    config = RolloutConfig(num_steps=10, dt=0.01)
    nan_state = RolloutState(position=jnp.array([0.0, jnp.nan]), velocity=jnp.zeros(2), phase=jnp.ones(()),
                             done=jnp.zeros((), bool))
    with pytest.raises(ValueError, match=r"state\.position: expected finite values"):
        rollout(skill, nan_state, config)
    with pytest.raises(ValueError, match=r"state\.phase: expected values in \(0, 1\]"):
        rollout(skill, nan_state.replace(position=jnp.zeros(2), phase=jnp.zeros(())), config)
    with pytest.raises(ValueError, match="^position: expected finite values"):
        dmp_initial_state(skill, jnp.array([jnp.nan, 0.0]))
    with pytest.raises(ValueError, match=r"^velocity: expected shape \(2,\)"):
        dmp_initial_state(skill, jnp.zeros(2), jnp.zeros(3))
    with pytest.raises(ValueError, match=r"decision: expected a constant or a sequence of shape \(10,\)"):
        rollout(skill, dmp_initial_state(skill, jnp.zeros(2)), config, decision=jnp.ones(11))
    with pytest.raises(ValueError, match=r"decision: expected finite values"):
        validate_decision(np.array([0.5, np.nan]), 2)
    with pytest.raises(ValueError, match=r"state\.position: expected shape \(2,\)"):  # shapes also under jit
        jax.jit(lambda p: rollout(skill, nan_state.replace(position=p), config).position)(jnp.zeros(3))


def test_frames_and_metrics_bad_input():
    frame = TargetFrame(position=jnp.zeros(3), yaw=jnp.asarray(0.3))
    with pytest.raises(ValueError, match=r"points: expected shape \(\.\.\., 3\)"):
        points_to_frame(np.zeros((4, 2)), frame)
    with pytest.raises(ValueError, match="points: expected finite values"):
        points_to_frame(np.full((4, 3), np.nan), frame)
    with pytest.raises(ValueError, match="frame.yaw: expected finite values"):
        points_to_frame(np.zeros((4, 3)), frame.replace(yaw=jnp.asarray(jnp.nan)))
    with pytest.raises(ValueError, match=r"frame\.position: expected shape \(3,\)"):
        points_to_frame(np.zeros((4, 3)), frame.replace(position=jnp.zeros(2)))
    with pytest.raises(ValueError, match=r"pose: expected shape \(\.\.\., 8\)"):
        pose8_from_frame(np.zeros((4, 7)), frame)
    with pytest.raises(ValueError, match=r"demonstration: expected shape \(N, 2\)"):
        time_aligned_rmse(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="demonstration: expected finite values"):
        swept_error_area(np.zeros((5, 2)), np.full((5, 2), np.nan))
    with pytest.raises(ValueError, match=r"a: expected shape \(N, N\)"):
        dtw_distance(np.zeros(5), np.zeros((5, 1)))
    with pytest.raises(ValueError, match="reproduction: expected at least one sample"):
        final_point_error(np.zeros((0, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="num_points: expected an integer >= 2"):
        resample(np.zeros((5, 2)), 1)
    with pytest.raises(ValueError, match=r"vehicle_velocity: expected shape \(\.\.\., 3\)"):
        manipulator_command(np.zeros(3), np.zeros(2))
