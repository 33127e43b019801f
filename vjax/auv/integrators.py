"""Integrating the vehicle: state, RK4 and semi-implicit Euler steps, and a rollout as one ``lax.scan``.

The state holds the pose eta ``(6,)``, the body velocity nu ``(6,)`` and the thrusters' lag state
``(5,)`` (the thrust each motor produces; the force delivered is health * that, :mod:`vjax.auv.thrusters`).
Every step takes the health ``(5,)`` of that step, so a failure can start mid-run. A controller maps
``(state, time) -> thruster commands (5,)`` [N]; it is a pure function, so rollouts vmap over vehicles,
parameters, health vectors and policies, and grad flows through them (backpropagation through time).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.auv import fossen, thrusters
# INTEGRATORS is defined once, in vjax.auv.params; importing it here keeps integrators.INTEGRATORS for callers
from vjax.auv.params import (INTEGRATORS, VehicleParams, stable_time_step_of_valid, terminal_speeds, validate_health,
                              validate_params)
from vjax.numerics import matmul
from vjax.validation import check_array, check_choice, check_instance, check_real, check_shape, is_traced


@struct.dataclass
class VehicleState:
    eta: jax.Array  # (6,) NED pose [m, rad]
    nu: jax.Array  # (6,) body velocity [m/s, rad/s]
    thrust: jax.Array  # (5,) the thrusters' lag state [N]: the motors' thrust; delivered = health * thrust


@dataclasses.dataclass(frozen=True)
class SimulationConfig:
    """Static settings: time step [s], number of steps, integrator, whether g(eta) is included."""

    dt: float = 0.1
    num_steps: int = 600
    integrator: str = "semi_implicit_euler"
    restoring: bool = True

    def __post_init__(self):
        check_real("config.dt", self.dt, 0.0, lo_open=True, what="the time step [s]")
        if int(self.num_steps) < 1:
            raise ValueError(f"config.num_steps: expected an integer >= 1, got {self.num_steps}")
        check_choice("config.integrator", self.integrator, INTEGRATORS)


def initial_state(eta=None, nu=None, dtype=jnp.float32) -> VehicleState:
    """A vehicle state at pose ``eta (6,)`` [m, rad] with body velocity ``nu (6,)`` [m/s, rad/s] (zeros
    when None) and idle thrusters; both validated (shape, finite where concrete)."""
    if eta is not None:
        check_array("eta", eta, (6,), what="NED pose x, y, z [m], roll, pitch, yaw [rad]")
    if nu is not None:
        check_array("nu", nu, (6,), what="body velocity u, v, w [m/s], p, q, r [rad/s]")
    eta = jnp.zeros(6, dtype) if eta is None else jnp.asarray(eta, dtype)
    nu = jnp.zeros(6, dtype) if nu is None else jnp.asarray(nu, dtype)
    return VehicleState(eta=eta, nu=nu, thrust=jnp.zeros(5, eta.dtype))


def derivative(params: VehicleParams, state: VehicleState, command, health, current_ned, mass_inverse,
               restoring: bool = True) -> VehicleState:
    """d/dt of the whole state for fixed thruster commands and health (which scales the lagged thrust)."""
    force = thrusters.generalised_force(params, thrusters.delivered_thrust(state.thrust, health))
    nu_dot = fossen.body_acceleration(params, state.eta, state.nu, force, current_ned, mass_inverse, restoring)
    eta_dot = matmul(fossen.kinematics_matrix(state.eta), state.nu)
    return VehicleState(eta=eta_dot, nu=nu_dot, thrust=thrusters.thrust_rate(params, state.thrust, command))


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
    """Velocity first, then the pose with the new velocity; the thruster lag is discretised exactly.
    The force over the step is B (health * thrust) with the lag state at the start of the step, so a
    health that drops to 0 at a step removes that thruster's force from that step on."""
    force = thrusters.generalised_force(params, thrusters.delivered_thrust(state.thrust, health))
    nu = state.nu + dt * fossen.body_acceleration(params, state.eta, state.nu, force, current_ned, mass_inverse,
                                                  restoring)
    eta = state.eta + dt * matmul(fossen.kinematics_matrix(state.eta), nu)
    thrust = thrusters.lag_step(params, state.thrust, command, dt)
    return VehicleState(eta=eta, nu=nu, thrust=thrust)


def step(params, state, command, health, config: SimulationConfig, current_ned=None, mass_inverse=None):
    fn = rk4_step if config.integrator == "rk4" else semi_implicit_euler_step
    return fn(params, state, command, health, config.dt, current_ned, mass_inverse, config.restoring)


