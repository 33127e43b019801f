"""The original (failure-unaware) controller: a COLA2-like 4-DoF position PID with thrust allocation.

Kormushev et al., "Robot Learning for Persistent Autonomy" §4.5 (Fig. 11-12, 14): the vehicle's own
controller regulates x, y, z and yaw; asked to move 3 m in surge with the right (starboard) surge
thruster broken it keeps commanding that thruster, because its allocation is the pseudo-inverse of
the *healthy* configuration matrix, and the position error grows.

Control law (world-frame position error rotated into the body frame by the yaw, as COLA2's pose
controller does): tau_d = Kp e_b + Ki int e_b - Kd [u v w r], on the DoFs (X, Y, Z, N); commands
f = pinv(B[(X, Y, Z, N) rows]) tau_d, saturated by the thrusters. The integral is clamped (anti-windup).
Gains were tuned here for a well-damped 3 m step of the healthy model (docs: not COLA2's values,
which are not public in a usable form).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from vjax.auv.params import VehicleParams, validate_params
from vjax.validation import check_array, check_instance, check_range, check_real

CONTROLLED_DOFS = (0, 1, 2, 5)  # X, Y, Z, N of the generalised force


@dataclasses.dataclass(frozen=True)
class PIDGains:
    """Gains per controlled DoF (x, y, z, yaw)."""

    kp: tuple[float, float, float, float] = (60.0, 60.0, 80.0, 40.0)
    ki: tuple[float, float, float, float] = (0.5, 0.5, 8.0, 0.5)
    kd: tuple[float, float, float, float] = (150.0, 150.0, 150.0, 40.0)
    integral_limit: float = 20.0


def allocation_matrix(params: VehicleParams):
    """pinv of the healthy configuration matrix restricted to (X, Y, Z, N): ``(5, 4)``."""
    return jnp.linalg.pinv(params.configuration[jnp.asarray(CONTROLLED_DOFS)])


def pid_controller(params: VehicleParams, target, gains: PIDGains = PIDGains(), dt: float = 0.1):
    """A controller for :func:`vjax.auv.integrators.simulate` holding ``target = (x, y, z, yaw)``.

    Args:
      params: valid :class:`VehicleParams`.
      target: ``(4,)`` the NED position x, y, depth z [m] and the yaw [rad] to hold; finite.
      gains: :class:`PIDGains`.
      dt: the control period [s] (the integral's step), > 0.
    Returns ``(controller, initial_memory)``; the memory is the integral of the error ``(4,)``.
    Raises ``ValueError``/``TypeError`` for a target of another shape (2 elements would make JAX clamp
    the index: depth and yaw silently become ``target[1]``), a NaN target, a bad dt or bad gains
    (shapes always, values where concrete, :mod:`vjax.validation`).
    """
    validate_params(params)
    check_instance("gains", gains, PIDGains)
    validate_gains(gains)
    check_array("target", target, (4,), what="x, y, depth z [m] and yaw [rad] in NED")
    check_real("dt", dt, 0.0, None, lo_open=True)
    target = jnp.asarray(target)
    pid = pid_components(gains, allocation_matrix(params).astype(target.dtype), dt)

    def controller(integral, vehicle, time):
        integral, command = pid(list(integral), list(vehicle.eta), list(vehicle.nu), list(target))
        return jnp.stack(integral), jnp.stack(command)

    return controller, jnp.zeros(4, target.dtype)


def _dot(row, vector: list):
    """sum_j row[j] vector[j] over lanes; entries of a NumPy ``row`` that are exactly zero are skipped
    (so a concrete allocation compiles into a few multiply-adds, as the fused kernel needs)."""
    if isinstance(row, np.ndarray):
        terms = [float(a) * v for a, v in zip(row, vector) if a != 0.0]
    else:
        terms = [row[j] * v for j, v in enumerate(vector)]
    return sum(terms[1:], terms[0]) if terms else 0.0 * vector[0]


def pid_components(gains: PIDGains, allocation, dt: float):
    """The control law (module docstring) written once, component by component over *lanes*: lists of
    arrays of one common shape (scalars for one vehicle, ``(N,)`` for N; :mod:`vjax.policy.episode`
    runs it in every recovery engine, :func:`pid_controller` on one vehicle).

    ``allocation``: ``(5, 4)``, NumPy (concrete: its zero entries are skipped) or a JAX array.
    Returns ``pid(integral, eta, nu, target) -> (integral, command)``: ``integral`` 4 lanes (x, y, z,
    yaw), ``eta``/``nu`` 6 lanes each, ``target`` 4 values (x, y, z [m], yaw [rad]; floats or lanes);
    ``command`` 5 lanes [N] = allocation (Kp e_b + Ki int e_b - Kd [u v w r]), with the world-frame
    error rotated into the body frame by the yaw and the yaw error wrapped to [-pi, pi)."""
    validate_gains(gains)
    limit = float(gains.integral_limit)

    def pid(integral, eta, nu, target):
        c, s = jnp.cos(eta[5]), jnp.sin(eta[5])
        dx, dy = target[0] - eta[0], target[1] - eta[1]
        wrapped = target[3] - eta[5] + np.pi
        error = [c * dx + s * dy, -s * dx + c * dy, target[2] - eta[2],
                 wrapped - 2 * np.pi * jnp.floor(wrapped / (2 * np.pi)) - np.pi]
        integral = [jnp.clip(i + dt * e, -limit, limit) for i, e in zip(integral, error)]
        velocity = [nu[0], nu[1], nu[2], nu[5]]
        wrench = [float(gains.kp[j]) * error[j] + float(gains.ki[j]) * integral[j] - float(gains.kd[j]) * velocity[j]
                  for j in range(4)]
        return integral, [_dot(row, wrench) for row in allocation]

    return pid


def validate_gains(gains: PIDGains) -> None:
    """Raise ``ValueError`` unless kp, ki, kd are 4 finite non-negative gains each and the integral limit
    is >= 0."""
    for name in ("kp", "ki", "kd"):
        values = np.asarray(getattr(gains, name), dtype=float)
        if values.shape != (4,) or np.any(values < 0) or not np.all(np.isfinite(values)):
            raise ValueError(f"PID gains.{name}: expected 4 finite non-negative gains (x, y, z, yaw), got {values}")
    check_range("gains.integral_limit", gains.integral_limit, 0.0, None)
