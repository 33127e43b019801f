"""Learning the extended DMP: a mixture of PD attractors with full stiffness matrices.

Kormushev, Calinon & Caldwell (2011), "Imitation learning of positional and force skills demonstrated
via kinesthetic teaching and haptic input", Advanced Robotics 25(5), as written out by Carrera et al.
(2014), "An Intervention-AUV learns how to perform an underwater valve turning", §II-B, eq. 1-7, and
used by Ahmadzadeh et al. (ICRA 2013) §IV-B, eq. 1:

* K Gaussians in time, centres mu_i^T equally spaced over [0, t_final], one common standard
  deviation sigma^T = t_final / K (the papers' "Sigma^T = total time / K", read as a width);
  weights h_i(t) = N(t; mu_i^T, sigma^T) / sum_k N(t; mu_k^T, sigma^T) (eq. 1), a softmax in log space.
* Attractors by least squares on Y = xdd / kP + xd kV / kP + x, mu = H^+ Y (the nominal stiffness
  kP = (kP_min + kP_max) / 2 and kV = 2 sqrt(kP), eq. 2-3).
* Residual covariances Sigma_i = cov_j(h_i(t_j) (Y_j - mu_i)) (eq. 4-5); stiffness
  K_i^P = V_i D_i V_i^T from the eigen-decomposition of Sigma_i^-1 (symmetric: ``eigh``) with its
  eigenvalues rescaled linearly into [kP_min, kP_max], lambda_min / lambda_max taken over all
  attractors (eq. 6-7).
* Damping: ``"scalar"``: kV = 2 sqrt(kP) of the nominal stiffness (eq. 3); ``"matrix"``: per attractor
  K_i^V = 2 (K_i^P)^(1/2), critical damping of each attractor's own stiffness.

Two ways to place the attractors (``DMPConfig.method``):

* ``"literal"``: the papers' recipe, attractors from the nominal-stiffness regression; reproduction
  then uses the learned matrices, which loses accuracy when [kP_min, kP_max] is wide.
* ``"consistent"`` (default, see docs/benchmarks.md for the measurement): after the literal fit gives
  the stiffness, re-estimate the attractors by the least-squares solve that makes the reproduction
  equation itself fit the data: sum_i h_i K_i^P mu_i = xdd + K^V(t) xd + sum_i h_i K_i^P x.

Demonstrations of different lengths are padded and masked so that fitting is one jitted function of
arrays, vmappable over skills. Missing velocities and accelerations come from a local quadratic
(Savitzky-Golay style) fit over +-``smoothing_half_window`` samples using the real time stamps.
Angle dimensions are unwrapped along each demonstration before fitting.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vjax.numerics import einsum, matmul

DMP_METHODS = ("consistent", "literal")
DAMPING_KINDS = ("scalar", "matrix")


@dataclasses.dataclass(frozen=True)
class DMPConfig:
    """Static settings of the fit.

    Attributes:
      num_gaussians: K >= 1.
      kp_min, kp_max: stiffness range [1/s^2], 0 < kp_min <= kp_max.
      method: ``"consistent"`` or ``"literal"`` (module docstring).
      damping: ``"scalar"`` or ``"matrix"``.
      angle_dims: indices of dimensions that are angles [rad] (wrapped in reproduction).
      final_phase: s at t_final; alpha = -ln(final_phase) / t_final.
      smoothing_half_window: samples each side of the local quadratic differentiator.
      covariance_regularisation: added to each Sigma_i, relative to its trace / D.
      rescale_time: time-normalise every demonstration to the mean duration before fitting.
    """

    num_gaussians: int = 20
    kp_min: float = 20.0
    kp_max: float = 200.0
    method: str = "consistent"
    damping: str = "scalar"
    angle_dims: tuple[int, ...] = ()
    final_phase: float = 0.01
    smoothing_half_window: int = 3
    covariance_regularisation: float = 1e-6
    rescale_time: bool = True

    def __post_init__(self):
        if int(self.num_gaussians) < 1:
            raise ValueError(f"num_gaussians (K) must be >= 1, got {self.num_gaussians}")
        if not (self.kp_min > 0 and self.kp_max > 0):
            raise ValueError(f"kp_min and kp_max must be > 0, got {self.kp_min}, {self.kp_max}")
        if self.kp_min > self.kp_max:
            raise ValueError(f"kp_min ({self.kp_min}) must be <= kp_max ({self.kp_max})")
        if self.method not in DMP_METHODS:
            raise ValueError(f"unknown DMP method {self.method!r}; expected one of {DMP_METHODS}")
        if self.damping not in DAMPING_KINDS:
            raise ValueError(f"unknown damping {self.damping!r}; expected one of {DAMPING_KINDS}")
        if not 0 < self.final_phase < 1:
            raise ValueError(f"final_phase must be in (0, 1), got {self.final_phase}")
        if self.smoothing_half_window < 1:
            raise ValueError(f"smoothing_half_window must be >= 1, got {self.smoothing_half_window}")

    @property
    def nominal_stiffness(self) -> float:
        return 0.5 * (self.kp_min + self.kp_max)  # eq. 2 of Carrera et al. 2014


@struct.dataclass
class DMPModel:
    """A learned skill (D dimensions, K attractors).

    Attributes:
      time_centres: ``(K,)`` mu_i^T [s].
      time_width: ``()`` sigma^T [s].
      attractors: ``(K, D)`` mu_i^x.
      stiffness: ``(K, D, D)`` K_i^P, symmetric positive definite [1/s^2].
      damping: ``(K, D, D)`` K_i^V [1/s] (all equal to kV I for scalar damping).
      alpha: ``()`` canonical-system decay [1/s].
      duration: ``()`` t_final [s].
      angle_dims: static tuple of the angle dimensions (wrapped differences in reproduction).
    """

    time_centres: jax.Array
    time_width: jax.Array
    attractors: jax.Array
    stiffness: jax.Array
    damping: jax.Array
    alpha: jax.Array
    duration: jax.Array
    angle_dims: tuple[int, ...] = struct.field(pytree_node=False, default=())

    @property
    def angle_mask(self) -> jax.Array:
        """``(D,)`` 1.0 for angle dimensions."""
        mask = np.zeros(self.attractors.shape[-1])
        mask[list(self.angle_dims)] = 1.0
        return jnp.asarray(mask, self.attractors.dtype)

    @property
    def num_dims(self) -> int:
        return self.attractors.shape[-1]

    @property
    def goal(self) -> jax.Array:
        """Where the skill ends ``(D,)``: the equilibrium of the attractor mixture at t_final."""
        return equilibrium(self, self.duration)


@struct.dataclass
class Demonstrations:
    """M demonstrations padded to a common length L.

    Attributes:
      time: ``(M, L)`` [s], from 0 at each demonstration's start.
      position: ``(M, L, D)``.
      velocity, acceleration: ``(M, L, D)`` (estimated when not given).
      mask: ``(M, L)`` 1.0 where a sample exists.
    """

    time: jax.Array
    position: jax.Array
    velocity: jax.Array
    acceleration: jax.Array
    mask: jax.Array


def wrap_angle(angle):
    """Wrap to [-pi, pi)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def time_weights(t, time_centres, time_width):
    """h_i(t), eq. 1: normalised Gaussian weights ``(..., K)`` for times ``t (...)``, stable (log-sum-exp)."""
    t = jnp.asarray(t)
    return jax.nn.softmax(-0.5 * jnp.square((t[..., None] - time_centres) / time_width), axis=-1)


