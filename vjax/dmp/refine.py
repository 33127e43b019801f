"""Gradient-based refinement of a learned skill through its own reproduction.

Because the rollout (:func:`vjax.dmp.rollout.rollout`) is a differentiable ``lax.scan``, the attractors
mu_i can be tuned by gradient descent on any loss of the reproduced path (backpropagation through
time): e.g. to reduce the reproduction error to a reference path, or to pass through a via point at a
given time. The stiffness, damping and timing stay as learned. optax Adam, the whole optimisation in one
``lax.scan``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from vjax.dmp.metrics import resample
from vjax.dmp.model import DMPModel
from vjax.dmp.rollout import RolloutConfig, initial_state, rollout


def path_error(model: DMPModel, start, reference, config: RolloutConfig):
    """Mean squared distance between the reproduction from ``start`` and ``reference (P, D)`` (time aligned)."""
    trajectory = rollout(model, initial_state(model, start), config)
    return jnp.mean(jnp.sum(jnp.square(resample(trajectory.position, reference.shape[0]) - reference), axis=-1))


def via_point_error(model: DMPModel, start, via_step: int, via_point, config: RolloutConfig, goal_weight: float = 1.0):
    """Squared miss of ``via_point (D,)`` at step ``via_step`` plus the squared final-goal miss."""
    trajectory = rollout(model, initial_state(model, start), config)
    miss = jnp.sum(jnp.square(trajectory.position[via_step] - via_point))
    return miss + goal_weight * jnp.sum(jnp.square(trajectory.position[-1] - model.goal))


def refine_attractors(model: DMPModel, loss, num_iterations: int = 200, learning_rate: float = 1e-2):
    """Minimise ``loss(model) -> ()`` over the attractors by Adam. Returns (refined model, losses (I,))."""
    tx = optax.adam(learning_rate)

    def objective(attractors):
        return loss(model.replace(attractors=attractors))

    value_and_grad = jax.value_and_grad(objective)

    def body(carry, _):
        attractors, state = carry
        value, grad = value_and_grad(attractors)
        updates, state = tx.update(grad, state, attractors)
        return (optax.apply_updates(attractors, updates), state), value

    (attractors, _), losses = jax.lax.scan(body, (model.attractors, tx.init(model.attractors)), None,
                                           length=num_iterations)
    return model.replace(attractors=attractors), losses
