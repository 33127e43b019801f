"""The five thrusters of the Girona 500: saturation, first-order lag and health (partial failure).

Thruster commands are forces [N]. Each is saturated to [thrust_min_n, thrust_max_n] (-104.7 / +95.1 N,
COLA2 [CFG]) and reached through a first-order lag of time constant ``thruster_time_constant_s``
(0.1 s [CFG sim]); the lag's state is the thrust the motor would produce. The health coefficient in
[0, 1] (the fault-detection output of Kormushev et al., "Robot Learning for Persistent Autonomy" §4.2:
1 healthy, 0.7 at 70 % efficiency, 0 broken) is a verdict on the thruster itself, so it scales the
thruster's OUTPUT: the delivered force is health * (lagged thrust). A thruster that breaks at time t
(health 1 -> 0 from that step on) therefore delivers exactly nothing from that step on, however large
its lag state, and health 0.7 gives 0.7 of the healthy force at all times. The generalised force on
the vehicle is B (health * f) with B the configuration matrix.
"""

from __future__ import annotations

import jax.numpy as jnp

from vjax.auv.params import VehicleParams
from vjax.numerics import matmul


def saturate(params: VehicleParams, command_n):
    """Clip thruster forces ``(..., 5)`` to each thruster's range."""
    return jnp.clip(command_n, params.thrust_min_n, params.thrust_max_n)


def delivered_thrust(thrust_n, health):
    """The force each thruster delivers ``(..., 5)`` [N]: health * the lag state ``thrust_n``."""
    return health * thrust_n


def thrust_rate(params: VehicleParams, thrust_n, command_n):
    """d/dt of the lag state (the motors' thrust) under the first-order lag ``(5,)`` [N/s]; health
    does not enter (it scales the output, :func:`delivered_thrust`)."""
    tau = jnp.maximum(params.thruster_time_constant_s, 1e-6)
    return (saturate(params, command_n) - thrust_n) / tau


def lag_blend(params: VehicleParams, dt: float):
    """1 - exp(-dt / tau): the fraction of the gap to the command the lag closes in ``dt`` (1 if tau = 0)."""
    tau = params.thruster_time_constant_s
    return jnp.where(tau > 0, 1.0 - jnp.exp(-dt / jnp.maximum(tau, 1e-12)), 1.0)


def lag_step(params: VehicleParams, thrust_n, command_n, dt: float):
    """Exact discretisation of the lag over ``dt`` (used by the semi-implicit Euler integrator): the
    new lag state ``(5,)``; the command is held over the step."""
    return thrust_n + lag_blend(params, dt) * (saturate(params, command_n) - thrust_n)


def generalised_force(params: VehicleParams, force_n):
    """B f ``(6,)``: forces and moments on the vehicle from the thrusters' delivered forces ``(5,)``."""
    return matmul(params.configuration, force_n)


def setpoint_to_force(params: VehicleParams, setpoint):
    """Map normalised setpoints in [-1, 1] to forces: + side to thrust_max_n, - side to |thrust_min_n|."""
    setpoint = jnp.clip(setpoint, -1.0, 1.0)
    return jnp.where(setpoint >= 0, setpoint * params.thrust_max_n, -setpoint * params.thrust_min_n)