def equilibrium(model: "DMPModel", t):
    """The point where the mixture's pull vanishes at time ``t``: (sum_i h_i K_i)^-1 sum_i h_i K_i mu_i.

    (For angle dimensions this is taken without wrapping, which is exact when the attractors of the
    active Gaussians lie within pi of each other.)"""
    h = time_weights(t, model.time_centres, model.time_width)
    stiffness = einsum("k,kde->de", h, model.stiffness)
    pull = einsum("k,kde,ke->d", h, model.stiffness, model.attractors)
    return jnp.linalg.solve(stiffness, pull)


def local_quadratic_derivatives(time, position, mask, half_window: int):
    """Smoothed position, velocity and acceleration by a local quadratic least-squares fit.

    For each sample, fit p(t) = a + b (t - t_j) + c (t - t_j)^2 to the existing samples within
    ``half_window`` indices (time stamps may be uneven); return (a, b, 2c). Args: ``time (L,)``,
    ``position (L, D)``, ``mask (L,)``.
    """
    length = time.shape[0]
    offsets = jnp.arange(-half_window, half_window + 1)
    index = jnp.arange(length)[:, None] + offsets[None, :]
    inside = (index >= 0) & (index < length)
    index = jnp.clip(index, 0, length - 1)
    weight = (inside & (mask[index] > 0)).astype(position.dtype) * mask[:, None]
    dt = (time[index] - time[:, None]) * weight
    basis = jnp.stack([jnp.ones_like(dt), dt, dt**2], axis=-1) * weight[..., None]  # (L, W, 3)
    normal = einsum("lwa,lwb->lab", basis, basis) + 1e-12 * jnp.eye(3)
    rhs = einsum("lwa,lwd->lad", basis, position[index] * weight[..., None])
    coefficients = jnp.linalg.solve(normal, rhs)  # (L, 3, D)
    return coefficients[:, 0], coefficients[:, 1], 2.0 * coefficients[:, 2]


