"""Layer 3: apprenticeship tuning of the mission's RFDMs in the mission world (Ahmadzadeh et al. 2013
§VI; :mod:`vjax.apprenticeship`'s objective, eq. 4).

A tutor supervises the robot in the MJX mission world while the panel oscillates: the missions run with
the tutor's command as the decision (:func:`vjax.tutor.human_policy_2` during the approach,
:func:`vjax.tutor.human_policy_3` near the valve and in contact, on the robot's own perceived inputs),
the perceived inputs and commands are recorded, and the RFDM-2 / RFDM-3 parameters are fitted to them by
Adam (optax) on eq. 4 from the untuned systems. What is not reproduced here: the human's reaction delay
and motor noise (:class:`vjax.tutor.HumanTutor`); this tutor reacts at once and without noise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from vjax.apprenticeship import tuning_objective
from vjax.fuzzy.rfdm import RFDM2_RULES, RFDM3_RULES, rfdm2_untuned, rfdm3_untuned
from vjax.fuzzy.tsk import from_vector, to_vector
from vjax.tutor import human_policy_2, human_policy_3


def tutor_targets(inputs2, inputs3):
    """The tutor's commands for recorded RFDM-2 inputs ``(N, 2)`` and RFDM-3 inputs ``(N, 3)``."""
    return human_policy_2(inputs2[:, 0], inputs2[:, 1]), human_policy_3(inputs3[:, 0], inputs3[:, 1], inputs3[:, 2])


def fit_rfdm(rules, inputs, targets, start, iterations: int = 1500, learning_rate: float = 0.02):
    """Eq. 4 minimised by Adam from ``start`` (TSKParams). Returns ``(params, final objective)``."""
    objective = tuning_objective(rules, inputs, targets)
    opt = optax.adam(learning_rate)
    theta = to_vector(start)
    state = opt.init(theta)

    def body(carry, _):
        theta, state = carry
        value, grad = jax.value_and_grad(lambda t: objective(t[None])[0])(theta)
        updates, state = opt.update(grad, state)
        return (optax.apply_updates(theta, updates), state), value

    (theta, _), values = jax.lax.scan(body, (theta, state), None, length=iterations)
    return from_vector(theta, rules), values[-1]


def tune_in_mission(traces, iterations: int = 1500):
    """RFDM-2 and RFDM-3 tuned on the inputs recorded in supervised missions.

    ``traces``: the ``Outcome.trace`` of :func:`vjax.mission.mission.missions` run with
    ``MissionConfig(record=True)`` (its ``inputs2 (N, T, 2)``, ``inputs3 (N, T, 3)``, ``near (N, T)``,
    ``active (N, T)``). Returns ``(rfdm2, rfdm3, info)``."""
    active = jnp.asarray(traces["active"]).reshape(-1)
    near = jnp.asarray(traces["near"]).reshape(-1)
    x2 = jnp.asarray(traces["inputs2"]).reshape(-1, 2)[(active & ~near)]
    x3 = jnp.asarray(traces["inputs3"]).reshape(-1, 3)[(active & near)]
    y2, _ = tutor_targets(x2, jnp.zeros((x2.shape[0], 3)))
    _, y3 = tutor_targets(jnp.zeros((x3.shape[0], 2)), x3)
    r2, j2 = fit_rfdm(RFDM2_RULES, x2, y2, rfdm2_untuned(), iterations)
    r3, j3 = fit_rfdm(RFDM3_RULES, x3, y3, rfdm3_untuned(), iterations)
    return r2, r3, {"samples2": int(x2.shape[0]), "samples3": int(x3.shape[0]), "objective2": float(j2),
                    "objective3": float(j3)}
