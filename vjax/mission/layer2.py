"""Layer 2: the RFDMs on the EKF's estimates modulate the DMP's phase rate and direction.

Ahmadzadeh et al. 2013 (RFDM-2: relative movement, sensor delay) during the approach, and Kormushev et
al., "Robot Learning for Persistent Autonomy" §3.7 (RFDM-3: distance, relative movement, gamma =
(|F| + beta |T|) / F_max, eq. 3) near the valve and in contact. The decision r in [-1, 1] is the DMP's
phase rate, s' = -alpha r s (:func:`vjax.dmp.rollout.advance_phase`): +1 advances along the learned path,
0 waits, -1 retracts along it.

Phase stopping (:func:`phase_stop`; Ijspeert, Nakanishi, Hoffmann, Pastor & Schaal, "Dynamical movement
primitives: learning attractor models for motor behaviors", Neural Computation 25(2), 2013, §3.2): the rate is
divided by 1 + alpha_e ||y_actual - y_reference||^2, so the phase waits for an executed pose that lags the
reference (a crippled vehicle) instead of running to its end; the error is :func:`vjax.mission.layer1.tracking_error`.

Inputs (normalised to [0, 1]): relative movement = |low-pass(v_tip_nav - v_hat)| / ``movement_scale``
(2013: the relative movement between valve and end-effector that the robot did not cause, i.e. the
valve's velocity as the robot sees it: its own tip velocity from navigation in the ocean frame minus the
EKF's relative velocity; near 0 on a calm panel; :mod:`.mission`), sensor delay = (time since the last camera sample) / ``delay_scale``, distance = |p_hat| /
``distance_scale``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vjax import validation
from vjax.dmp.rollout import RolloutConfig, step as dmp_step
from vjax.fuzzy.rfdm import RFDM2_RULES, RFDM3_RULES
from vjax.fuzzy.tsk import _tsk_output


def rfdm2_inputs(movement, delay):
    return jnp.stack([jnp.clip(movement, 0.0, 1.0), jnp.clip(delay, 0.0, 1.0)])


def rfdm3_inputs(distance, movement, gamma):
    return jnp.stack([jnp.clip(distance, 0.0, 1.0), jnp.clip(movement, 0.0, 1.0), jnp.clip(gamma, 0.0, 1.0)])


def decide(rfdm2, rfdm3, inputs2, inputs3, near, use_rfdm):
    """The decision ``()`` in [-1, 1]: RFDM-2 far from the valve, RFDM-3 when ``near``; 1 without RFDM.
    ``use_rfdm``: a Python bool or a traced 0 / 1 (both branches computed, selected by ``jnp.where``)."""
    r2 = _tsk_output(rfdm2, RFDM2_RULES, inputs2)
    r3 = _tsk_output(rfdm3, RFDM3_RULES, inputs3)
    r = jnp.clip(jnp.where(near, r3, r2), -1.0, 1.0)
    return jnp.where(jnp.asarray(use_rfdm, jnp.float32) > 0.5, r, jnp.ones((), inputs2.dtype))


def phase_stop(rate, error, gain):
    """The decision rate ``()`` slowed by the tracking ``error`` ``(E,)`` [m]: rate / (1 + gain ||error||^2).

    Ijspeert et al. 2013 (Neural Computation 25(2), §3.2, phase stopping): tau s' = -alpha_s s / (1 + alpha_e
    ||y_actual - y_reference||^2); here on the decision-modulated phase s' = -alpha r s (:mod:`vjax.dmp.rollout`),
    i.e. the implicit time t' = r / (1 + alpha_e ||e||^2). ``gain`` ``()`` [1/m^2] >= 0 is alpha_e: 0 returns
    ``rate`` unchanged (bit for bit); the factor is in (0, 1], so the coupling slows the phase (towards 0 for a
    large error), forward or backward (the retraction, r = -1), and never reverses it. ValueError for an
    ``error`` that is not 1-D or a concrete ``gain`` that is negative or not finite (traced values pass)."""
    validation.check_shape("error", error, (None,), "(E,): the tracking error [m]")
    validation.check_range("gain", gain, 0.0, None)
    return rate / (1.0 + gain * jnp.sum(jnp.square(error)))


def advance_skill(model, dmp_state, decision, dt: float, active):
    """One DMP step at phase rate ``decision`` (frozen where ``active`` is False; the 2014 contact stop)."""
    new = dmp_step(model, dmp_state, decision, RolloutConfig(num_steps=1, dt=dt))
    new = new.replace(done=dmp_state.done)
    return jax.tree.map(lambda x, y: jnp.where(active, x, y), new, dmp_state)
