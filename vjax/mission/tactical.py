"""Tactical level: what to do after a failed attempt (Kormushev et al. §2, tactical level).

An attempt is aborted when layer 2 (RFDM-3) decides to retract during push/turn (e.g. gamma rises on a
valve that does not move), or when the turn times out. An aborted attempt on which the valve turned by
less than ``blocked_fraction`` of the desired angle counts as evidence of a blocked valve; after
``max_retries`` retries the valve is reported BLOCKED and not forced again. Every abort before that is
a retry: retract along the path and approach again.
"""

from __future__ import annotations

import jax.numpy as jnp

PENDING, TURNED, BLOCKED = 0, 1, 2


def after_abort(retries, evidence, progress_fraction, max_retries: int, blocked_fraction: float):
    """``(retries, evidence, give_up)`` after an abort (all ``()``)."""
    evidence = evidence + (progress_fraction < blocked_fraction).astype(evidence.dtype)
    give_up = retries >= max_retries
    return retries + jnp.where(give_up, 0, 1), evidence, give_up


def valve_status(turned, give_up, evidence):
    """Status of the current valve after an attempt: TURNED, BLOCKED (reported) or PENDING (retry)."""
    return jnp.where(turned, TURNED, jnp.where(give_up & (evidence > 0), BLOCKED, PENDING))
