"""RK4 in component form (vjax.auv.fleet.make_component_step(integrator="rk4")) equals the matrix form's
RK4 (vjax.auv.integrators.rk4_step) to rounding, with and without a current; the fused (Pallas,
interpreted) RK4 rollout equals the XLA one; its hand-written adjoint (vjax.auv.fused_adjoint) matches
central differences (CI) and equals jax.grad of the XLA rollout (VJAX_SLOW_TESTS=1); the Euler path is
unchanged; the RK4 kernel lowers to Triton. The recovery episode with task.integrator = "rk4" runs in
every engine and agrees with the matrix form's; its fused adjoint equals jax.grad through the fleet
engine (VJAX_SLOW_TESTS=1: it compiles two RK4 episode gradients)."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv import fossen, integrators
from vjax.auv.fleet import make_component_step, make_fleet_step, simulate_fleet
from vjax.auv.fused import simulate_fleet_fused
from vjax.auv.fused_adjoint import adjoint_rollout
from vjax.auv.params import cola2_params

pytestmark = pytest.mark.usefixtures("x64")

DT, N = 0.1, 9


@pytest.fixture(scope="module")
def params():
    return cola2_params(jnp.float64).replace(cog_m=jnp.array([0.0, 0.01, 0.02]))


@pytest.fixture(scope="module")
def fleet():
    keys = jax.random.split(jax.random.key(4), 5)
    eta = 0.3 * jax.random.normal(keys[0], (6, N), jnp.float64)
    nu = 0.3 * jax.random.normal(keys[1], (6, N), jnp.float64)
    thrust = 50 * jax.random.uniform(keys[2], (5, N), jnp.float64, -1, 1)
    command = 80 * jax.random.uniform(keys[3], (5, N), jnp.float64, -1.5, 1.5)  # some beyond saturation
    health = jax.random.uniform(keys[4], (5, N), jnp.float64)
    return eta, nu, thrust, command, health


def matrix_rk4(params, current):
    inverse = fossen.mass_inverse(params)
    current = None if current is None else jnp.asarray(current, jnp.float64)

    def one(eta, nu, thrust, command, health):
        state = integrators.VehicleState(eta=eta, nu=nu, thrust=thrust)
        new = integrators.rk4_step(params, state, command, health, DT, current, inverse)
        return new.eta, new.nu, new.thrust

    return jax.vmap(one, in_axes=1, out_axes=1)


@pytest.mark.parametrize("current", [None, (0.3, 0.5, -0.1)], ids=["still", "current"])
def test_component_rk4_step_equals_the_matrix_form(params, fleet, current):
    got = make_fleet_step(params, DT, current, integrator="rk4")(*fleet)
    expected = matrix_rk4(params, current)(*fleet)
    for a, b in zip(got, expected):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    # and it is not the Euler step (which would differ at O(dt^2))
    euler = make_fleet_step(params, DT, current)(*fleet)
    assert float(jnp.max(jnp.abs(euler[1] - got[1]))) > 1e-4


def test_twenty_rk4_steps_equal_the_matrix_scan_and_the_fused_kernel(params, fleet):
    eta, nu, thrust, command, health = fleet
    steps = 20
    xla = simulate_fleet(params, eta, nu, thrust, command, health, DT, steps, integrator="rk4")
    step = matrix_rk4(params, None)
    state = (eta, nu, thrust)
    for _ in range(steps):
        state = step(*state, command, health)
    fused = simulate_fleet_fused(params, eta, nu, thrust, command, health, DT, steps, block_size=8,
                                 integrator="rk4")
    for a, b, c in zip(xla, state, fused):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(c, a, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="about 160 s in Pallas interpret mode on 2 CPU cores; VJAX_SLOW_TESTS=1 runs it")
def test_fused_rk4_adjoint_equals_grad_of_the_xla_rollout(params, fleet):
    """d(final pose and velocity terms)/d(command, health, initial state) through 6 RK4 steps: the
    adjoint rollout (segments of 4: ragged) equals jax.grad of the XLA loop."""
    eta, nu, thrust, command, health = fleet
    step = make_component_step(params, DT, integrator="rk4")
    steps = 6

    def init(inputs):
        return list(inputs[10:])

    def advance(k, carry, inputs):
        e, v, f = step(carry[:6], carry[6:12], carry[12:], inputs[:5], inputs[5:10])
        return e + v + f

    def finish(carry, inputs):
        return [carry[0] + 2 * carry[1] + carry[5], carry[6] * carry[7] + 1e-3 * carry[12]]

    def plain(inputs):
        return finish(jax.lax.fori_loop(0, steps, lambda k, c: advance(k, c, inputs), init(inputs)), inputs)

    rollout = adjoint_rollout(init, advance, finish, steps, 2, checkpoint_every=4, block_size=8, interpret=True)
    inputs = tuple(command) + tuple(health) + tuple(eta) + tuple(nu) + tuple(thrust)

    def loss(fn):
        return lambda xs: jnp.sum(jnp.stack(fn(xs)) * jnp.array([[1.0], [3.0]]))

    np.testing.assert_allclose(jnp.stack(rollout(inputs)), jnp.stack(plain(inputs)), rtol=1e-12, atol=1e-12)
    got, expected = jax.grad(loss(rollout))(inputs), jax.grad(loss(plain))(inputs)
    scale = max(float(jnp.max(jnp.abs(e))) for e in expected)
    assert scale > 1e-3 and float(jnp.max(jnp.abs(expected[0]))) > 0  # commands matter
    for g, e in zip(got, expected):
        np.testing.assert_allclose(g, e, rtol=1e-9, atol=1e-12 * scale)


def test_fused_rk4_adjoint_matches_central_differences(params, fleet):
    """The CI-sized RK4 adjoint check (float64, interpreted, a few tens of CPU seconds, mostly
    compiling): d(final pose and velocity terms)/d(command) through 2 RK4 steps of 2 vehicles, every
    state stored (k = 1) and only the commands differentiated (the other inputs carry no tangent),
    equals central differences of the plain XLA loop (h = 1e-4 N on commands of tens of N)."""
    eta, nu, thrust, command, health = (x[:, :2] for x in fleet)
    step = make_component_step(params, DT, integrator="rk4")
    steps = 2

    def init(inputs):
        return list(inputs[10:])

    def advance(k, carry, inputs):
        e, v, f = step(carry[:6], carry[6:12], carry[12:], inputs[:5], inputs[5:10])
        return e + v + f

    def finish(carry, inputs):
        return [carry[0] + 2 * carry[1] + carry[5], carry[6] * carry[7] + 1e-3 * carry[12]]

    def plain(inputs):
        return finish(jax.lax.fori_loop(0, steps, lambda k, c: advance(k, c, inputs), init(inputs)), inputs)

    rollout = adjoint_rollout(init, advance, finish, steps, 2, checkpoint_every=1, block_size=2, interpret=True)
    rest = tuple(health) + tuple(eta) + tuple(nu) + tuple(thrust)
    weights = jnp.array([[1.0], [3.0]])

    def loss(fn):
        return lambda c: jnp.sum(jnp.stack(fn(tuple(c) + rest)) * weights)

    got = jax.jit(jax.grad(loss(rollout)))(command)
    h = 1e-4
    bumps = jnp.stack([command.at[i].add(sign * h) for i in range(5) for sign in (1.0, -1.0)])
    per_vehicle = jax.jit(jax.vmap(lambda c: jnp.stack(plain(tuple(c) + rest)) * weights))(bumps).sum(1)  # (10, 2)
    expected = (per_vehicle[0::2] - per_vehicle[1::2]) / (2 * h)  # (5 commands, 2 vehicles)
    scale = float(jnp.max(jnp.abs(expected)))
    assert scale > 1e-4 and float(jnp.min(jnp.max(jnp.abs(expected), axis=1))) > 0  # every command matters
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7 * scale)


def test_unknown_integrator_is_refused(params):
    with pytest.raises(ValueError, match="integrator"):
        make_component_step(params, DT, integrator="euler")


def test_rk4_kernel_lowers_to_triton_for_a_gpu():
    params = cola2_params(jnp.float32)
    eta, nu, thrust = jnp.zeros((6, 40)), jnp.zeros((6, 40)), jnp.zeros((5, 40))
    command, health = jnp.ones((5, 40)), jnp.ones((5, 40))
    rollout = jax.jit(lambda *a: simulate_fleet_fused(params, *a, 0.05, 10, interpret=False, integrator="rk4"))
    text = rollout.trace(eta, nu, thrust, command, health).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("custom_call @__gpu$xla.gpu.triton") == 1


def test_rk4_adjoint_kernels_lower_to_triton_for_a_gpu():
    """The gradient of a fused RK4 rollout (the forward kernel with checkpoints and the reverse kernel
    with jax.vjp of the RK4 lane step) passes Pallas's Triton lowering."""
    params = cola2_params(jnp.float32)
    step = make_component_step(params, 0.05, integrator="rk4")

    def advance(k, carry, inputs):
        e, v, f = step(carry[:6], carry[6:12], carry[12:], inputs[:5], inputs[5:10])
        return e + v + f

    rollout = adjoint_rollout(lambda xs: list(xs[10:]), advance, lambda c, xs: [c[0] + c[1]], 30, 1,
                              interpret=False)
    grad = jax.jit(jax.grad(lambda xs: jnp.sum(rollout(xs)[0])))
    inputs = tuple(jnp.ones(40) for _ in range(27))
    text = grad.trace(inputs).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("custom_call @__gpu$xla.gpu.triton") == 2