def _unwrap(angles, mask):
    """np.unwrap along axis 0 of ``(L,)``, respecting padding."""
    diffs = jnp.diff(angles, prepend=angles[:1])
    wrapped = wrap_angle(diffs) * mask
    return angles[0] + jnp.cumsum(wrapped)


def prepare_demonstrations(times: Sequence, positions: Sequence, velocities=None, accelerations=None,
                           config: DMPConfig | None = None) -> Demonstrations:
    """Validate and pad M demonstrations (the public boundary; raises ``ValueError``).

    Args:
      times: M arrays ``(T_m,)`` [s], strictly increasing.
      positions: M arrays ``(T_m, D)``.
      velocities / accelerations: optional, M arrays ``(T_m, D)``; estimated when None.
    """
    config = config or DMPConfig()
    if len(positions) < 1 or len(times) != len(positions):
        raise ValueError(f"need M >= 1 demonstrations with one time array each, got {len(positions)} "
                         f"positions and {len(times)} time arrays")
    arrays = [np.asarray(p, dtype=float) for p in positions]
    stamps = [np.asarray(t, dtype=float) for t in times]
    dims = {a.shape[1] if a.ndim == 2 else None for a in arrays}
    if None in dims or len(dims) != 1:
        raise ValueError(f"every demonstration must be (T_m, D) with the same D; got shapes {[a.shape for a in arrays]}")
    (num_dims,) = dims
    for m, (a, t) in enumerate(zip(arrays, stamps)):
        if a.shape[0] < 2:
            raise ValueError(f"demonstration {m} has {a.shape[0]} samples; at least 2 are needed")
        if t.shape != (a.shape[0],):
            raise ValueError(f"demonstration {m}: time has shape {t.shape}, expected ({a.shape[0]},)")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(t))):
            raise ValueError(f"demonstration {m} contains NaN or inf; expected finite positions and times")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"demonstration {m}: time stamps must be strictly increasing")
    if any(not 0 <= d < num_dims for d in config.angle_dims):
        raise ValueError(f"angle_dims {config.angle_dims} out of range for D = {num_dims}")
    for name, given in (("velocities", velocities), ("accelerations", accelerations)):
        if given is not None:
            if len(given) != len(arrays) or any(np.asarray(g).shape != a.shape for g, a in zip(given, arrays)):
                raise ValueError(f"{name} must match the positions' shapes")
            if not all(np.all(np.isfinite(g)) for g in given):
                raise ValueError(f"{name} contain NaN or inf")
    length = max(a.shape[0] for a in arrays)

    def pad(list_, width):
        out = np.zeros((len(list_), length) + width)
        for m, a in enumerate(list_):
            out[m, : a.shape[0]] = a
            out[m, a.shape[0]:] = a[-1]
        return out

    mask = np.zeros((len(arrays), length))
    for m, a in enumerate(arrays):
        mask[m, : a.shape[0]] = 1.0
    time = pad([t - t[0] for t in stamps], ())
    position = pad(arrays, (num_dims,))
    vel = None if velocities is None else pad([np.asarray(v, float) for v in velocities], (num_dims,))
    acc = None if accelerations is None else pad([np.asarray(v, float) for v in accelerations], (num_dims,))
    return _complete_demonstrations(jnp.asarray(time), jnp.asarray(position), jnp.asarray(mask), vel, acc, config)


