"""Strategic level: the mission over valves (Kormushev et al. §2, strategic level): the valves to turn in
order; after each is TURNED or reported BLOCKED, the next one; the mission ends after the last. At a move to
the next valve the skill and the estimates pass into the new valve's frame (:func:`to_next_valve_frame`)."""

from __future__ import annotations

import jax.numpy as jnp

from vjax import validation


def next_valve(index, status, num_valves: int):
    """``(index, finished_all)``: move on when the current valve's status is final (not PENDING)."""
    move = status != 0
    index = jnp.where(move, index + 1, index)
    return jnp.minimum(index, num_valves - 1), move & (index >= num_valves)


def to_next_valve_frame(finished, shift, dmp_position, mean, raw_p, p_hat):
    """The skill and the estimates in the next valve's frame when ``finished`` (else all unchanged).

    ``shift (3,)`` = new handle - old handle [m] (NED; the panel's layout is known), ``dmp_position (8,)``
    the DMP's pose (vehicle x, y, z, yaw, tip x, y, z, roll in the valve frame), ``mean (>= 3,)`` the
    EKF's mean (tip-to-valve position first), ``raw_p (3,)`` the held camera sample and ``p_hat (3,)``
    this step's estimate (tip - valve). The same skill is reproduced in the new frame (the positions move
    by -shift, yaw and roll unchanged) and every tip-to-valve estimate moves by -shift; without it the
    filter starts the next valve off by the valve spacing and loses the handle from view. Returns
    ``(dmp_position, mean, raw_p, p_exec)``, ``p_exec`` the estimate the execution uses this step. Shapes are
    checked (ValueError naming the argument)."""
    for name, x, shape in (("shift", shift, (3,)), ("dmp_position", dmp_position, (8,)), ("raw_p", raw_p, (3,)),
                           ("p_hat", p_hat, (3,))):
        validation.check_shape(name, x, shape)
    if validation.check_shape("mean", mean, (None,))[0] < 3:
        raise ValueError(f"mean: expected the EKF mean (n >= 3,) with the position first, got shape {jnp.shape(mean)}")
    shift = jnp.where(finished, 1.0, 0.0) * shift
    zero = jnp.zeros(1, shift.dtype)
    dmp_position = dmp_position - jnp.concatenate([shift, zero, shift, zero])
    return dmp_position, mean.at[:3].add(-shift), raw_p - shift, p_hat - shift
