"""Strategic level: the mission over valves (Kormushev et al. §2, strategic level): the valves to turn in
order; after each is TURNED or reported BLOCKED, the next one; the mission ends after the last."""

from __future__ import annotations

import jax.numpy as jnp


def next_valve(index, status, num_valves: int):
    """``(index, finished_all)``: move on when the current valve's status is final (not PENDING)."""
    move = status != 0
    index = jnp.where(move, index + 1, index)
    return jnp.minimum(index, num_valves - 1), move & (index >= num_valves)
