"""Girona 500 parameters for the Fossen 6-DoF model, in one frozen dataclass of arrays.

Sources and trust tags (CFG = COLA2 configuration of the vehicle's makers, GEOM = Stonefish geometry,
EST = a rough geometric estimate, GUESS = placeholder) are those of ../shared/reference/girona500_parameters.md:
cola2_girona500 ``sim_config/dynamics.yaml``; Ribas et al., IEEE/ASME T-Mech 17(1), 2012; Stonefish
``girona500auv_full.scn``. The identified coefficients of Karras et al. (IROS 2013) used by the chapter
were not retrievable, so no set here is "identified"; pass your own :class:`VehicleParams` to use them.

Frames: NED; the body frame is at the centre of gravity (``cog_m`` = 0 by default; an offset is
allowed), x forward, y starboard, z down. Damping magnitudes are positive (Fossen's D).
Thrusters, in COLA2's order: 1 surge port, 2 surge starboard, 3 heave bow, 4 heave stern, 5 sway.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.numerics import matmul

GRAVITY = 9.81  # [m/s^2]
THRUSTER_NAMES = ("surge_port", "surge_starboard", "heave_bow", "heave_stern", "sway")

# COLA2 thruster configuration matrix (rows X Y Z K M N, columns thrusters 1-5) [CFG]. COLA2 sign
# convention: a positive setpoint on 1-2 pushes the robot backwards, on 3-4 up (-z in NED).
COLA2_CONFIGURATION = np.array([
    [-1.0, -1.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, 1.0],
    [0.0, 0.0, -1.0, -1.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.5587, -0.5587, 0.0],
    [-0.2432, 0.2432, 0.0, 0.0, 0.0],
])


@struct.dataclass
class VehicleParams:
    """Physical parameters of the vehicle (SI units).

    Attributes:
      mass_kg: ``()``.
      inertia_kgm2: ``(3, 3)`` about the centre of gravity.
      cog_m: ``(3,)`` centre of gravity in the body frame.
      cob_m: ``(3,)`` centre of buoyancy in the body frame.
      buoyancy_n: ``()`` buoyant force (weight is mass * g).
      added_mass: ``(6, 6)`` M_A, symmetric, positive semi-definite.
      linear_damping: ``(6,)`` N s/m and N m s.
      quadratic_damping: ``(6,)`` N s^2/m^2 and N m s^2.
      configuration: ``(6, 5)`` thruster configuration matrix B (N per unit thrust).
      thrust_max_n: ``(5,)`` largest positive thrust; ``thrust_min_n``: ``(5,)`` most negative.
      thruster_time_constant_s: ``()`` first-order lag of every thruster.
    """

    mass_kg: jax.Array
    inertia_kgm2: jax.Array
    cog_m: jax.Array
    cob_m: jax.Array
    buoyancy_n: jax.Array
    added_mass: jax.Array
    linear_damping: jax.Array
    quadratic_damping: jax.Array
    configuration: jax.Array
    thrust_max_n: jax.Array
    thrust_min_n: jax.Array
    thruster_time_constant_s: jax.Array

    @property
    def weight_n(self):
        return self.mass_kg * GRAVITY


def _make(added_mass_diag, dtype=jnp.float32, **overrides) -> VehicleParams:
    values = dict(
        mass_kg=180.0,  # [CFG] cola2 dynamics.yaml (present configuration)
        inertia_kgm2=np.diag([34.2, 48.1, 40.7]),  # [CFG] products of inertia 0
        cog_m=np.zeros(3),  # body frame at the centre of gravity
        cob_m=np.array([0.0, 0.0, -0.04]),  # [CFG] 4 cm above the centre of gravity
        buoyancy_n=182.0 * GRAVITY,  # [CFG] 182 kg of buoyancy: B - W = +19.6 N
        added_mass=np.diag(added_mass_diag),
        linear_damping=np.array([40.0, 40.0, 40.0, 10.0, 10.0, 10.0]),  # [CFG]
        quadratic_damping=np.array([163.0, 600.0, 600.0, 80.0, 80.0, 80.0]),  # [CFG]
        configuration=COLA2_CONFIGURATION,  # [CFG]
        thrust_max_n=np.full(5, 95.1),  # [CFG]
        thrust_min_n=np.full(5, -104.7),  # [CFG]
        thruster_time_constant_s=0.1,  # [CFG sim]
    )
    values.update(overrides)
    return VehicleParams(**{k: jnp.asarray(v, dtype) for k, v in values.items()})


def cola2_params(dtype=jnp.float32, **overrides) -> VehicleParams:
    """The COLA2 configuration: added mass 90 kg in translation [GUESS: half the mass], 0 in rotation."""
    return _make([90.0, 90.0, 90.0, 0.0, 0.0, 0.0], dtype, **overrides)


def geometric_added_mass_params(dtype=jnp.float32, **overrides) -> VehicleParams:
    """COLA2 values with the geometric added-mass estimate [EST]: 18, 260, 260 kg; 56, 25, 25 kg m^2."""
    return _make([18.0, 260.0, 260.0, 56.0, 25.0, 25.0], dtype, **overrides)


def rigid_body_mass_matrix(params: VehicleParams) -> jax.Array:
    """M_RB ``(6, 6)`` about the body origin with the centre of gravity at ``cog_m`` (Fossen 2011, eq. 3.44)."""
    m = params.mass_kg
    s = skew(m * params.cog_m)
    inertia_origin = params.inertia_kgm2 - m * matmul(skew(params.cog_m), skew(params.cog_m))
    top = jnp.concatenate([m * jnp.eye(3, dtype=m.dtype), -s], axis=1)
    bottom = jnp.concatenate([s, inertia_origin], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def skew(v):
    """S(v) with S(v) w = v x w."""
    return jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]], dtype=v.dtype)


def validate_params(params: VehicleParams) -> None:
    """Raise ``ValueError`` for wrong shapes, non-finite values or a mass matrix that is not SPD."""
    expected = dict(mass_kg=(), inertia_kgm2=(3, 3), cog_m=(3,), cob_m=(3,), buoyancy_n=(), added_mass=(6, 6),
                    linear_damping=(6,), quadratic_damping=(6,), configuration=(6, 5), thrust_max_n=(5,),
                    thrust_min_n=(5,), thruster_time_constant_s=())
    for name, shape in expected.items():
        value = np.asarray(getattr(params, name))
        if value.shape != shape:
            raise ValueError(f"VehicleParams.{name} has shape {value.shape}, expected {shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"VehicleParams.{name} contains NaN or inf")
    if float(params.mass_kg) <= 0:
        raise ValueError(f"mass must be > 0, got {float(params.mass_kg)}")
    mass = np.asarray(rigid_body_mass_matrix(params) + params.added_mass, dtype=float)
    if not np.allclose(mass, mass.T, atol=1e-6 * np.abs(mass).max()):
        raise ValueError("M_RB + M_A must be symmetric")
    if np.linalg.eigvalsh(mass).min() <= 0:
        raise ValueError("M_RB + M_A must be positive definite (check the inertia and the added mass)")
    if np.any(np.asarray(params.linear_damping) < 0) or np.any(np.asarray(params.quadratic_damping) < 0):
        raise ValueError("damping coefficients are magnitudes and must be >= 0")
    if np.any(np.asarray(params.thrust_max_n) <= 0) or np.any(np.asarray(params.thrust_min_n) >= 0):
        raise ValueError("thrust_max_n must be > 0 and thrust_min_n < 0")
    if float(params.thruster_time_constant_s) < 0:
        raise ValueError("thruster_time_constant_s must be >= 0")


def validate_health(health) -> np.ndarray:
    """A health vector ``(5,)`` (or batch ``(..., 5)``) in [0, 1]; raises ``ValueError`` otherwise."""
    h = np.asarray(health, dtype=float)
    if h.shape[-1:] != (5,):
        raise ValueError(f"health must have 5 entries (one per thruster), got shape {h.shape}")
    if not np.all(np.isfinite(h)) or np.any(h < 0) or np.any(h > 1):
        raise ValueError(f"health coefficients must lie in [0, 1] (1 healthy, 0 broken), got {h}")
    return h
