"""benchmarks.common: loop_body_kernels (kernels and bytes of a compiled loop iteration, from HLO text) and
goal_device_note (a goal verdict names the card that measured it)."""

import jax
import jax.numpy as jnp
import pytest

from benchmarks.common import goal_device_note, loop_body_kernels


def test_counts_the_kernels_and_bytes_of_a_scan_body():
    size = 1000

    def rollout(x):
        return jax.lax.fori_loop(0, 10, lambda _, y: jnp.sin(y) * 2.0 + 1.0, x)

    kernels, traffic = loop_body_kernels(jax.jit(rollout).lower(jnp.ones(size)).compile().as_text())
    # one fused elementwise kernel (plus, on some backends, the counter's add or a copy of the carry):
    # it reads and writes the (1000,) float32 carry at least once each
    assert 1 <= kernels <= 4
    assert 2 * 4 * size <= traffic <= 4 * 2 * 4 * size + 64


def test_counts_the_outermost_loop_of_nested_loops():
    size = 1000

    def rollout(x):
        def step(_, y):  # a data-dependent inner loop on 3 numbers, then the whole (1000,) carry
            small = jax.lax.while_loop(lambda z: z[0] < 50.0, lambda z: z * 2.0 + 1.0, y[:3])
            return y * jnp.tanh(small[0]) + 1.0

        return jax.lax.fori_loop(0, 10, step, x)

    kernels, traffic = loop_body_kernels(jax.jit(rollout).lower(jnp.ones(size)).compile().as_text())
    # the outer body (the inner loop one of its kernels) reads and writes the (1000,) carry; the inner
    # loop's body moves a few dozen bytes
    assert kernels >= 2 and traffic >= 2 * 4 * size


def test_a_program_without_a_loop_is_an_error():
    with pytest.raises(ValueError, match="no while loop"):
        loop_body_kernels(jax.jit(jnp.sin).lower(jnp.ones(3)).compile().as_text())


def test_a_goal_verdict_names_another_card():
    kind = jax.devices()[0].device_kind  # "cpu" in CI
    assert goal_device_note(kind) == ""
    assert goal_device_note(kind.upper()) == ""  # case-insensitive
    assert goal_device_note("H100") == f" (measured on {kind}, not an H100)"
    with pytest.raises(ValueError, match="goal_device"):
        goal_device_note("")  # would match every card
