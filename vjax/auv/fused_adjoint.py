"""Exact gradients of a fused (Pallas) rollout: the discrete adjoint of a lane step, run in reverse in
a second kernel, recomputing each segment from a checkpoint (Griewank & Walther, "Evaluating
Derivatives", 2nd ed. 2008, ch. 12: checkpointing; the reverse sweep of ch. 3 applied to the loop).

A rollout here is ``carry = init(inputs)``; ``carry = advance(k, carry, inputs)`` for ``k = 0..T-1``;
``outputs = finish(carry, inputs)``, every quantity a pytree of lanes (arrays of one shape ``(block,)``,
elementwise across lanes: one lane, one vehicle or episode). :func:`adjoint_rollout` returns it as a
``jax.custom_vjp`` over ``(N,)`` input arrays:

* the primal is :func:`vjax.auv.fused.elementwise_rollout` (one kernel, everything in registers);
* the forward pass of a gradient is the same kernel that also writes the carry every ``k`` steps (and
  the final carry) to a checkpoint buffer ``(rows, N)`` in device memory, ``rows`` = (T/k) * C' + C
  rounded up to a power of two (Triton's block shapes), C the number of carry leaves and C' those
  stored at a checkpoint (all but the ``passive`` ones);
* the backward kernel pulls the outputs' cotangents back through ``finish``, then for each segment, last
  first, recomputes its states from the checkpoint (into a per-lane segment buffer in device memory: a
  kernel cannot index registers dynamically; the segment's last state stays in registers) and pulls
  the cotangent back step by step with ``jax.vjp`` of ``advance`` (elementwise ops differentiate into
  elementwise ops, which Pallas lowers), accumulating the inputs' cotangents. With ``k = 1`` there is
  no recomputation and no segment buffer: the reverse loop reads each state straight from the
  checkpoint buffer. Either way the state of the next reverse step is loaded one step ahead (its load
  is in flight while the current step's vjp computes). The cost: one forward, one recomputation
  (``k > 1``) and one vjp sweep.
* only the inputs that carry a tangent are differentiated (``custom_vjp`` with symbolic zeros): GD on
  the policy alone does not pay for the health's and the target's cotangents.

Non-float carry leaves (a ``done`` mask) are stored as 0/1 and held constant by the vjp: the gradient of
a masked sum is the masked sum of gradients, exactly what ``jax.grad`` of the XLA loop computes. The
recomputed states equal the forward's (same code, same inputs), so the masks agree too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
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


def check_checkpoint_every(checkpoint_every) -> int | None:
    """``checkpoint_every`` must be None (the default plan) or an int >= 1; returns it."""
    if checkpoint_every is not None and (isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int)
                                         or checkpoint_every < 1):
        raise ValueError(f"checkpoint_every must be None or an integer >= 1 (steps per adjoint segment), "
                         f"got {checkpoint_every!r}")
    return checkpoint_every


def adjoint_rollout(init: Callable, advance: Callable, finish: Callable, num_steps: int, num_outputs: int,
                    checkpoint_every: int | None = None, block_size: int | None = None,
                    interpret: bool | None = None, passive: Sequence[int] = (), prefetch: bool = True) -> Callable:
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
        H100 (50 policies, 600 steps, state policy, float32, before the one-step-ahead loads) k = 1 gave
        5.4 ms per gradient (3.2 x the forward), k = 25 6.7 ms (3.9 x).
      block_size, interpret: as :func:`vjax.auv.fused.elementwise_rollout`.
      passive: indices (into ``jax.tree.leaves`` of the carry) of leaves whose value neither reaches
        another leaf nor changes any derivative of ``advance`` (a running sum ``c + f(x)``, a value
        latched by ``where(mask, new, old)``): they are not stored at the checkpoints (the final carry
        is stored whole, for ``finish``) and are zero in the reverse sweep. Declaring a leaf passive
        that is not gives wrong gradients: the tests compare with ``jax.grad``.
      prefetch: load the state of the next reverse step one step ahead (off: load it when it is used).
    """
    num_steps = int(num_steps)
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    if checkpoint_every is not None and int(checkpoint_every) < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    passive = tuple(sorted({int(i) for i in passive}))
    interpret = default_interpret() if interpret is None else interpret

    def plan(padded: int, stored: int, count: int, itemsize: int) -> tuple[int, int, bool]:
        """(k, segments, ragged): by default every state is stored (k = 1: no recomputation, the
        fastest backward) while that buffer stays under STORE_ALL_BYTES, else k = ceil(sqrt(T))."""
        if checkpoint_every is not None:
            every = int(checkpoint_every)
        elif _pow2(num_steps * stored + count) * padded * itemsize <= STORE_ALL_BYTES:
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
        """The padded inputs, the block, the carry's structure and leaves, and the stored leaves."""
        inputs, size, block, padded = pad_lanes(inputs, block_size)
        shapes = jax.eval_shape(lambda xs: init(list(xs)), inputs)
        leaves, tree = jax.tree.flatten(shapes)
        if passive and passive[-1] >= len(leaves):
            raise ValueError(f"passive leaf indices must be < {len(leaves)} (the carry's leaves), got {passive}")
        stored = [c for c in range(len(leaves)) if c not in passive]
        return inputs, size, block, padded, tree, leaves, stored

    def store(ref, row, value):
        ref[row, :] = value.astype(ref.dtype)

    def load(ref, row, like):
        value = ref[row, :]
        return value > 0.5 if like.dtype == jnp.bool_ else value.astype(like.dtype)

    def forward_with_checkpoints(inputs):
        inputs, size, block, padded, tree, leaves, stored = layout(inputs)
        count, dtype = len(leaves), inputs[0].dtype
        every, segments, ragged = plan(padded, len(stored), count, dtype.itemsize)
        rows = _pow2(segments * len(stored) + count)

        def kernel(*refs):
            in_refs, out_refs, ck_ref = refs[:len(inputs)], refs[len(inputs):-1], refs[-1]
            values = [r[...] for r in in_refs]
            carry = init(values)

            def segment(s, carry):
                carry_leaves = jax.tree.leaves(carry)
                for row, c in enumerate(stored):
                    store(ck_ref, s * len(stored) + row, carry_leaves[c])
                return jax.lax.fori_loop(0, every, lambda j, x: masked_step(s * every + j, x, values, ragged),
                                         carry)

            carry = jax.lax.fori_loop(0, segments, segment, carry)
            for c, leaf in enumerate(jax.tree.leaves(carry)):
                store(ck_ref, segments * len(stored) + c, leaf)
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

    def backward(inputs, checkpoints, cotangents, wanted):
        """The inputs' cotangents (``None`` where not ``wanted``) from the outputs' ``cotangents``."""
        inputs, size, block, padded, tree, leaves, stored = layout(inputs)
        count, dtype, n_in = len(leaves), inputs[0].dtype, len(inputs)
        every, segments, ragged = plan(padded, len(stored), count, dtype.itemsize)
        seg_rows = _pow2((every - 1) * len(stored)) if every > 1 else 0
        cotangents = [jnp.pad(jnp.asarray(g, dtype), (0, padded - size)) for g in cotangents]
        floats = [i for i, leaf in enumerate(leaves) if jnp.issubdtype(leaf.dtype, jnp.floating)]
        active = [i for i in range(n_in) if wanted[i]]

        def split(carry_leaves):
            return [carry_leaves[i] for i in floats]

        def merge(float_leaves, carry_leaves):
            out = list(carry_leaves)
            for i, value in zip(floats, float_leaves):
                out[i] = value
            return out

        def with_active(values, active_values):
            out = list(values)
            for i, value in zip(active, active_values):
                out[i] = value
            return out

        def read_carry(ref, base, like):
            """A stored carry (the ``stored`` leaves from rows ``base ...``; passive ones zero)."""
            out = [jnp.zeros_like(leaf) for leaf in like]
            for row, c in enumerate(stored):
                out[c] = load(ref, base + row, like[c])
            return out

        def kernel(*refs):
            in_refs = refs[:n_in]
            ck_ref = refs[n_in]
            g_refs = refs[n_in + 1:n_in + 1 + num_outputs]
            out_refs = refs[n_in + 1 + num_outputs:n_in + 1 + num_outputs + len(active)]
            seg_ref = refs[-1] if seg_rows else None
            values = [r[...] for r in in_refs]
            g_out = [r[...] for r in g_refs]
            like = jax.tree.leaves(init(values))
            final = [load(ck_ref, segments * len(stored) + c, leaf) for c, leaf in enumerate(like)]

            def finish_floats(float_leaves, xs):
                outputs = finish(jax.tree.unflatten(tree, merge(float_leaves, final)), with_active(values, xs))
                return [o for o in outputs if _is_float(o)]

            shape_outputs = finish(jax.tree.unflatten(tree, final), values)
            g_float = [g for g, o in zip(g_out, shape_outputs) if _is_float(o)]
            _, pull = jax.vjp(finish_floats, split(final), [values[i] for i in active])
            g_carry, g_inputs = pull([g.astype(dtype) for g in g_float])

            def pull_step(k, before, state):
                """One reverse step: the cotangent before step ``k`` from the one after it."""
                g_carry, g_inputs = state

                def step_floats(float_leaves, xs):
                    new = masked_step(k, jax.tree.unflatten(tree, merge(float_leaves, before)),
                                      with_active(values, xs), ragged)
                    return split(jax.tree.leaves(new))

                _, pull = jax.vjp(step_floats, split(before), [values[i] for i in active])
                g_prev, g_step = pull(g_carry)
                return list(g_prev), [a + b for a, b in zip(g_inputs, g_step)]

            if every == 1:  # every state is in the checkpoint buffer: one reverse loop, no recomputation
                def reverse_step(i, state):
                    g_carry, g_inputs, before = state
                    k = num_steps - 1 - i
                    if prefetch:  # the next reverse step's state, in flight while this step computes
                        ahead = read_carry(ck_ref, jnp.maximum(k - 1, 0) * len(stored), like)
                    else:
                        before = read_carry(ck_ref, k * len(stored), like)
                    g_carry, g_inputs = pull_step(k, before, (g_carry, g_inputs))
                    return g_carry, g_inputs, ahead if prefetch else before

                first = read_carry(ck_ref, (num_steps - 1) * len(stored), like)
                g_carry, g_inputs, _ = jax.lax.fori_loop(0, num_steps, reverse_step,
                                                         (list(g_carry), list(g_inputs), first))
            else:
                def reverse_segment(i, state):
                    s = segments - 1 - i
                    start = read_carry(ck_ref, s * len(stored), like)

                    def recompute(j, carry_leaves):
                        for row, c in enumerate(stored):
                            store(seg_ref, j * len(stored) + row, carry_leaves[c])
                        new = masked_step(s * every + j, jax.tree.unflatten(tree, carry_leaves), values, ragged)
                        return jax.tree.leaves(new)

                    # states 0 .. k-2 of the segment to the buffer; the last (k-1) stays in registers
                    last = jax.lax.fori_loop(0, every - 1, recompute, start)

                    def pull_back(jj, state):
                        g_carry, g_inputs, before = state
                        j = every - 1 - jj
                        if prefetch:
                            ahead = read_carry(seg_ref, jnp.maximum(j - 1, 0) * len(stored), like)
                        else:
                            before = jax.tree.map(lambda a, b: jnp.where(j == every - 1, a, b), last,
                                                  read_carry(seg_ref, jnp.minimum(j, every - 2) * len(stored),
                                                             like))
                        g_carry, g_inputs = pull_step(s * every + j, before, (g_carry, g_inputs))
                        return g_carry, g_inputs, ahead if prefetch else before

                    g_carry, g_inputs, _ = jax.lax.fori_loop(0, every, pull_back, (*state, last))
                    return g_carry, g_inputs

                g_carry, g_inputs = jax.lax.fori_loop(0, segments, reverse_segment,
                                                      (list(g_carry), list(g_inputs)))

            def init_floats(xs):
                return split(jax.tree.leaves(init(with_active(values, xs))))

            _, pull = jax.vjp(init_floats, [values[i] for i in active])
            (g_init,) = pull(g_carry)
            for r, a, b in zip(out_refs, g_inputs, g_init):
                r[...] = (a + b).astype(r.dtype)

        spec = pl.BlockSpec((block,), lambda i: (i,))
        seg_shape = [jax.ShapeDtypeStruct((seg_rows, padded), dtype)] if seg_rows else []
        seg_spec = [pl.BlockSpec((seg_rows, block), lambda i: (0, i))] if seg_rows else []
        out = pl.pallas_call(
            kernel,
            out_shape=[jax.ShapeDtypeStruct((padded,), dtype)] * len(active) + seg_shape,
            grid=(padded // block,),
            in_specs=[spec] * n_in + [pl.BlockSpec((checkpoints.shape[0], block), lambda i: (0, i))]
            + [spec] * num_outputs,
            out_specs=[spec] * len(active) + seg_spec,
            interpret=interpret,
            **_compiler_kwargs(block, interpret),
        )(*inputs, checkpoints, *cotangents)
        grads = iter(out[:len(active)])
        return [next(grads)[:size] if w else None for w in wanted]

    def body(values):
        carry = jax.lax.fori_loop(0, num_steps, lambda k, c: advance(k, c, values), init(values))
        return finish(carry, values)

    @jax.custom_vjp
    def rollout(inputs: Sequence[jax.Array]):
        return tuple(elementwise_rollout(body, list(inputs), num_outputs, block_size, interpret))

    def rollout_fwd(inputs):
        values = [x.value for x in inputs]
        outputs, checkpoints = forward_with_checkpoints(values)
        # which inputs carry a tangent, kept in the residuals' tree structure (() yes, None no)
        flags = tuple(() if x.perturbed else None for x in inputs)
        return tuple(outputs), (tuple(values), checkpoints, flags)

    def rollout_bwd(residuals, cotangents):
        inputs, checkpoints, flags = residuals
        wanted = [flag is not None for flag in flags]
        if not any(wanted):
            return (tuple(None for _ in inputs),)
        cotangents = [jnp.zeros(g.shape, g.dtype) if isinstance(g, SymbolicZero) else g for g in cotangents]
        grads = backward(list(inputs), checkpoints, cotangents, wanted)
        return (tuple(None if g is None else g.astype(x.dtype) for g, x in zip(grads, inputs)),)

    rollout.defvjp(rollout_fwd, rollout_bwd, symbolic_zeros=True)
    return rollout