# ------------------------------------------------------------------ the recovery episode with RK4 (issue 13)

RK4_HEALTH = (0.8, 0.0, 0.9, 1.0, 0.6)


@pytest.fixture(scope="module")
def rk4_task():
    """1 s (10 RK4 steps), a failure at 0.3 s, p_d close enough that the strong lane stops inside it."""
    from vjax.policy.task import RecoveryTask

    return RecoveryTask(horizon_s=1.0, target_xy=(0.25, 0.0), failure_time_s=0.3, integrator="rk4")


@pytest.fixture(scope="module")
def rk4_policy():
    from vjax.policy.fourier import FourierPolicy

    return FourierPolicy(kind="time", num_outputs=2, horizon_s=1.0)


RK4_THETAS = np.array([[-1.0, 0.2, -0.1, 0.05, -0.9, -0.3, 0.1, 0.0],   # strong forward: stops
                       [-0.2, 0.1, 0.05, 0.0, 0.3, 0.2, -0.1, 0.05]])  # weak: does not


def test_rk4_recovery_episode_in_every_engine(rk4_task, rk4_policy):
    """The fleet (XLA) and fused (Pallas) recovery episodes with task.integrator = "rk4" equal the matrix
    form's RK4 episode (vjax.auv.integrators.rk4_step) to rounding, one lane stopping inside the horizon
    and one not, and differ from the Euler episode."""
    import dataclasses

    from vjax.policy.recovery_fleet import fleet_episodes

    params = cola2_params(jnp.float64)
    thetas = jnp.asarray(RK4_THETAS)
    run = {engine: fleet_episodes(params, RK4_HEALTH, rk4_policy, thetas, (0, 4), rk4_task, engine=engine,
                                  block_size=2) for engine in ("matrix", "fleet", "fused")}
    reached = np.asarray(run["matrix"].reached)
    assert reached.tolist() == [True, False]
    for engine in ("fleet", "fused"):
        for field in ("cost", "final_distance", "end_time"):
            np.testing.assert_allclose(getattr(run[engine], field), getattr(run["matrix"], field), rtol=1e-11,
                                       err_msg=f"{engine}: {field}")
        np.testing.assert_array_equal(run[engine].reached, reached)
    euler = fleet_episodes(params, RK4_HEALTH, rk4_policy, thetas, (0, 4),
                           dataclasses.replace(rk4_task, integrator="semi_implicit_euler"), engine="fleet")
    assert float(jnp.max(jnp.abs(euler.final_distance - run["matrix"].final_distance))) > 1e-5


