"""Operational level: the approach / push / turn / retract sequence as a finite state machine over
integer modes (lax-friendly: every transition is a ``jnp.where``), contact detection from the F/T signal,
the back-off (Kormushev et al. §2-3; udg_pandora ``learning_reproductor_action_v3.py``: contact when the
normal force exceeds a threshold, push, wait, turn, back off).

Modes: APPROACH (the DMP under layer 2 until contact or its end), PUSH (hybrid force/motion holds F_des
for ``push_s``), TURN (the wrist rolls the grasped handle by the desired angle), RETRACT (the DMP's phase
runs backward: the back-off along the learned path, to the start), DONE.
"""

from __future__ import annotations

import jax.numpy as jnp

from vjax.validation import check_range

APPROACH, PUSH, TURN, RETRACT, DONE = 0, 1, 2, 3, 4
MODE_NAMES = ("approach", "push", "turn", "retract", "done")


def contact_detected(normal_force_n, threshold_n):
    """Contact: the F/T force along the approach axis (the push on the panel, [N]) above ``threshold_n``."""
    return normal_force_n > threshold_n


def ready_to_turn(contact, timer_s, push_s, yaw_error_rad, tolerance_rad):
    """``()`` bool, the push is done: contact for at least ``push_s`` in this mode (``timer_s``) and the heading
    within ``tolerance_rad`` of the valve axis (``yaw_error_rad`` wrapped): the wrist rolls about the gripper's
    axis, so the turn waits for the gripper along the valve's. ValueError for a concrete ``push_s`` below 0 or a
    concrete ``tolerance_rad`` not above 0 (traced values pass)."""
    check_range("push_s", push_s, 0.0, None)
    check_range("tolerance_rad", tolerance_rad, 0.0, None, lo_open=True)
    return contact & (timer_s >= push_s) & (jnp.abs(yaw_error_rad) < tolerance_rad)


def transition(mode, timer, *, contact, skill_at_end, pushed, turned, abort, home, valve_finished, last_valve):
    """The next mode ``()`` (int) and whether the mode changed. Booleans ``()`` for each event."""
    nxt = mode
    nxt = jnp.where((mode == APPROACH) & (contact | skill_at_end), PUSH, nxt)
    nxt = jnp.where((mode == PUSH) & pushed, TURN, nxt)
    nxt = jnp.where((mode == TURN) & turned, RETRACT, nxt)
    nxt = jnp.where(((mode == PUSH) | (mode == TURN)) & abort, RETRACT, nxt)
    nxt = jnp.where((mode == RETRACT) & home, jnp.where(valve_finished & last_valve, DONE, APPROACH), nxt)
    changed = nxt != mode
    return nxt, jnp.where(changed, 0.0, timer)