def _complete_demonstrations(time, position, mask, velocity, acceleration, config: DMPConfig) -> Demonstrations:
    angle = np.zeros(position.shape[-1], bool)
    angle[list(config.angle_dims)] = True
    if angle.any():
        unwrapped = jax.vmap(jax.vmap(_unwrap, in_axes=(1, None), out_axes=1))(position, mask)
        position = jnp.where(jnp.asarray(angle), unwrapped, position)
    if velocity is None or acceleration is None:
        _, v_est, a_est = jax.vmap(lambda t, p, m: local_quadratic_derivatives(t, p, m, config.smoothing_half_window))(
            time, position, mask)
        velocity = v_est if velocity is None else jnp.asarray(velocity)
        acceleration = a_est if acceleration is None else jnp.asarray(acceleration)
    return Demonstrations(time=time, position=position, velocity=jnp.asarray(velocity),
                          acceleration=jnp.asarray(acceleration), mask=mask)


def _time_basis(demos: Demonstrations, config: DMPConfig):
    """Aligned times ``(M, L)``, velocity/acceleration scaled to them, t_final, centres, width."""
    duration_each = jnp.max(demos.time * demos.mask, axis=1)  # (M,)
    t_final = jnp.mean(duration_each)
    if config.rescale_time:
        factor = (duration_each / t_final)[:, None]
        time = demos.time / factor
        velocity = demos.velocity * factor[..., None]
        acceleration = demos.acceleration * (factor**2)[..., None]
    else:
        time, velocity, acceleration = demos.time, demos.velocity, demos.acceleration
    k = config.num_gaussians
    centres = jnp.linspace(0.0, 1.0, k) * t_final if k > 1 else jnp.full((1,), 0.5) * t_final
    width = t_final / k
    return time, velocity, acceleration, t_final, centres, width


def _rescale_eigenvalues(eigenvalues, config: DMPConfig):
    """Eq. 7: map eigenvalues (of Sigma_i^-1, all attractors) linearly into [kp_min, kp_max]."""
    low, high = eigenvalues.min(), eigenvalues.max()
    span = high - low
    unit = jnp.where(span > 0, (eigenvalues - low) / jnp.where(span > 0, span, 1.0), 0.5)
    return config.kp_min + (config.kp_max - config.kp_min) * unit


def _stiffness_from_residuals(h, y, attractors, mask, config: DMPConfig):
    """Eq. 4-7: residual covariances -> full stiffness matrices ``(K, D, D)``."""
    weights = mask / jnp.maximum(mask.sum(), 1.0)
    residual = h[:, :, None] * (y[:, None, :] - attractors[None])  # (N, K, D), eq. 5
    mean = einsum("n,nkd->kd", weights, residual)
    centred = (residual - mean) * jnp.sqrt(weights)[:, None, None]
    covariance = einsum("nkd,nke->kde", centred, centred)  # eq. 4
    dims = covariance.shape[-1]
    scale = jnp.trace(covariance, axis1=-2, axis2=-1)[:, None, None] / dims
    covariance = covariance + (config.covariance_regularisation * scale + 1e-300) * jnp.eye(dims)
    variances, vectors = jnp.linalg.eigh(covariance)
    inverse_eigenvalues = 1.0 / variances  # eigenvalues of Sigma_i^-1, same eigenvectors
    d = _rescale_eigenvalues(inverse_eigenvalues, config)
    return einsum("kij,kj,klj->kil", vectors, d, vectors)  # eq. 6, V D V^T


def _damping(stiffness, config: DMPConfig):
    k, dims = stiffness.shape[0], stiffness.shape[-1]
    if config.damping == "scalar":
        return jnp.broadcast_to(2.0 * jnp.sqrt(config.nominal_stiffness) * jnp.eye(dims), (k, dims, dims))
    values, vectors = jnp.linalg.eigh(stiffness)
    return einsum("kij,kj,klj->kil", vectors, 2.0 * jnp.sqrt(jnp.maximum(values, 0.0)), vectors)