Controller = Callable[[VehicleState, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def _avals(tree):
    """(shape, dtype) of every leaf (weak types ignored, as ``lax.scan`` does)."""
    return jax.tree.map(lambda x: (tuple(np.shape(x)), np.dtype(x.dtype) if hasattr(x, "dtype") else
                                   jnp.result_type(x)), tree)


def validate_simulation(params: VehicleParams, state: VehicleState, controller, controller_state, health,
                        config: SimulationConfig, current_ned=None) -> None:
    """The checks :func:`simulate` runs before tracing (``ValueError``/``TypeError`` naming the argument).

    Shapes always, values where concrete (:mod:`vjax.validation`): valid :class:`VehicleParams`
    (:func:`vjax.auv.params.validate_params`); ``state.eta``/``state.nu`` ``(6,)``, ``state.thrust``
    ``(5,)``, finite; ``health`` exactly ``(5,)`` in [0, 1] (a ``(1,)`` vector would broadcast to
    every thruster); ``current_ned`` ``(3,)`` finite; ``config.dt`` at most the integrator's stability
    bound :func:`vjax.auv.params.stable_time_step` (evaluated at the thrusters' terminal speeds, the
    initial velocity and the current; skipped when ``params`` are traced; memoised, so repeated calls
    with the same parameter values do not redo the bisection); the controller's output,
    by ``jax.eval_shape`` of one call before the scan: ``(memory, command (5,))`` with ``memory`` of the
    structure, shapes and dtypes of ``controller_state``; the step keeps the state's dtype.
    """
    check_instance("config", config, SimulationConfig)
    validate_params(params)
    check_instance("state", state, VehicleState)
    check_array("state.eta", state.eta, (6,), what="NED pose x, y, z [m], roll, pitch, yaw [rad]")
    check_array("state.nu", state.nu, (6,), what="body velocity u, v, w [m/s], p, q, r [rad/s]")
    check_array("state.thrust", state.thrust, (5,), what="the thrusters' lag state [N]")
    check_shape("health", health, (5,), what="5 entries in [0, 1], one per thruster: 1 healthy, 0 broken")
    validate_health(health)
    if current_ned is not None:
        check_array("current_ned", current_ned, (3,), what="ocean current in NED [m/s]")
    if not callable(controller):
        raise TypeError(f"controller: expected a function (memory, vehicle, time) -> (memory, command (5,)), "
                        f"got {type(controller).__name__}")
    if not is_traced(params):
        speeds = terminal_speeds(params)
        if not is_traced(state.nu):
            speeds = np.maximum(speeds, np.abs(np.asarray(state.nu, float)))
        if current_ned is not None and not is_traced(current_ned):
            speeds[:3] += float(np.linalg.norm(np.asarray(current_ned, float)))
        bound, reason = stable_time_step_of_valid(params, config.integrator, speeds, config.restoring)  # memoised
        if config.dt > bound:
            raise ValueError(
                f"config.dt: expected a step <= {bound:.4g} s, the stability bound of the {config.integrator!r} "
                f"integrator for these parameters (limited by {reason}; vjax.auv.params.stable_time_step), "
                f"got dt = {config.dt:g} s: the rollout would oscillate with growing amplitude to NaN")
    time = jax.ShapeDtypeStruct((), jnp.result_type(state.eta))
    try:
        out = jax.eval_shape(controller, controller_state, state, time)
    except (TypeError, ValueError, IndexError) as error:
        raise TypeError(f"controller: one call controller(controller_state, state, time) failed before the scan "
                        f"(controller_state is {_avals(controller_state)}): {error}") from error
    if not (isinstance(out, tuple) and len(out) == 2):
        raise TypeError(f"controller: expected it to return a pair (memory, command (5,)), got {type(out).__name__}"
                        f"{f' of length {len(out)}' if isinstance(out, (tuple, list)) else ''}")
    memory, command = out
    check_shape("controller's command", command, (5,), what="one force per thruster [N]")
    if _avals(memory) != _avals(controller_state) or jax.tree.structure(memory) != jax.tree.structure(
            controller_state):
        raise ValueError(f"controller: the memory it returns must match controller_state (structure, shapes, "
                         f"dtypes) for the scan; got {_avals(memory)} for controller_state {_avals(controller_state)}")
    new = jax.eval_shape(lambda s, c: step(params, s, c, health, config, current_ned), state, command)
    if _avals(new) != _avals(state):
        raise ValueError(f"state: a step changes its dtypes/shapes from {_avals(state)} to {_avals(new)}; build it "
                         f"with initial_state(..., dtype=params.mass_kg.dtype) (params are {params.mass_kg.dtype})")


def simulate(params: VehicleParams, state: VehicleState, controller, controller_state, health,
             config: SimulationConfig, current_ned=None):
    """Roll out ``config.num_steps`` steps.

    Args:
      controller: ``(controller_state, vehicle_state, time) -> (controller_state, command (5,))``.
      health: ``(5,)`` in [0, 1].
    Returns:
      ``(states, commands)``: a :class:`VehicleState` with leading axis ``num_steps`` (after each step)
      and the commands ``(num_steps, 5)``.
    Raises:
      ValueError / TypeError before tracing, from :func:`validate_simulation` (shapes, NaN, health
      range, non-physical parameters, a ``dt`` above the integrator's stability bound, a controller
      whose command is not ``(5,)``). Inside a user's ``jit``/``vmap`` only what is concrete is
      value-checked (:mod:`vjax.validation`).
    """
    validate_simulation(params, state, controller, controller_state, health, config, current_ned)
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
    """A controller that always sends the same thruster forces ``command (5,)`` [N] (validated)."""
    check_array("command", command, (5,), what="one force per thruster [N]")
    command = jnp.asarray(command)
    return lambda memory, vehicle, time: (memory, command)
