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
* with every state stored the reverse sweep can also run *in parallel in time*: it is linear in the
  cotangent (lambda_t = J_t^T lambda_{t+1}; the inputs' cotangent gains (d x_{t+1}/d inputs)^T lambda_{t+1}),
  so the steps split into S segments of L steps and one program per (lane block, segment s, float carry
  leaf j) pulls the unit cotangent e_j back through segment s: column j of Phi_s, the segment's C' x C'
  transposed Jacobian product, and of M_s, its map to the inputs' cotangents. XLA then chains them, last
  segment first (lambda_a = Phi_s lambda_b, g += M_s lambda_b), the parallel-in-time scheme of linear
  recurrences (Blelloch, "Prefix sums and their applications", CMU-CS-90-190, 1990) with the segments' products
  formed by sweeps. Per lane that is L vjp steps and S mat-vecs of C' x (C' + inputs) in sequence
  instead of T vjp steps, for C' times the arithmetic: worth it while the GPU has idle lanes (50 policies
  are one block of 64 lanes on one of an H100's 132 SMs), the default there (``reverse_segments``);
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
# the parallel reverse sweep runs padded lanes x S x C' lanes of work: the default while that stays within
# about one H100's resident threads (132 SMs x 2,048 / 2): beyond it the GPU is busy and C' times the work costs
PARALLEL_LANES = 1 << 17
# fewer lanes than this get the serial sweep by default: a call of one or a few lanes is most often vmapped (an
# optimiser's one-policy objective over its repeats, GD-BPTT's form), each repeat then its own kernel programs,
# and the parallel sweep's S x C' programs a repeat would fill the GPU with C' times the work
MIN_PARALLEL_LANES = 8


def default_checkpoint_every(num_steps: int) -> int:
    """ceil(sqrt(T)): about sqrt(T) checkpoints and a segment buffer of about sqrt(T) states."""
    return max(1, math.isqrt(num_steps - 1) + 1) if num_steps > 1 else 1


def default_reverse_segments(num_steps: int) -> int:
    """ceil(sqrt(T)) parallel segments of about sqrt(T) steps: the serial work of the parallel reverse
    sweep, L vjp steps and S small mat-vecs, is least near L = S."""
    return default_checkpoint_every(num_steps)


def _pow2(n: int) -> int:
    return 1 << max(0, (n - 1).bit_length())


def _is_float(x) -> bool:
    return jnp.issubdtype(x.dtype, jnp.floating)