def _consistent_attractors(h, x, xd, xdd, mask, stiffness, damping, ridge: float = 1e-8):
    """Least-squares attractors given the stiffness: sum_i h_i K_i mu_i = xdd + K^V(t) xd + sum_i h_i K_i x."""
    n, k = h.shape
    dims = x.shape[-1]
    kv_t = einsum("nk,kde->nde", h, damping)
    kp_t = einsum("nk,kde->nde", h, stiffness)
    b = xdd + einsum("nde,ne->nd", kv_t, xd) + einsum("nde,ne->nd", kp_t, x)  # (N, D)
    a = einsum("nk,kde->ndke", h, stiffness).reshape(n, dims, k * dims)  # A_j: (D, K D)
    a = a * mask[:, None, None]
    b = b * mask[:, None]
    normal = einsum("ndp,ndq->pq", a, a)
    rhs = einsum("ndp,nd->p", a, b)
    normal = normal + ridge * (jnp.trace(normal) / (k * dims)) * jnp.eye(k * dims)
    return jnp.linalg.solve(normal, rhs).reshape(k, dims)


def fit_from_arrays(demos: Demonstrations, config: DMPConfig) -> DMPModel:
    """Fit a :class:`DMPModel` to padded demonstrations: pure, jittable (``config`` static), vmappable."""
    time, velocity, acceleration, t_final, centres, width = _time_basis(demos, config)
    dims = demos.position.shape[-1]
    x = demos.position.reshape(-1, dims)
    xd = velocity.reshape(-1, dims)
    xdd = acceleration.reshape(-1, dims)
    mask = demos.mask.reshape(-1)
    h = time_weights(time.reshape(-1), centres, width) * mask[:, None]  # (N, K)
    kp = config.nominal_stiffness
    kv = 2.0 * jnp.sqrt(kp)
    y = xdd / kp + xd * kv / kp + x  # the regression target of Carrera et al. 2014
    normal = matmul(h.T, h) + 1e-10 * jnp.eye(h.shape[1]) * jnp.trace(matmul(h.T, h)) / h.shape[1]
    attractors = jnp.linalg.solve(normal, matmul(h.T, y * mask[:, None]))  # mu = H^+ Y
    stiffness = _stiffness_from_residuals(h, y, attractors, mask, config)
    damping = _damping(stiffness, config)
    if config.method == "consistent":
        attractors = _consistent_attractors(h, x, xd, xdd, mask, stiffness, damping)
    alpha = -jnp.log(config.final_phase) / t_final
    return DMPModel(time_centres=centres, time_width=jnp.asarray(width), attractors=attractors, stiffness=stiffness,
                    damping=damping, alpha=alpha, duration=t_final, angle_dims=tuple(config.angle_dims))


def fit_dmp(times: Sequence, positions: Sequence, config: DMPConfig | None = None, velocities=None,
            accelerations=None) -> DMPModel:
    """Learn a skill from M demonstrations of possibly different lengths (validated, then one jitted fit).

    Args:
      times: M arrays ``(T_m,)`` [s].
      positions: M arrays ``(T_m, D)`` (in the target frame, see :mod:`vjax.dmp.frames`).
      config: :class:`DMPConfig`.
    Returns:
      the :class:`DMPModel`.
    """
    config = config or DMPConfig()
    demos = prepare_demonstrations(times, positions, velocities, accelerations, config)
    return _fit_jit(demos, config)


_fit_jit = jax.jit(fit_from_arrays, static_argnums=1)


def fit_many(demos: Demonstrations, config: DMPConfig, chunk_size: int = 1024) -> DMPModel:
    """Fit a batch of skills ``demos`` (every leaf with a leading axis B) in chunks of ``chunk_size``
    (``lax.map`` over vmapped chunks), so memory stays bounded for very large B (the consistent solve
    holds an (N, D, K D) design matrix per skill). Jittable with ``config`` and ``chunk_size`` static."""
    return jax.lax.map(lambda d: fit_from_arrays(d, config), demos, batch_size=chunk_size)
