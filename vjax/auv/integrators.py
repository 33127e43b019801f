"""Integrating the vehicle: state, RK4 and semi-implicit Euler steps, and a rollout as one ``lax.scan``.

The state holds the pose eta ``(6,)``, the body velocity nu ``(6,)`` and the actual thruster forces
``(5,)`` (the lag's state). A controller maps ``(state, time) -> thruster commands (5,)`` [N]; it is a
pure function, so rollouts vmap over vehicles, parameters, health vectors and policies, and grad
flows through them (backpropagation through time).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.auv import fossen, thrusters
from vjax.auv.params import VehicleParams
from vjax.numerics import matmul

INTEGRATORS = ("rk4", "semi_implicit_euler")


@struct.dataclass
class VehicleState:
    eta: jax.Array  # (6,) NED pose [m, rad]
    nu: jax.Array  # (6,) body velocity [m/s, rad/s]
    thrust: jax.Array  # (5,) actual thruster forces [N]


@dataclasses.dataclass(frozen=True)
class SimulationConfig:
    """Static settings: time step [s], number of steps, integrator, whether g(eta) is included."""

    dt: float = 0.1
    num_steps: int = 600
    integrator: str = "semi_implicit_euler"
    restoring: bool = True

    def __post_init__(self):
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite number of seconds, got {self.dt}")
        if int(self.num_steps) < 1:
            raise ValueError(f"num_steps must be >= 1, got {self.num_steps}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {self.integrator!r}; expected one of {INTEGRATORS}")


def initial_state(eta=None, nu=None, dtype=jnp.float32) -> VehicleState:
    eta = jnp.zeros(6, dtype) if eta is None else jnp.asarray(eta, dtype)
    nu = jnp.zeros(6, dtype) if nu is None else jnp.asarray(nu, dtype)
    return VehicleState(eta=eta, nu=nu, thrust=jnp.zeros(5, eta.dtype))


def derivative(params: VehicleParams, state: VehicleState, command, health, current_ned, mass_inverse,
               restoring: bool = True) -> VehicleState:
    """d/dt of the whole state for fixed thruster commands."""
    force = thrusters.generalised_force(params, state.thrust)
    nu_dot = fossen.body_acceleration(params, state.eta, state.nu, force, current_ned, mass_inverse, restoring)
    eta_dot = matmul(fossen.kinematics_matrix(state.eta), state.nu)
    return VehicleState(eta=eta_dot, nu=nu_dot, thrust=thrusters.thrust_rate(params, state.thrust, command, health))


def rk4_step(params, state, command, health, dt, current_ned=None, mass_inverse=None, restoring=True):
    """Classical 4th-order Runge-Kutta over ``dt`` with the command held (zero-order hold)."""
    f = lambda s: derivative(params, s, command, health, current_ned, mass_inverse, restoring)  # noqa: E731
    add = lambda s, k, h: jax.tree.map(lambda a, b: a + h * b, s, k)  # noqa: E731
    k1 = f(state)
    k2 = f(add(state, k1, dt / 2))
    k3 = f(add(state, k2, dt / 2))
    k4 = f(add(state, k3, dt))
    return jax.tree.map(lambda s, a, b, c, d: s + dt / 6 * (a + 2 * b + 2 * c + d), state, k1, k2, k3, k4)


def semi_implicit_euler_step(params, state, command, health, dt, current_ned=None, mass_inverse=None,
                             restoring=True):
    """Velocity first, then the pose with the new velocity; the thruster lag is discretised exactly."""
    force = thrusters.generalised_force(params, state.thrust)
    nu = state.nu + dt * fossen.body_acceleration(params, state.eta, state.nu, force, current_ned, mass_inverse,
                                                  restoring)
    eta = state.eta + dt * matmul(fossen.kinematics_matrix(state.eta), nu)
    thrust = thrusters.lag_step(params, state.thrust, command, health, dt)
    return VehicleState(eta=eta, nu=nu, thrust=thrust)


def step(params, state, command, health, config: SimulationConfig, current_ned=None, mass_inverse=None):
    fn = rk4_step if config.integrator == "rk4" else semi_implicit_euler_step
    return fn(params, state, command, health, config.dt, current_ned, mass_inverse, config.restoring)


Controller = Callable[[VehicleState, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def simulate(params: VehicleParams, state: VehicleState, controller, controller_state, health,
             config: SimulationConfig, current_ned=None):
    """Roll out ``config.num_steps`` steps.

    Args:
      controller: ``(controller_state, vehicle_state, time) -> (controller_state, command (5,))``.
      health: ``(5,)`` in [0, 1].
    Returns:
      ``(states, commands)``: a :class:`VehicleState` with leading axis ``num_steps`` (after each step)
      and the commands ``(num_steps, 5)``.
    """
    inverse = fossen.mass_inverse(params)

    def body(carry, k):
        vehicle, memory = carry
        time = k.astype(state.eta.dtype) * config.dt
        memory, command = controller(memory, vehicle, time)
        vehicle = step(params, vehicle, command, health, config, current_ned, inverse)
        return (vehicle, memory), (vehicle, command)

    _, (states, commands) = jax.lax.scan(body, (state, controller_state), jnp.arange(config.num_steps))
    return states, commands


def constant_command(command):
    """A controller that always sends the same thruster forces."""
    command = jnp.asarray(command)
    return lambda memory, vehicle, time: (memory, command)
