"""The fused episode's hand-written adjoint (vjax.auv.fused_adjoint, Pallas interpreted on the CPU) equals
jax.grad through the XLA fleet engine to rounding, for every policy kind, with lanes that stop inside
the horizon and lanes that do not, with partial health (from the start and from mid-episode); central
finite differences of the fused forward agree; the generic rollout's adjoint equals jax.grad of the
plain loop for every segment length (ragged included) and for the reverse sweep in parallel segments
(ragged included, several lane blocks); the gradient lowers to two Triton kernels (the forward with its
checkpoints and the serial or the parallel reverse sweep)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv.fused_adjoint import adjoint_rollout, default_checkpoint_every, default_reverse_segments
from vjax.auv.params import cola2_params
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import choose_engine, fleet_episodes
from vjax.policy.task import RecoveryTask

pytestmark = pytest.mark.usefixtures("x64")

HEALTH = (0.8, 0.0, 0.9, 1.0, 0.6)  # partial health on the controlled thrusters (0, 4) and the heave ones
CONTROLLED = (0, 4)
# 20 steps; p_d close enough that strong forward policies stop inside the horizon, weak ones do not
TASKS = {"constant": RecoveryTask(horizon_s=2.0, target_xy=(0.3, 0.05)),
         "time": RecoveryTask(horizon_s=2.0, target_xy=(0.3, 0.05), failure_time_s=0.5),  # fails mid-episode
         "state": RecoveryTask(horizon_s=2.0, target_xy=(0.3, 0.05))}
BIAS = np.array([-1.0, -0.15, -0.8, 0.3])  # per lane: the constant feature's weight (negative: ahead)


@pytest.fixture(scope="module")
def params():
    return cola2_params(jnp.float64)


def thetas_for(policy: FourierPolicy) -> jnp.ndarray:
    noise = 0.1 * jax.random.normal(jax.random.key(3), (len(BIAS), policy.num_parameters), jnp.float64)
    bias = np.zeros((len(BIAS), policy.num_parameters))
    bias[:, 0], bias[:, policy.num_features] = BIAS, 0.9 * BIAS
    return noise + jnp.asarray(bias)


def weighted_outputs(params, policy, task, engine, checkpoint_every=7, reverse_segments=None):
    """sum_p a_p cost_p + b_p final_distance_p as a function of (thetas, health (P, 5), target (P, 2))."""
    a, b = jnp.arange(1.0, 1.0 + len(BIAS)), jnp.linspace(2.0, 0.5, len(BIAS))

    def value(thetas, health, target):
        result = fleet_episodes(params, health, policy, thetas, CONTROLLED, task, target, engine=engine,
                                block_size=8, checkpoint_every=checkpoint_every, reverse_segments=reverse_segments)
        return jnp.sum(a * result.cost + b * result.final_distance), result

    return value


@pytest.fixture(scope="module", params=["constant", "time", "state"])
def gradients(request, params):
    kind = request.param
    policy, task = FourierPolicy(kind=kind, num_outputs=2), TASKS[kind]
    thetas = thetas_for(policy)
    health = jnp.broadcast_to(jnp.asarray(HEALTH), (len(BIAS), 5))
    target = jnp.broadcast_to(jnp.asarray(task.target_xy), (len(BIAS), 2))
    out = {}
    # the fused adjoint recomputing segments of 7 steps (serial reverse sweep), and storing every state with
    # the reverse sweep in 7 parallel segments of 3 steps (20 steps: the last segment 2)
    variants = {"fleet": ("fleet", 7, None), "fused": ("fused", 7, None), "fused parallel": ("fused", 1, 7)}
    for name, (engine, every, segments) in variants.items():
        fn = jax.jit(jax.value_and_grad(weighted_outputs(params, policy, task, engine, every, segments),
                                        argnums=(0, 1, 2), has_aux=True))
        (value, result), grads = fn(thetas, health, target)
        out[name] = (value, result, grads)
    return kind, policy, task, thetas, out


@pytest.mark.parametrize("variant", ["fused", "fused parallel"])
def test_adjoint_equals_the_xla_fleet_gradient(gradients, variant):
    kind, _, _, _, out = gradients
    (value, result, grads), (fused_value, fused_result, fused_grads) = out["fleet"], out[variant]
    reached = np.asarray(result.reached)
    assert reached.any() and not reached.all(), f"{kind}: lanes must stop inside the horizon and not, got {reached}"
    np.testing.assert_array_equal(np.asarray(fused_result.reached), reached)
    np.testing.assert_allclose(fused_value, value, rtol=1e-12)
    for name, fleet_grad, fused_grad in zip(("thetas", "health", "target"), grads, fused_grads):
        scale = float(jnp.max(jnp.abs(fleet_grad)))
        assert scale > 1e-3, f"{kind}: d/d{name} is trivially zero"
        np.testing.assert_allclose(fused_grad, fleet_grad, rtol=1e-9, atol=1e-11 * scale, err_msg=f"{kind}: {name}")
    # the broken thruster (health 0, no command) has zero thrust: its health gets no gradient
    np.testing.assert_allclose(fused_grads[1][:, 1], 0.0, atol=1e-12)


def test_adjoint_matches_central_differences(gradients, params):
    """Central differences of the fused forward (its primal kernel) in every parameter of two lanes,
    one that stops inside the horizon and one that does not (the stop step does not move for h = 1e-6)."""
    kind, policy, task, thetas, out = gradients
    _, result, grads = out["fused"]
    reached = np.asarray(result.reached)
    lanes = [int(np.argmax(reached)), 1]  # lane 1 (weak, unsaturated policy) stops in no kind
    a, b = np.arange(1.0, 1.0 + len(BIAS)), np.linspace(2.0, 0.5, len(BIAS))
    h, d = 1e-6, policy.num_parameters
    rows = [thetas[lane].at[j].add(sign * h) for lane in lanes for j in range(d) for sign in (1.0, -1.0)]
    episodes = jax.jit(lambda th: fleet_episodes(params, HEALTH, policy, th, CONTROLLED, task, engine="fused",
                                                 block_size=8))(jnp.stack(rows))
    assert np.asarray(episodes.reached).reshape(2, -1).all(axis=1).tolist() == [True, False]
    cost = np.asarray(episodes.cost[0::2] - episodes.cost[1::2]) / (2 * h)
    final = np.asarray(episodes.final_distance[0::2] - episodes.final_distance[1::2]) / (2 * h)
    for i, lane in enumerate(lanes):
        expected = a[lane] * cost[i * d:(i + 1) * d] + b[lane] * final[i * d:(i + 1) * d]
        adjoint = np.asarray(grads[0][lane])
        assert np.max(np.abs(adjoint)) > 1e-3
        np.testing.assert_allclose(adjoint, expected, rtol=1e-5, atol=1e-6 * np.max(np.abs(adjoint)),
                                   err_msg=f"{kind}, lane {lane}")


@pytest.mark.parametrize("every, passive, prefetch, segments, lanes", [
    (1, (), True, None, 5), (3, (2,), True, None, 5), (7, (2,), False, None, 5), (1, (2,), False, None, 5),
    (1, (), True, 3, 5), (1, (2,), True, 2, 5), (1, (2,), True, 7, 5), (1, (), True, 9, 5), (1, (2,), True, 3, 20)])
def test_generic_adjoint_equals_grad_of_the_loop(every, passive, prefetch, segments, lanes):
    """A damped oscillator with a stop mask (the carry freezes once x < 0.2) and a running cost: the
    adjoint over 7 steps with segments of 1, 3 (ragged: 3 + 3 + 1) and 7 steps, the running cost stored
    or not (``passive``), the next state loaded ahead or not, and with every state stored the reverse
    sweep in 3 (3 + 3 + 1), 2 (4 + 3), 7 (1 each) and 9 (capped at 7) parallel segments, over 5 lanes (one
    block of 8) and 20 (three blocks), equals jax.grad of the plain loop in both inputs (stiffness and
    damping, per lane)."""
    steps = 7

    def init(inputs):
        zero = jnp.zeros_like(inputs[0])
        return (zero + 1.0, zero, zero, jnp.zeros_like(zero, bool))

    def advance(k, carry, inputs):
        x, v, cost, done = carry
        stiffness, damping = inputs
        v_new = v - 0.3 * (stiffness * x + damping * v * jnp.abs(v))
        x_new = x + 0.3 * v_new
        x_new, v_new = jnp.where(done, x, x_new), jnp.where(done, v, v_new)
        cost = cost + jnp.where(done, 0.0, x_new ** 2 * (1.0 + k.astype(x.dtype)))
        return x_new, v_new, cost, done | (x_new < 0.2)

    def finish(carry, inputs):
        x, v, cost, done = carry
        return [cost + v ** 2, x, done]

    def plain(inputs):
        carry = jax.lax.fori_loop(0, steps, lambda k, c: advance(k, c, inputs), init(inputs))
        return finish(carry, inputs)

    inputs = (jnp.linspace(0.1, 1.5, lanes), jnp.linspace(0.0, 1.0, lanes))  # 5 lanes stop at steps -, 6, 5, 4, 3
    rollout = adjoint_rollout(init, advance, finish, steps, 3, every, block_size=8, interpret=True, passive=passive,
                              prefetch=prefetch, reverse_segments=segments)
    weights = jnp.linspace(1.0, 2.0, lanes)

    def loss(fn):
        return lambda xs: jnp.sum(weights * fn(xs)[0]) + jnp.sum(fn(xs)[1])

    outputs, expected_outputs = rollout(inputs), plain(inputs)
    np.testing.assert_allclose(outputs[0], expected_outputs[0], rtol=1e-14)
    done = np.asarray(expected_outputs[2])
    assert done.any() and not done.all()
    got, expected = jax.grad(loss(rollout))(inputs), jax.grad(loss(plain))(inputs)
    for g, e in zip(got, expected):
        assert np.max(np.abs(e)) > 1e-2
        np.testing.assert_allclose(g, e, rtol=1e-12, atol=1e-14)


def test_checkpoint_settings_and_engine_choice(params):
    assert [default_checkpoint_every(n) for n in (1, 2, 600, 601)] == [1, 2, 25, 25]
    assert [default_reverse_segments(n) for n in (1, 600)] == [1, 25]
    with pytest.raises(ValueError, match="checkpoint_every"):
        adjoint_rollout(lambda x: x, lambda k, c, x: c, lambda c, x: c, 5, 1, checkpoint_every=0)
    for bad in (0, 2.5, True, -1):
        with pytest.raises(ValueError, match="reverse_segments"):
            adjoint_rollout(lambda x: x, lambda k, c, x: c, lambda c, x: c, 5, 1, reverse_segments=bad)
    with pytest.raises(ValueError, match="every state stored"):
        adjoint_rollout(lambda x: x, lambda k, c, x: c, lambda c, x: c, 5, 1, checkpoint_every=2, reverse_segments=2)
    policy = FourierPolicy(kind="constant", num_outputs=2)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="checkpoint_every"):
            fleet_episodes(params, HEALTH, policy, jnp.zeros((2, 2)), CONTROLLED, RecoveryTask(), engine="fused",
                           checkpoint_every=bad)
        with pytest.raises(ValueError, match="reverse_segments"):
            fleet_episodes(params, HEALTH, policy, jnp.zeros((2, 2)), CONTROLLED, RecoveryTask(), engine="fleet",
                           reverse_segments=bad)
    with pytest.raises(ValueError, match="every state stored"):
        fleet_episodes(params, HEALTH, policy, jnp.zeros((2, 2)), CONTROLLED, RecoveryTask(), engine="fused",
                       checkpoint_every=5, reverse_segments=3)
    # gradients no longer force the fleet engine: the fused one has its adjoint
    assert choose_engine("fused", differentiable=True) == "fused"


@pytest.mark.parametrize("segments, policies, parallel", [(1, 50, False), (None, 50, True), (None, 4, False)])
def test_adjoint_lowers_to_triton_for_a_gpu(params, segments, policies, parallel):
    """Without a GPU, lower the gradient for CUDA: the forward-with-checkpoints and the reverse kernel
    (serial), or the parallel sweep (the default for 50 policies on a GPU: its columns, 25 segments x 25
    float carry leaves, are chained in XLA; fewer than 8 lanes keep the serial sweep), must pass Pallas's
    Triton lowering (dynamic row indexing of the checkpoint and segment buffers, a 3-D grid)."""
    policy = FourierPolicy(kind="state", num_outputs=2)
    cuda_params = cola2_params(jnp.float32)
    grad = jax.jit(jax.grad(lambda th: fleet_episodes(cuda_params, jnp.array(HEALTH, jnp.float32), policy, th,
                                                      CONTROLLED, RecoveryTask(), engine="fused", interpret=False,
                                                      reverse_segments=segments).cost.sum()))
    text = grad.trace(jnp.zeros((policies, policy.num_parameters), jnp.float32)).lower(
        lowering_platforms=("cuda",)).as_text()
    assert text.count("custom_call @__gpu$xla.gpu.triton") == 2
    assert bool(re.search(r"tensor<25x25x64x\d+xf32>", text)) == parallel


@pytest.mark.parametrize("segments", [None, 3])
def test_vmapped_gradient_as_gd_bptt_runs_it(params, segments):
    """GD-BPTT's form: value_and_grad of a one-policy objective, vmapped over repeats (the batched
    Pallas kernels, a grid dimension more), equals the fleet engine's; serial and parallel reverse sweep."""
    policy, task = FourierPolicy(kind="constant", num_outputs=2), RecoveryTask(horizon_s=1.0, target_xy=(0.3, 0.05))
    thetas = jnp.array([[-0.7, -0.6], [0.2, -0.4], [-0.1, 0.5]])

    def per_repeat(engine):
        objective = lambda x: fleet_episodes(params, HEALTH, policy, x[None], CONTROLLED, task,  # noqa: E731
                                             engine=engine, block_size=8,
                                             reverse_segments=segments if engine == "fused" else None).cost[0]
        return jax.jit(jax.vmap(jax.value_and_grad(objective)))

    (value, grad), (fused_value, fused_grad) = per_repeat("fleet")(thetas), per_repeat("fused")(thetas)
    assert float(jnp.min(jnp.abs(grad))) > 1e-3
    np.testing.assert_allclose(fused_value, value, rtol=1e-12)
    np.testing.assert_allclose(fused_grad, grad, rtol=1e-9, atol=1e-12)