def _compiler_kwargs(block: int, interpret: bool) -> dict:
    if interpret:
        return {}
    return {"compiler_params": pallas_triton.CompilerParams(num_warps=max(1, min(4, block // 32)), num_stages=1)}


def _check_optional_count(name: str, value, meaning: str) -> int | None:
    """``value`` must be None (the default plan) or an int >= 1; returns it."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"{name} must be None or an integer >= 1 ({meaning}), got {value!r}")
    return value


def check_checkpoint_every(checkpoint_every) -> int | None:
    """``checkpoint_every`` must be None (the default plan) or an int >= 1; returns it."""
    return _check_optional_count("checkpoint_every", checkpoint_every, "steps per adjoint segment")


def check_reverse_segments(reverse_segments) -> int | None:
    """``reverse_segments`` must be None (the default plan) or an int >= 1; returns it."""
    return _check_optional_count("reverse_segments", reverse_segments, "parallel segments of the reverse sweep")


def adjoint_rollout(init: Callable, advance: Callable, finish: Callable, num_steps: int, num_outputs: int,
                    checkpoint_every: int | None = None, block_size: int | None = None,
                    interpret: bool | None = None, passive: Sequence[int] = (), prefetch: bool = True,
                    reverse_segments: int | None = None) -> Callable:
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
      reverse_segments: S, the reverse sweep split into segments of L = ceil(T/S) steps (ceil(T/L) of them,
        at most S) run in parallel (the module docstring); 1 is the serial sweep (``prefetch`` applies to
        it only). It needs every state stored (k = 1): an explicit ``checkpoint_every`` > 1 is refused
        here, a default plan that stores every k-th state (more than 256 MiB) when the gradient is traced.
        Default: :func:`default_reverse_segments` when the plan stores every state, the call has at least
        :data:`MIN_PARALLEL_LANES` lanes and padded lanes x S x C' (C' the carry's float leaves) stay
        within :data:`PARALLEL_LANES` (a GPU far from saturated, as with 50 policies in one call), on a
        GPU only (interpreted, it is C' times the work); else 1. On an H100 (50 policies, 600 steps,
        state policy, float32; docs/benchmarks.md, twentieth session) S = 25 gave 2.54 ms per gradient
        (1.44 x the forward), S = 1 5.27 ms (3.0 x).
    """
    num_steps = int(num_steps)
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    check_checkpoint_every(checkpoint_every)
    passive = tuple(sorted({int(i) for i in passive}))
    interpret = default_interpret() if interpret is None else interpret
    check_reverse_segments(reverse_segments)
    if reverse_segments is not None and reverse_segments > 1 and checkpoint_every not in (None, 1):
        raise ValueError(f"reverse_segments={reverse_segments} needs every state stored: checkpoint_every must be "
                         f"None or 1, got {checkpoint_every}")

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

    def reverse_plan(size: int, padded: int, floats: int, every: int) -> int:
        """S, the reverse sweep's parallel segments (1: the serial sweep)."""
        if reverse_segments is not None:
            if reverse_segments > 1 and every != 1:
                raise ValueError(f"reverse_segments={reverse_segments} needs every state stored, but the plan stores "
                                 f"every {every}th: pass checkpoint_every=1")
            return min(int(reverse_segments), num_steps) if floats else 1  # no float leaf: nothing to chain
        if every != 1 or interpret or size < MIN_PARALLEL_LANES or not floats:
            return 1
        parallel = default_reverse_segments(num_steps)
        return parallel if padded * parallel * floats <= PARALLEL_LANES else 1

    def backward(inputs, checkpoints, cotangents, wanted):
        """The inputs' cotangents (``None`` where not ``wanted``) from the outputs' ``cotangents``."""
        inputs, size, block, padded, tree, leaves, stored = layout(inputs)
        count, dtype, n_in = len(leaves), inputs[0].dtype, len(inputs)
        every, segments, ragged = plan(padded, len(stored), count, dtype.itemsize)
        seg_rows = _pow2((every - 1) * len(stored)) if every > 1 else 0
        cotangents = [jnp.pad(jnp.asarray(g, dtype), (0, padded - size)) for g in cotangents]
        floats = [i for i, leaf in enumerate(leaves) if jnp.issubdtype(leaf.dtype, jnp.floating)]
        active = [i for i in range(n_in) if wanted[i]]
        parallel = reverse_plan(size, padded, len(floats), every)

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

        def pull_finish(values, ck_ref, g_out):
            """The cotangents of the final carry's float leaves and of the active inputs from ``finish``."""
            like = jax.tree.leaves(init(values))
            final = [load(ck_ref, segments * len(stored) + c, leaf) for c, leaf in enumerate(like)]

            def finish_floats(float_leaves, xs):
                outputs = finish(jax.tree.unflatten(tree, merge(float_leaves, final)), with_active(values, xs))
                return [o for o in outputs if _is_float(o)]

            shape_outputs = finish(jax.tree.unflatten(tree, final), values)
            g_float = [g for g, o in zip(g_out, shape_outputs) if _is_float(o)]
            _, pull = jax.vjp(finish_floats, split(final), [values[i] for i in active])
            g_carry, g_inputs = pull([g.astype(dtype) for g in g_float])
            return like, list(g_carry), list(g_inputs)

        def pull_step(values, k, before, state):
            """One reverse step: the cotangent before step ``k`` from the one after it."""
            g_carry, g_inputs = state

            def step_floats(float_leaves, xs):
                new = masked_step(k, jax.tree.unflatten(tree, merge(float_leaves, before)),
                                  with_active(values, xs), ragged)
                return split(jax.tree.leaves(new))

            _, pull = jax.vjp(step_floats, split(before), [values[i] for i in active])
            g_prev, g_step = pull(g_carry)
            return list(g_prev), [a + b for a, b in zip(g_inputs, g_step)]

        def pull_init(values, g_carry, g_inputs):
            """The active inputs' cotangents: ``g_inputs`` plus the initial carry's pulled back through ``init``."""
            def init_floats(xs):
                return split(jax.tree.leaves(init(with_active(values, xs))))

            _, pull = jax.vjp(init_floats, [values[i] for i in active])
            (g_init,) = pull(g_carry)
            return [a + b for a, b in zip(g_inputs, g_init)]

        def time_parallel_backward():
            """The reverse sweep in segments of ceil(T / ``parallel``) steps (every state stored): a kernel over
            (lane block, segment s, float leaf j) pulls the unit cotangent e_j back through segment s, writing
            column j of Phi_s (the segment's C' x C' transposed Jacobian product, C' float carry leaves) and of
            M_s (its A x C' map to the A active inputs' cotangents); XLA then pulls the outputs' cotangents back
            through ``finish``, chains the segments (lambda_a = Phi_s lambda_b, g += M_s lambda_b, the last
            segment first: one small mat-vec a segment over the lanes) and pulls through ``init``."""
            n_float, n_active = len(floats), len(active)
            length = -(-num_steps // parallel)  # L steps a segment
            n_segments = -(-num_steps // length)  # segments: the last one may be shorter
            column = _pow2(n_float + n_active)  # rows of one (s, j) column: Phi_s[:, j], M_s[:, j], unwritten rest
            rows = _pow2(n_segments * n_float * column)  # Triton's block shapes (the whole buffer) in powers of 2

            def sweep_kernel(*refs):
                in_refs, ck_ref, out_ref = refs[:n_in], refs[n_in], refs[n_in + 1]
                values = [r[...] for r in in_refs]
                like = jax.tree.leaves(init(values))
                s, j = pl.program_id(1), pl.program_id(2)
                g_carry = [jnp.where(j == f, jnp.ones_like(like[c]), jnp.zeros_like(like[c]))
                           for f, c in enumerate(floats)]
                g_inputs = [jnp.zeros_like(values[i]) for i in active]

                def reverse_step(jj, state):
                    k = (s + 1) * length - 1 - jj
                    valid = k < num_steps  # the last segment's steps past T are skipped
                    k = jnp.minimum(k, num_steps - 1)
                    new = pull_step(values, k, read_carry(ck_ref, k * len(stored), like), state)
                    return tuple([jnp.where(valid, a, b) for a, b in zip(n, o)] for n, o in zip(new, state))

                g_carry, g_inputs = jax.lax.fori_loop(0, length, reverse_step, (g_carry, g_inputs))
                for row, value in enumerate(g_carry + g_inputs):
                    out_ref[row, :] = value.astype(out_ref.dtype)

            columns = pl.pallas_call(
                sweep_kernel,
                out_shape=jax.ShapeDtypeStruct((rows, padded), dtype),
                grid=(padded // block, n_segments, n_float),
                in_specs=[pl.BlockSpec((block,), lambda i, s, j: (i,))] * n_in
                + [pl.BlockSpec((checkpoints.shape[0], block), lambda i, s, j: (0, i))],
                out_specs=pl.BlockSpec((column, block), lambda i, s, j: (s * n_float + j, i)),
                interpret=interpret,
                **_compiler_kwargs(block, interpret),
            )(*inputs, checkpoints)
            columns = columns[:n_segments * n_float * column].reshape(n_segments, n_float, column, padded)
            columns = columns[:, :, :n_float + n_active]  # the written rows
            like, g_carry, g_inputs = pull_finish(inputs, checkpoints, cotangents)

            def chain(state, segment):  # segment (j, r, lanes): Phi_s[r, j] for r < C, then M_s[r - C, j]
                lam, g = state
                pulled = jnp.sum(segment * lam[:, None, :], axis=0)
                return (pulled[:n_float], g + pulled[n_float:n_float + n_active]), None

            start = (jnp.stack([x.astype(dtype) for x in g_carry]), jnp.stack([x.astype(dtype) for x in g_inputs]))
            (lam, g), _ = jax.lax.scan(chain, start, columns, reverse=True)
            lam = [x.astype(like[c].dtype) for x, c in zip(lam, floats)]  # the float leaves' own dtypes for init's vjp
            grads = iter(pull_init(inputs, lam, list(g)))
            return [next(grads)[:size].astype(dtype) if i in active else None for i in range(n_in)]

        if parallel > 1:
            return time_parallel_backward()
        spec = pl.BlockSpec((block,), lambda i: (i,))

        def kernel(*refs):
            in_refs = refs[:n_in]
            ck_ref = refs[n_in]
            g_refs = refs[n_in + 1:n_in + 1 + num_outputs]
            out_refs = refs[n_in + 1 + num_outputs:n_in + 1 + num_outputs + len(active)]
            seg_ref = refs[-1] if seg_rows else None
            values = [r[...] for r in in_refs]
            like, g_carry, g_inputs = pull_finish(values, ck_ref, [r[...] for r in g_refs])

            if every == 1:  # every state is in the checkpoint buffer: one reverse loop, no recomputation
                def reverse_step(i, state):
                    g_carry, g_inputs, before = state
                    k = num_steps - 1 - i
                    if prefetch:  # the next reverse step's state, in flight while this step computes
                        ahead = read_carry(ck_ref, jnp.maximum(k - 1, 0) * len(stored), like)
                    else:
                        before = read_carry(ck_ref, k * len(stored), like)
                    g_carry, g_inputs = pull_step(values, k, before, (g_carry, g_inputs))
                    return g_carry, g_inputs, ahead if prefetch else before

                first = read_carry(ck_ref, (num_steps - 1) * len(stored), like)
                g_carry, g_inputs, _ = jax.lax.fori_loop(0, num_steps, reverse_step, (g_carry, g_inputs, first))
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
                        g_carry, g_inputs = pull_step(values, s * every + j, before, (g_carry, g_inputs))
                        return g_carry, g_inputs, ahead if prefetch else before

                    g_carry, g_inputs, _ = jax.lax.fori_loop(0, every, pull_back, (*state, last))
                    return g_carry, g_inputs

                g_carry, g_inputs = jax.lax.fori_loop(0, segments, reverse_segment, (g_carry, g_inputs))
            for r, value in zip(out_refs, pull_init(values, g_carry, g_inputs)):
                r[...] = value.astype(r.dtype)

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
