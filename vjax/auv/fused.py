"""Whole rollouts fused into one GPU kernel (Pallas), for the Girona 500 fleet of :mod:`vjax.auv.fleet`.

An XLA ``lax.scan`` over a fleet step launches at least one kernel per step, and each launch reads
the fleet's state from device memory and writes it back: about 170 bytes per vehicle-step in float32,
which caps an H100 (3.35 TB/s) near 2e10 vehicle-steps/s even with perfect fusion, and a scan over a
small batch (an optimiser's 50 repeats of one episode) is bound by the launch latency instead.
Here each GPU program takes a block of vehicles, loads their state once, runs *all* steps in
registers (a ``fori_loop`` inside the kernel) and writes the final state once: the rollout becomes
compute-bound. The arithmetic is the component-wise step of :func:`vjax.auv.fleet.make_component_step`,
the same equations as the matrix form (tests/test_fused.py checks both to rounding).

Pallas kernels have no automatic VJP: :mod:`vjax.auv.fused_adjoint` gives a rollout a hand-written
one (a second kernel running the discrete adjoint from checkpoints; the recovery episode uses it);
gradients of :func:`simulate_fleet_fused` go through :mod:`vjax.auv.fleet` or the matrix form. On a machine without a GPU the kernels run in Pallas's
interpret mode (correct, slow): use them for tests there, the XLA forms for work.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pallas_triton

from vjax.auv.fleet import make_component_step
from vjax.auv.params import VehicleParams


def default_interpret() -> bool:
    """Interpret Pallas kernels unless the default backend is a GPU."""
    return jax.default_backend() != "gpu"


def _block_size(size: int, block_size: int | None) -> int:
    if block_size is not None:
        if block_size < 1 or block_size & (block_size - 1):
            raise ValueError(f"block_size must be a positive power of two, got {block_size}")
        return block_size
    block = 32
    while block < min(size, 128):
        block *= 2
    return block


def pad_lanes(inputs: Sequence[jax.Array], block_size: int | None):
    """Check that ``inputs`` are 1-D arrays of one length N and pad them (repeating the last lane) to a
    whole number of blocks, in the first input's dtype. Returns ``(inputs, N, block, padded N)``."""
    inputs = [jnp.asarray(x) for x in inputs]
    if not inputs or any(x.ndim != 1 or x.shape != inputs[0].shape for x in inputs):
        raise ValueError(f"inputs must be 1-D arrays of one length, got shapes {[x.shape for x in inputs]}")
    dtype = inputs[0].dtype
    size = inputs[0].shape[0]
    block = _block_size(size, block_size)
    padded = -(-size // block) * block
    return [jnp.pad(x.astype(dtype), (0, padded - size), mode="edge") for x in inputs], size, block, padded


def elementwise_rollout(body: Callable[[list], list], inputs: Sequence[jax.Array], num_outputs: int,
                        block_size: int | None = None, interpret: bool | None = None) -> list[jax.Array]:
    """Run ``body`` (lists of ``(block,)`` arrays -> list of ``num_outputs`` arrays) over 1-D
    ``inputs`` of one length N, one Pallas program per block of lanes; returns ``num_outputs`` arrays
    ``(N,)`` of the inputs' dtype. ``body`` must be elementwise across lanes (it may loop inside)."""
    inputs, size, block, padded = pad_lanes(inputs, block_size)
    dtype = inputs[0].dtype
    interpret = default_interpret() if interpret is None else interpret

    def kernel(*refs):
        in_refs, out_refs = refs[:len(inputs)], refs[len(inputs):]
        outputs = body([r[...] for r in in_refs])
        if len(outputs) != num_outputs:
            raise ValueError(f"body returned {len(outputs)} outputs, expected {num_outputs}")
        for r, value in zip(out_refs, outputs):
            r[...] = value.astype(r.dtype)

    spec = pl.BlockSpec((block,), lambda i: (i,))
    kwargs = {}
    if not interpret:
        kwargs["compiler_params"] = pallas_triton.CompilerParams(num_warps=max(1, min(4, block // 32)), num_stages=1)
    outputs = pl.pallas_call(
        kernel,
        out_shape=[jax.ShapeDtypeStruct((padded,), dtype)] * num_outputs,
        grid=(padded // block,),
        in_specs=[spec] * len(inputs),
        out_specs=[spec] * num_outputs,
        interpret=interpret,
        **kwargs,
    )(*inputs)
    return [x[:size] for x in outputs]


def simulate_fleet_fused(params: VehicleParams, eta, nu, thrust, command, health, dt: float, num_steps: int,
                         block_size: int | None = None, interpret: bool | None = None, current_ned=None,
                        integrator: str = "semi_implicit_euler"):
    """``num_steps`` steps of N vehicles under constant commands, in one kernel (semi-implicit Euler,
    or ``integrator="rk4"``: :func:`vjax.auv.fleet.make_component_step`).

    Same layout and result as :func:`vjax.auv.fleet.simulate_fleet`: ``eta (6, N)``, ``nu (6, N)``,
    ``thrust (5, N)`` (the lag state), ``command (5, N)`` [N], ``health (5, N)``, and an optional ocean
    current ``current_ned (3,)`` [m/s] constant in NED; returns the final ``(eta, nu, thrust)``.
    ``params`` and ``current_ned`` must be concrete."""
    step = make_component_step(params, dt, current_ned, integrator)

    def body(values):
        state, command_, health_ = values[:17], values[17:22], values[22:]

        def one(_, s):
            e, v, f = step(s[:6], s[6:12], s[12:], command_, health_)
            return tuple(e + v + f)

        return list(jax.lax.fori_loop(0, num_steps, one, tuple(state)))

    rows = [*eta, *nu, *thrust, *command, *health]
    out = elementwise_rollout(body, rows, 17, block_size, interpret)
    return jnp.stack(out[:6]), jnp.stack(out[6:12]), jnp.stack(out[12:])
