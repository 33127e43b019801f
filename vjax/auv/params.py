"""Girona 500 parameters for the Fossen 6-DoF model, in one frozen dataclass of arrays.

Sources and trust tags (CFG = COLA2 configuration of the vehicle's makers, GEOM = Stonefish geometry,
EST = a rough geometric estimate, GUESS = placeholder) are those of docs/reference/girona500_parameters.md:
cola2_girona500 ``sim_config/dynamics.yaml``; Ribas et al., IEEE/ASME T-Mech 17(1), 2012; Stonefish
``girona500auv_full.scn``. The identified coefficients of Karras et al. (IROS 2013) used by the chapter
were not retrievable, so no set here is "identified"; pass your own :class:`VehicleParams` to use them.

Frames: NED; the body frame is at the centre of gravity (``cog_m`` = 0 by default; an offset is
allowed), x forward, y starboard, z down. Damping magnitudes are positive (Fossen's D).
Thrusters, in COLA2's order: 1 surge port, 2 surge starboard, 3 heave bow, 4 heave stern, 5 sway.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.numerics import matmul
from vjax.validation import check_array, check_choice, check_instance, check_range, check_shape, concrete, is_traced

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
    unknown = sorted(set(overrides) - set(values))
    if unknown:
        raise TypeError(f"unknown VehicleParams override(s) {unknown}; expected names among {sorted(values)}")
    values.update(overrides)
    for name, value in overrides.items():
        check_shape(name, value, _SHAPES[name])
    params = VehicleParams(**{k: jnp.asarray(v, dtype) for k, v in values.items()})
    validate_params(params)
    return params


def cola2_params(dtype=jnp.float32, **overrides) -> VehicleParams:
    """The COLA2 configuration: added mass 90 kg in translation [GUESS: half the mass], 0 in rotation.

    ``overrides``: any :class:`VehicleParams` field by name (SI units), e.g. ``mass_kg=200.0``; the result
    is checked by :func:`validate_params` (an unknown name is a ``TypeError``, a non-physical value such
    as a negative mass or inertia, or a time constant < 0, a ``ValueError``)."""
    return _make([90.0, 90.0, 90.0, 0.0, 0.0, 0.0], dtype, **overrides)


def geometric_added_mass_params(dtype=jnp.float32, **overrides) -> VehicleParams:
    """COLA2 values with the geometric added-mass estimate [EST]: 18, 260, 260 kg; 56, 25, 25 kg m^2.

    ``overrides`` as in :func:`cola2_params` (validated)."""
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


_SHAPES = dict(mass_kg=(), inertia_kgm2=(3, 3), cog_m=(3,), cob_m=(3,), buoyancy_n=(), added_mass=(6, 6),
               linear_damping=(6,), quadratic_damping=(6,), configuration=(6, 5), thrust_max_n=(5,),
               thrust_min_n=(5,), thruster_time_constant_s=())
NUM_THRUSTERS = 5


def total_mass_matrix_numpy(params: VehicleParams) -> np.ndarray:
    """M_RB + M_A ``(6, 6)`` in float64 NumPy from concrete parameters (same formula as
    :func:`rigid_body_mass_matrix`; NumPy so that the checks add nothing to a traced program)."""
    m = float(np.asarray(params.mass_kg))
    cog = np.asarray(params.cog_m, float)
    s_cog = np.array([[0.0, -cog[2], cog[1]], [cog[2], 0.0, -cog[0]], [-cog[1], cog[0], 0.0]])
    inertia = np.asarray(params.inertia_kgm2, float) - m * s_cog @ s_cog
    rigid = np.block([[m * np.eye(3), -m * s_cog], [m * s_cog, inertia]])
    return rigid + np.asarray(params.added_mass, float)


def _spd(name: str, matrix: np.ndarray, what: str, strict: bool = True) -> None:
    scale = max(float(np.abs(matrix).max()), 1e-300)
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-6 * scale):
        raise ValueError(f"{name}: expected a symmetric matrix ({what}), got {matrix.tolist()}")
    lowest = float(np.linalg.eigvalsh(0.5 * (matrix + matrix.T)).min())
    if (lowest <= 0) if strict else (lowest < -1e-9 * scale):
        kind = "positive definite" if strict else "positive semi-definite"
        raise ValueError(f"{name}: expected a {kind} matrix ({what}), got smallest eigenvalue {lowest:.6g}")


def validate_params(params: VehicleParams) -> None:
    """Raise ``ValueError`` (``TypeError`` for a non-:class:`VehicleParams`) for a wrong shape, a NaN/inf
    or a non-physical value: mass <= 0, inertia not symmetric positive definite, added mass not symmetric
    positive semi-definite, M_RB + M_A not positive definite, negative damping or buoyancy, thrust limits
    of the wrong sign, a thruster time constant < 0. Shapes are checked always, values where concrete
    (:mod:`vjax.validation`)."""
    check_instance("params", params, VehicleParams)
    for name, shape in _SHAPES.items():
        check_array(f"VehicleParams.{name}", getattr(params, name), shape)
    if is_traced(params):
        return
    check_range("VehicleParams.mass_kg", params.mass_kg, 0.0, None, lo_open=True, what="mass [kg]")
    _spd("VehicleParams.inertia_kgm2", concrete(params.inertia_kgm2), "inertia tensor about the CG [kg m^2]")
    _spd("VehicleParams.added_mass", concrete(params.added_mass), "added mass M_A", strict=False)
    _spd("VehicleParams (M_RB + M_A)", total_mass_matrix_numpy(params),
         "the total mass matrix; check the inertia, the centre of gravity and the added mass")
    check_range("VehicleParams.buoyancy_n", params.buoyancy_n, 0.0, None, what="buoyant force [N]")
    check_range("VehicleParams.linear_damping", params.linear_damping, 0.0, None,
                what="damping coefficients are magnitudes and must be >= 0")
    check_range("VehicleParams.quadratic_damping", params.quadratic_damping, 0.0, None,
                what="damping coefficients are magnitudes and must be >= 0")
    check_range("VehicleParams.thrust_max_n", params.thrust_max_n, 0.0, None, lo_open=True,
                what="largest positive thrust [N]")
    check_range("VehicleParams.thrust_min_n", params.thrust_min_n, None, 0.0, hi_open=True,
                what="most negative thrust [N]")
    check_range("VehicleParams.thruster_time_constant_s", params.thruster_time_constant_s, 0.0, None,
                what="first-order lag [s]")


def validate_health(health, name: str = "health"):
    """A health vector ``(5,)`` (or batch ``(..., 5)``) in [0, 1]; raises ``ValueError`` otherwise.

    Returns it as a float NumPy array when concrete; a tracer is shape-checked and returned unchanged."""
    check_shape(name, health, (..., NUM_THRUSTERS),
                what=f"{NUM_THRUSTERS} entries in [0, 1], one per thruster: 1 healthy, 0 broken")
    if is_traced(health):
        return health
    check_range(name, health, 0.0, 1.0, what="health coefficients: 1 healthy, 0 broken")
    return np.asarray(health, dtype=float)


#: the integrators of the matrix form (:mod:`vjax.auv.integrators`) and the component form (:mod:`vjax.auv.fleet`)
INTEGRATORS = ("rk4", "semi_implicit_euler")

RK4_REAL_AXIS_LIMIT = 2.785293563405282  # |R(z)| = 1 for RK4 at z = -2.7853 (real root of z^3/24 - z^2/6 + z/2 - 1)
STABILITY_DOF_NAMES = ("surge", "sway", "heave", "roll", "pitch", "yaw")


def terminal_speeds(params: VehicleParams) -> np.ndarray:
    """``(6,)`` the speed [m/s, rad/s] at which each DoF's damping alone balances the largest generalised
    force the thrusters can give it, F_i = sum_j |B_ij| max(thrust_max_j, -thrust_min_j):
    d_l v + d_q v^2 = F_i (inf where a DoF has thrust and no damping)."""
    b = np.abs(np.asarray(params.configuration, float))
    force = b @ np.maximum(np.asarray(params.thrust_max_n, float), -np.asarray(params.thrust_min_n, float))
    d_l, d_q = np.asarray(params.linear_damping, float), np.asarray(params.quadratic_damping, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        quadratic = (-d_l + np.sqrt(d_l**2 + 4 * d_q * force)) / np.where(d_q > 0, 2 * d_q, 1.0)
        linear = np.where(d_l > 0, force / np.where(d_l > 0, d_l, 1.0), np.inf)
    speed = np.where(d_q > 0, quadratic, linear)
    return np.where(force > 0, speed, 0.0)


def linearised_system(params: VehicleParams, speeds, restoring: bool = True) -> np.ndarray:
    """The continuous linearisation ``A (12, 12)`` of x = (eta, nu) about the upright pose moving at the
    per-DoF ``speeds (6,)`` [m/s, rad/s]: eta' = nu, M nu' = -D_eff nu - G eta, with M = M_RB + M_A,
    D_eff = diag(d_l + 2 d_q |v|) (the Jacobian of the damping d_l v + d_q |v| v) and G the small-angle
    restoring stiffness (Fossen 2011 eq. 4.6 differentiated at phi = theta = 0). The skew-symmetric
    (energy-neutral) Coriolis terms and the attitude dependence of J(eta) are left out: this is the
    dissipative, stiff part of the model, the part that limits an explicit step."""
    mass = total_mass_matrix_numpy(params)
    speeds = np.nan_to_num(np.abs(np.asarray(speeds, float)), posinf=0.0)  # inf only where d_q = d_l = 0
    d_eff = np.diag(np.asarray(params.linear_damping, float) + 2 * np.asarray(params.quadratic_damping, float) * speeds)
    stiffness = np.zeros((6, 6))
    if restoring:
        w, b = float(np.asarray(params.mass_kg)) * GRAVITY, float(np.asarray(params.buoyancy_n))
        xg, yg, zg = np.asarray(params.cog_m, float)
        xb, yb, zb = np.asarray(params.cob_m, float)
        # columns phi and theta of d g / d eta at phi = theta = 0 (eq. 4.6)
        stiffness[:, 3] = [0.0, -(w - b), 0.0, zg * w - zb * b, 0.0, -(xg * w - xb * b)]
        stiffness[:, 4] = [w - b, 0.0, 0.0, 0.0, zg * w - zb * b, -(yg * w - yb * b)]
    inverse = np.linalg.inv(mass)
    top = np.concatenate([np.zeros((6, 6)), np.eye(6)], axis=1)
    bottom = np.concatenate([-inverse @ stiffness, -inverse @ d_eff], axis=1)
    return np.concatenate([top, bottom], axis=0)


def step_matrix(a: np.ndarray, dt: float, integrator: str) -> np.ndarray:
    """The one-step map ``(12, 12)`` of x' = A x (x = (eta, nu), A as in :func:`linearised_system`) for
    ``integrator``: RK4's Taylor polynomial of degree 4 in dt A, or semi-implicit Euler (nu first,
    nu_{k+1} = nu_k + dt (A_ve eta_k + A_vv nu_k), then eta_{k+1} = eta_k + dt nu_{k+1})."""
    n = a.shape[0] // 2
    if integrator == "rk4":
        z = dt * a
        out, term = np.eye(2 * n), np.eye(2 * n)
        for k in range(1, 5):
            term = term @ z / k
            out = out + term
        return out
    velocity = np.eye(n) + dt * a[n:, n:]
    coupling = dt * a[n:, :n]
    top = np.concatenate([np.eye(n) + dt * coupling, dt * velocity], axis=1)
    bottom = np.concatenate([coupling, velocity], axis=1)
    return np.concatenate([top, bottom], axis=0)


def _radius(a, dt, integrator):
    values, vectors = np.linalg.eig(step_matrix(a, dt, integrator))
    worst = int(np.argmax(np.abs(values)))
    return float(np.abs(values[worst])), np.abs(vectors[:, worst])


def stable_time_step(params: VehicleParams, integrator: str = "semi_implicit_euler", speeds=None,
                     restoring: bool = True) -> tuple[float, str]:
    """The largest step [s] at which ``integrator`` is stable for the linearised vehicle, and what limits it.

    Derivation. Linearise the model about the upright pose moving at per-DoF ``speeds (6,)`` (default
    :func:`terminal_speeds`, the fastest the thrusters can drive each DoF): A of
    :func:`linearised_system` (mass, damping Jacobian d_l + 2 d_q |v|, restoring stiffness). A
    perturbation grows under the integrator's one-step map S(dt) (:func:`step_matrix`) unless its
    spectral radius is <= 1; the bound is the smallest dt where it exceeds 1 + 1e-9 (bisection to
    1e-6 relative). Special cases: one damped DoF of effective mass m under semi-implicit Euler (an
    explicit velocity update) needs |1 - dt lambda| <= 1, dt <= 2 m / (d_l + 2 d_q v); a roll/pitch
    oscillator of stiffness k and damping c (per unit inertia) needs dt^2 k + 2 dt c <= 4; RK4 extends
    the real-axis limit from 2 to 2.785 (:data:`RK4_REAL_AXIS_LIMIT`). RK4 also integrates the thruster
    lag f' = (u - f)/tau: dt <= 2.785 tau (``tau = 0`` is integrated as a 1e-6 s lag); semi-implicit
    Euler discretises the lag exactly (no limit).

    It is a necessary condition, not an accuracy guarantee: the energy-neutral Coriolis and attitude
    couplings are not in A. Measured on the COLA2 vehicle at full thrust (float64, 200 s): RK4 is
    finite at 0.9 x the bound and NaN at 1.1 x; semi-implicit Euler is finite at 1.1 x for some
    commands and NaN at 1.5 x (pitch) to 2.5 x (yaw), and a full-thrust yaw spin already shows a
    0.16 rad/s roll/pitch ripple at 0.9 x (at 0.1 s, the experiments' step, none).

    Returns ``(dt_max, reason)``; ``dt_max = inf`` when nothing limits the step. The bisection (a few
    dozen 12 x 12 eigen-decompositions on the host) runs once per distinct (parameter values,
    integrator, speeds, restoring): the result is memoised (:func:`stable_time_step_of_valid`).
    """
    validate_params(params)
    if is_traced(params):
        raise ValueError("params: stable_time_step needs concrete parameters (evaluate it outside jit)")
    return stable_time_step_of_valid(params, integrator, speeds, restoring)


class _ParamsKey:
    """Concrete :class:`VehicleParams` hashed and compared by value (each field's dtype, shape and bytes),
    so that equal parameters share one memo entry whatever array objects hold them."""

    __slots__ = ("params", "digest")

    def __init__(self, params: VehicleParams):
        self.params = params
        self.digest = tuple((str(a.dtype), a.shape, a.tobytes()) for a in map(np.asarray, jax.tree.leaves(params)))

    def __hash__(self):
        return hash(self.digest)

    def __eq__(self, other):
        return isinstance(other, _ParamsKey) and self.digest == other.digest


def stable_time_step_of_valid(params: VehicleParams, integrator: str = "semi_implicit_euler", speeds=None,
                              restoring: bool = True) -> tuple[float, str]:
    """:func:`stable_time_step` for parameters already checked by :func:`validate_params` (concrete):
    checks ``integrator`` and ``speeds`` and returns the memoised bound (the bisection runs once per
    distinct argument values; the memo holds the last 256)."""
    check_choice("integrator", integrator, INTEGRATORS)
    speeds = terminal_speeds(params) if speeds is None else np.abs(np.asarray(speeds, float))
    check_shape("speeds", speeds, (6,), what="per-DoF speeds [m/s, rad/s]")
    if np.any(np.isnan(speeds)) or np.any(np.isinf(speeds) & (np.asarray(params.quadratic_damping) > 0)):
        raise ValueError(f"speeds: expected finite speeds (inf only where a DoF has no quadratic damping), got {speeds}")
    key = _ParamsKey(params)
    return _memoised_stable_time_step(key, integrator, tuple(float(v) for v in speeds), bool(restoring))


@functools.lru_cache(maxsize=256)
def _memoised_stable_time_step(key: _ParamsKey, integrator: str, speeds: tuple[float, ...],
                               restoring: bool) -> tuple[float, str]:
    return bisect_stable_time_step(key.params, integrator, np.asarray(speeds), restoring)


def bisect_stable_time_step(params: VehicleParams, integrator: str, speeds: np.ndarray,
                            restoring: bool) -> tuple[float, str]:
    """The computation of :func:`stable_time_step` (no checks, no memo): ``speeds (6,)`` non-negative."""
    best, reason = np.inf, "nothing"
    if integrator == "rk4":
        tau = float(np.asarray(params.thruster_time_constant_s))
        best = RK4_REAL_AXIS_LIMIT * max(tau, 1e-6)
        reason = f"the thruster lag tau = {tau:g} s (RK4 is stable on f' = (u - f) / tau for dt <= 2.785 tau)"
    a = linearised_system(params, speeds, restoring)
    fastest = float(np.max(np.abs(np.linalg.eigvals(a))))
    if fastest > 0:
        low, high = 0.0, 0.25 / fastest
        while _radius(a, high, integrator)[0] <= 1.0 + 1e-9:
            low, high = high, 2.0 * high
            if high > 1e9:
                return float(best), reason
        while high - low > 1e-6 * high:
            middle = 0.5 * (low + high)
            low, high = (middle, high) if _radius(a, middle, integrator)[0] <= 1.0 + 1e-9 else (low, middle)
        if low < best:
            vector = _radius(a, high, integrator)[1]
            dof = int(np.argmax(vector[:6] + vector[6:]))
            best = low
            reason = (f"the {STABILITY_DOF_NAMES[dof]} mode (damping and restoring linearised at speed "
                      f"{speeds[dof]:.3g}, the fastest this DoF reaches)")
    return float(best), reason
