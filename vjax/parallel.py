"""Sharding a population (or the repeats of an optimisation) over all local devices with ``jax.sharding``.

``sharded_vmap(fn)(*args)`` is ``jax.vmap(fn)(*args)`` with the leading (batch) axis of every argument
split over a 1-D device mesh; the batch is padded to a multiple of the device count (with copies of
the last element) and the padding is cut off again, so the result equals the single-device one. Each
device runs ``vmap(fn)`` on its shard (``jax.shard_map``), so kernels XLA cannot partition itself
(the Pallas episode of :mod:`vjax.policy.recovery_fleet`) are split too; nothing else changes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def device_mesh(devices=None) -> Mesh:
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("batch",))


def sharded_vmap(fn, devices=None):
    """Like ``jax.jit(jax.vmap(fn))`` but with the batch axis sharded over ``devices`` (default: all).

    ``sharded_vmap(fn).compile(*args)`` compiles ahead of time for arguments shaped like ``args`` and
    returns the compiled callable, so that compilation and running can be timed apart."""
    mesh = device_mesh(devices)
    count = mesh.devices.size
    spec = PartitionSpec("batch")
    batched = jax.jit(jax.shard_map(jax.vmap(fn), mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))
    sharding = NamedSharding(mesh, spec)

    def pad(args):
        size = jax.tree.leaves(args)[0].shape[0]
        padded = -(-size // count) * count

        def one(x):
            x = jnp.asarray(x)
            if padded > size:
                x = jnp.concatenate([x, jnp.repeat(x[-1:], padded - size, axis=0)], axis=0)
            return jax.device_put(x, sharding)

        return size, jax.tree.map(one, args)

    def with_padding(call):
        def run(*args):
            size, padded = pad(args)
            return jax.tree.map(lambda y: y[:size], call(*padded))

        return run

    def compile(*args):
        return with_padding(batched.lower(*pad(args)[1]).compile())

    run = with_padding(batched)
    run.compile = compile
    return run