@pytest.mark.skipif(os.environ.get("VJAX_SLOW_TESTS") != "1",
                    reason="about 2 CPU minutes per case (compiling the RK4 episode's gradients); "
                           "VJAX_SLOW_TESTS=1 runs it")
@pytest.mark.parametrize("every", [1, 4])
def test_rk4_recovery_adjoint_equals_the_fleet_gradient(rk4_task, rk4_policy, every):
    """The fused RK4 episode's hand-written adjoint (every state stored, k = 1; or segments of 4 steps,
    ragged 4 + 4 + 2) equals jax.grad through the XLA fleet RK4 episode in the policy, the health and
    the target, over 2 lanes (one stops inside the horizon). Passed on the CPU (float64, interpreted)."""
    from vjax.policy.recovery_fleet import fleet_episodes

    params = cola2_params(jnp.float64)
    weights = jnp.array([1.0, 2.5])

    def value(engine):
        def fn(thetas, health, target):
            result = fleet_episodes(params, health, rk4_policy, thetas, (0, 4), rk4_task, target, engine=engine,
                                    block_size=2, checkpoint_every=every)
            return jnp.sum(weights * (result.cost + result.final_distance))

        return jax.jit(jax.grad(fn, argnums=(0, 1, 2)))

    args = (jnp.asarray(RK4_THETAS), jnp.broadcast_to(jnp.asarray(RK4_HEALTH), (2, 5)),
            jnp.broadcast_to(jnp.asarray(rk4_task.target_xy), (2, 2)))
    fleet, fused = value("fleet")(*args), value("fused")(*args)
    for name, a, b in zip(("thetas", "health", "target"), fused, fleet):
        scale = float(jnp.max(jnp.abs(b)))
        assert scale > 1e-3, f"d/d{name} is trivially zero"
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * scale, err_msg=name)
