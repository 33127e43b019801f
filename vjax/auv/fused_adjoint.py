"""Exact gradients of a fused (Pallas) rollout: the discrete adjoint of a lane step, run in reverse in
a second kernel, recomputing each segment from a checkpoint (Griewank & Walther, "Evaluating
Derivatives", 2nd ed. 2008, ch. 12: checkpointing; the reverse sweep of ch. 3 applied to the loop).

A rollout here is ``carry = init(inputs)``; ``carry = advance(k, carry, inputs)`` for ``k = 0..T-1``;
``outputs = finish(carry, inputs)``, every quantity a pytree of lanes (arrays of one shape ``(block,)``,
elementwise across lanes: one lane, one vehicle or episode). :func:`adjoint_rollout` returns it as a
``jax.custom_vjp`` over ``(N,)`` input arrays:

* the primal is :func:`vjax.auv.fused.elementwise_rollout` (one kernel, everything in registers);
* the forward pass of a gradient is the same kernel that also writes the carry every ``k`` steps (and
  the final carry) to a checkpoint buffer ``(rows, N)`` in device memory, ``rows`` = (T/k + 1) * C
  rounded up to a power of two (Triton's block shapes), C the number of carry leaves;
* the backward kernel pulls the outputs' cotangents back through ``finish``, then for each segment, last
  first, recomputes its ``k`` states from the checkpoint (into a per-lane segment buffer in device
  memory: a kernel cannot index registers dynamically) and pulls the cotangent back step by step with
  ``jax.vjp`` of ``advance`` (elementwise ops differentiate into elementwise ops, which Pallas lowers),
  accumulating the inputs' cotangents. The cost: one forward, one recomputation and one vjp sweep.

Non-float carry leaves (a ``done`` mask) are stored as 0/1 and held constant by the vjp: the gradient of
a masked sum is the masked sum of gradients, exactly what ``jax.grad`` of the XLA loop computes. The
recomputed states equal the forward's (same code, same inputs), so the masks agree too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pallas_triton

from vjax.auv.fused import default_interpret, elementwise_rollout, pad_lanes


STORE_ALL_BYTES = 1 << 28  # 256 MiB: below this the forward stores every state (k = 1)


def default_checkpoint_every(num_steps: int) -> int:
    """ceil(sqrt(T)): about sqrt(T) checkpoints and a segment buffer of about sqrt(T) states."""
    return max(1, math.isqrt(num_steps - 1) + 1) if num_steps > 1 else 1


def _pow2(n: int) -> int:
    return 1 << max(0, (n - 1).bit_length())


def _is_float(x) -> bool:
    return jnp.issubdtype(x.dtype, jnp.floating)


def _compiler_kwargs(block: int, interpret: bool) -> dict:
    if interpret:
        return {}
    return {"compiler_params": pallas_triton.CompilerParams(num_warps=max(1, min(4, block // 32)), num_stages=1)}


def adjoint_rollout(init: Callable, advance: Callable, finish: Callable, num_steps: int, num_outputs: int,
                    checkpoint_every: int | None = None, block_size: int | None = None,
                    interpret: bool | None = None) -> Callable:
    """A differentiable fused rollout: ``rollout(inputs) -> outputs`` for a tuple of ``(N,)`` arrays of
    one float dtype, returning ``num_outputs`` ``(N,)`` arrays of that dtype (non-float outputs of
    ``finish`` are cast to it; their cotangents are ignored: they are piecewise constant).

    Args:
      init: ``init(inputs: list) -> carry`` (a pytree of lanes).
      advance: ``advance(k, carry, inputs) -> carry``, ``k`` an int32 scalar (the step).
      finish: ``finish(carry, inputs) -> list`` of ``num_outputs`` lanes.
      num_steps: T >= 1.
      checkpoint_every: k, the segment length; k = 1 stores every state (no recomputation), k = T only
        the initial one. Default: 1 while the stored states take at most :data:`STORE_ALL_BYTES`
        (50 policies over 600 steps: 4 MiB), else :func:`default_checkpoint_every` (about sqrt(T)). On an
        H100 (50 policies, 600 steps, state policy, float32) k = 1 gave 5.4 ms per gradient (3.2 x the
        forward), k = 25 6.7 ms (3.9 x).
      block_size, interpret: as :func:`vjax.auv.fused.elementwise_rollout`.
    """
    num_steps = int(num_steps)
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    if checkpoint_every is not None and int(checkpoint_every) < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    interpret = default_interpret() if interpret is None else interpret

    def plan(padded: int, count: int, itemsize: int) -> tuple[int, int, bool]:
        """(k, segments, ragged): by default every state is stored (k = 1: no recomputation, the
        fastest backward) while that buffer stays under STORE_ALL_BYTES, else k = ceil(sqrt(T))."""
        if checkpoint_every is not None:
            every = int(checkpoint_every)
        elif _pow2((num_steps + 1) * count) * padded * itemsize <= STORE_ALL_BYTES:
            every = 1
        else:
            every = default_checkpoint_every(num_steps)
        every = min(every, num_steps)
        segments = -(-num_steps // every)
        return every, segments, segments * every != num_steps

    def masked_step(k, carry, inputs, ragged):
        new = advance(k, carry, inputs)
        if not ragged:
            return new
        return jax.tree.map(lambda a, b: jnp.where(k < num_steps, a, b), new, carry)

    def layout(inputs):
        """The padded inputs, the block and the carry's structure and leaf count."""
        inputs, size, block, padded = pad_lanes(inputs, block_size)
        shapes = jax.eval_shape(lambda xs: init(list(xs)), inputs)
        leaves, tree = jax.tree.flatten(shapes)
        return inputs, size, block, padded, tree, leaves

    def store(ref, row, value):
        ref[row, :] = value.astype(ref.dtype)

    def load(ref, row, like):
        value = ref[row, :]
        return value > 0.5 if like.dtype == jnp.bool_ else value.astype(like.dtype)

    def forward_with_checkpoints(inputs):
        inputs, size, block, padded, tree, leaves = layout(inputs)
        count, dtype = len(leaves), inputs[0].dtype
        every, segments, ragged = plan(padded, count, dtype.itemsize)
        rows = _pow2((segments + 1) * count)

        def kernel(*refs):
            in_refs, out_refs, ck_ref = refs[:len(inputs)], refs[len(inputs):-1], refs[-1]
            values = [r[...] for r in in_refs]
            carry = init(values)

            def segment(s, carry):
                for c, leaf in enumerate(jax.tree.leaves(carry)):
                    store(ck_ref, s * count + c, leaf)
                return jax.lax.fori_loop(0, every, lambda j, x: masked_step(s * every + j, x, values, ragged),
                                         carry)

            carry = jax.lax.fori_loop(0, segments, segment, carry)
            for c, leaf in enumerate(jax.tree.leaves(carry)):
                store(ck_ref, segments * count + c, leaf)
            outputs = finish(carry, values)
            if len(outputs) != num_outputs:
                raise ValueError(f"finish returned {len(outputs)} outputs, expected {num_outputs}")
            for r, value in zip(out_refs, outputs):
                r[...] = value.astype(r.dtype)

        spec = pl.BlockSpec((block,), lambda i: (i,))
        out = pl.pallas_call(
            kernel,
            out_shape=[jax.ShapeDtypeStruct((padded,), dtype)] * num_outputs
            + [jax.ShapeDtypeStruct((rows, padded), dtype)],
            grid=(padded // block,),
            in_specs=[spec] * len(inputs),
            out_specs=[spec] * num_outputs + [pl.BlockSpec((rows, block), lambda i: (0, i))],
            interpret=interpret,
            **_compiler_kwargs(block, interpret),
        )(*inputs)
        return [x[:size] for x in out[:-1]], out[-1]

    def backward(inputs, checkpoints, cotangents):
        inputs, size, block, padded, tree, leaves = layout(inputs)
        count, dtype, n_in = len(leaves), inputs[0].dtype, len(inputs)
        every, segments, ragged = plan(padded, count, dtype.itemsize)
        seg_rows = _pow2(every * count)
        cotangents = [jnp.pad(jnp.asarray(g, dtype), (0, padded - size)) for g in cotangents]
        floats = [i for i, leaf in enumerate(leaves) if jnp.issubdtype(leaf.dtype, jnp.floating)]

        def split(carry_leaves):
            return [carry_leaves[i] for i in floats]

        def merge(float_leaves, carry_leaves):
            out = list(carry_leaves)
            for i, value in zip(floats, float_leaves):
                out[i] = value
            return out

        def read_carry(ref, base):
            return [load(ref, base + c, leaf) for c, leaf in enumerate(leaves)]

        def kernel(*refs):
            in_refs = refs[:n_in]
            ck_ref = refs[n_in]
            g_refs = refs[n_in + 1:n_in + 1 + num_outputs]
            out_refs = refs[n_in + 1 + num_outputs:-1]
            seg_ref = refs[-1]
            values = [r[...] for r in in_refs]
            g_out = [r[...] for r in g_refs]

            final = read_carry(ck_ref, segments * count)

            def finish_floats(float_leaves, xs):
                outputs = finish(jax.tree.unflatten(tree, merge(float_leaves, final)), xs)
                return [o for o in outputs if _is_float(o)]

            shape_outputs = finish(jax.tree.unflatten(tree, final), values)
            g_float = [g for g, o in zip(g_out, shape_outputs) if _is_float(o)]
            _, pull = jax.vjp(finish_floats, split(final), values)
            g_carry, g_inputs = pull([g.astype(dtype) for g in g_float])

            def reverse_segment(i, state):
                g_carry, g_inputs = state
                s = segments - 1 - i
                start = read_carry(ck_ref, s * count)

                def recompute(j, carry_leaves):
                    for c, leaf in enumerate(carry_leaves):
                        store(seg_ref, j * count + c, leaf)
                    new = masked_step(s * every + j, jax.tree.unflatten(tree, carry_leaves), values, ragged)
                    return jax.tree.leaves(new)

                # states 0 .. k-1 of the segment (the step out of its last state is not needed)
                last = jax.lax.fori_loop(0, every - 1, recompute, start)
                for c, leaf in enumerate(last):
                    store(seg_ref, (every - 1) * count + c, leaf)

                def pull_back(jj, state):
                    g_carry, g_inputs = state
                    j = every - 1 - jj
                    k = s * every + j
                    before = read_carry(seg_ref, j * count)

                    def step_floats(float_leaves, xs):
                        new = masked_step(k, jax.tree.unflatten(tree, merge(float_leaves, before)), xs, ragged)
                        return split(jax.tree.leaves(new))

                    _, pull = jax.vjp(step_floats, split(before), values)
                    g_prev, g_step = pull(g_carry)
                    return list(g_prev), [a + b for a, b in zip(g_inputs, g_step)]

                return jax.lax.fori_loop(0, every, pull_back, (g_carry, g_inputs))

            g_carry, g_inputs = jax.lax.fori_loop(0, segments, reverse_segment, (list(g_carry), list(g_inputs)))

            def init_floats(xs):
                return split(jax.tree.leaves(init(xs)))

            _, pull = jax.vjp(init_floats, values)
            (g_init,) = pull(g_carry)
            for r, a, b in zip(out_refs, g_inputs, g_init):
                r[...] = (a + b).astype(r.dtype)

        spec = pl.BlockSpec((block,), lambda i: (i,))
        out = pl.pallas_call(
            kernel,
            out_shape=[jax.ShapeDtypeStruct((padded,), dtype)] * n_in
            + [jax.ShapeDtypeStruct((seg_rows, padded), dtype)],
            grid=(padded // block,),
            in_specs=[spec] * n_in + [pl.BlockSpec((checkpoints.shape[0], block), lambda i: (0, i))]
            + [spec] * num_outputs,
            out_specs=[spec] * n_in + [pl.BlockSpec((seg_rows, block), lambda i: (0, i))],
            interpret=interpret,
            **_compiler_kwargs(block, interpret),
        )(*inputs, checkpoints, *cotangents)
        return [x[:size] for x in out[:-1]]

    def body(values):
        carry = jax.lax.fori_loop(0, num_steps, lambda k, c: advance(k, c, values), init(values))
        return finish(carry, values)

    @jax.custom_vjp
    def rollout(inputs: Sequence[jax.Array]):
        return tuple(elementwise_rollout(body, list(inputs), num_outputs, block_size, interpret))

    def rollout_fwd(inputs):
        outputs, checkpoints = forward_with_checkpoints(list(inputs))
        return tuple(outputs), (tuple(inputs), checkpoints)

    def rollout_bwd(residuals, cotangents):
        inputs, checkpoints = residuals
        grads = backward(list(inputs), checkpoints, list(cotangents))
        return (tuple(g.astype(x.dtype) for g, x in zip(grads, inputs)),)

    rollout.defvjp(rollout_fwd, rollout_bwd)
    return rollout
