"""The five thrusters of the Girona 500: saturation, health (partial failure) and first-order lag.

Thruster commands are forces [N]. Each is saturated to [thrust_min_n, thrust_max_n] (-104.7 / +95.1 N,
COLA2 [CFG]), scaled by its health coefficient in [0, 1] (the fault-detection output of Kormushev et
al., "Robot Learning for Persistent Autonomy" §4.2: 1 healthy, 0.7 at 70 % efficiency, 0 broken) and
reached through a first-order lag of time constant ``thruster_time_constant_s`` (0.1 s [CFG sim]).
The generalised force on the vehicle is B f with B the configuration matrix.
"""

from __future__ import annotations

import jax.numpy as jnp

from vjax.auv.params import VehicleParams
from vjax.numerics import matmul


def saturate(params: VehicleParams, command_n):
    """Clip thruster forces ``(..., 5)`` to each thruster's range."""
    return jnp.clip(command_n, params.thrust_min_n, params.thrust_max_n)


def delivered_thrust(params: VehicleParams, command_n, health):
    """The force each thruster can deliver for a command: health * saturate(command) ``(..., 5)``."""
    return health * saturate(params, command_n)


def thrust_rate(params: VehicleParams, thrust_n, command_n, health):
    """d/dt of the actual thrust under the first-order lag ``(5,)``."""
    tau = jnp.maximum(params.thruster_time_constant_s, 1e-6)
    return (delivered_thrust(params, command_n, health) - thrust_n) / tau


def lag_step(params: VehicleParams, thrust_n, command_n, health, dt: float):
    """Exact discretisation of the lag over ``dt`` (used by the semi-implicit Euler integrator)."""
    tau = params.thruster_time_constant_s
    blend = jnp.where(tau > 0, 1.0 - jnp.exp(-dt / jnp.maximum(tau, 1e-12)), 1.0)
    return thrust_n + blend * (delivered_thrust(params, command_n, health) - thrust_n)


def generalised_force(params: VehicleParams, thrust_n):
    """B f ``(6,)``: forces and moments on the vehicle from the thrusters' forces ``(5,)``."""
    return matmul(params.configuration, thrust_n)


def setpoint_to_force(params: VehicleParams, setpoint):
    """Map normalised setpoints in [-1, 1] to forces: + side to thrust_max_n, - side to |thrust_min_n|."""
    setpoint = jnp.clip(setpoint, -1.0, 1.0)
    return jnp.where(setpoint >= 0, setpoint * params.thrust_max_n, -setpoint * params.thrust_min_n)
