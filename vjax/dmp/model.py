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
from vjax.validation import check_array, check_finite, check_instance, check_int, check_range, check_shape, is_traced, shape_of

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
    """h_i(t), eq. 1: normalised Gaussian weights ``(..., K)`` for times ``t (...)``, stable (log-sum-exp).

    ``time_centres``: ``(K,)`` [s]; ``time_width``: ``()`` sigma^T > 0 [s] (checked where concrete)."""
    check_shape("time_centres", time_centres, (None,), what="the K Gaussian centres [s]")
    check_shape("time_width", time_width, (), what="one common width [s]")
    check_range("time_width", time_width, 0.0, None, lo_open=True)
    check_finite("t", t)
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
    config = _check_config(config)
    for name, value in (("times", times), ("positions", positions)):
        if isinstance(value, (np.ndarray, jax.Array)) or not isinstance(value, Sequence) or isinstance(value, str):
            raise TypeError(f"{name}: expected a sequence (list) of M arrays, one per demonstration, got "
                            f"{type(value).__name__}{f' of shape {np.shape(value)}' if hasattr(value, 'shape') else ''}"
                            f" (for one demonstration pass [{name[:-1]}])")
    if len(positions) < 1 or len(times) != len(positions):
        raise ValueError(f"positions, times: need M >= 1 demonstrations with one time array each, got "
                         f"{len(positions)} positions and {len(times)} time arrays")
    for m, (p, t) in enumerate(zip(positions, times)):
        shape_of(f"positions[{m}]", p)
        shape_of(f"times[{m}]", t)
    arrays = [np.asarray(p, dtype=float) for p in positions]
    stamps = [np.asarray(t, dtype=float) for t in times]
    dims = {a.shape[1] if a.ndim == 2 else None for a in arrays}
    if None in dims or len(dims) != 1 or 0 in dims:
        raise ValueError(f"positions: every demonstration must be (T_m, D) with the same D >= 1; got shapes "
                         f"{[a.shape for a in arrays]}")
    (num_dims,) = dims
    for m, (a, t) in enumerate(zip(arrays, stamps)):
        if a.shape[0] < 2:
            raise ValueError(f"positions[{m}]: expected at least 2 samples, got {a.shape[0]} (shape {a.shape})")
        if t.shape != (a.shape[0],):
            raise ValueError(f"times[{m}]: expected shape ({a.shape[0]},) to match positions[{m}], got {t.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"positions[{m}]: expected finite values, got {int(np.sum(~np.isfinite(a)))} NaN or inf "
                             f"entries")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"times[{m}]: expected finite values, got {int(np.sum(~np.isfinite(t)))} NaN or inf entries")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"times[{m}]: time stamps must be strictly increasing")
    if any(not 0 <= d < num_dims for d in config.angle_dims):
        raise ValueError(f"config.angle_dims: {config.angle_dims} out of range for D = {num_dims}")
    for name, given in (("velocities", velocities), ("accelerations", accelerations)):
        if given is not None:
            if isinstance(given, (np.ndarray, jax.Array)) or len(given) != len(arrays):
                raise ValueError(f"{name}: expected a sequence of {len(arrays)} arrays matching the positions, got "
                                 f"{type(given).__name__}")
            for m, (g, a) in enumerate(zip(given, arrays)):
                check_array(f"{name}[{m}]", g, a.shape, what=f"the shape of positions[{m}]")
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


def _check_config(config) -> DMPConfig:
    config = DMPConfig() if config is None else config
    check_instance("config", config, DMPConfig)
    return config


def validate_demonstrations(demos: Demonstrations, batched: bool = False) -> None:
    """Shapes of padded :class:`Demonstrations` (``(M, L)`` time and mask, ``(M, L, D)`` the rest; one more
    leading axis B when ``batched``), and finite values where concrete (:mod:`vjax.validation`)."""
    check_instance("demos", demos, Demonstrations)
    lead = (None,) if batched else ()
    grid = check_shape("demos.time", demos.time, lead + (None, None), what="M demonstrations x L samples")
    shape = check_shape("demos.position", demos.position, grid + (None,), what="time's shape x D dimensions")
    if shape[-1] < 1 or shape[-2] < 2 or shape[-3] < 1:
        raise ValueError(f"demos: expected M >= 1 demonstrations of L >= 2 samples in D >= 1 dimensions, got "
                         f"M = {shape[-3]}, L = {shape[-2]}, D = {shape[-1]}")
    check_shape("demos.mask", demos.mask, grid, what="the shape of demos.time")
    for name in ("velocity", "acceleration"):
        check_shape(f"demos.{name}", getattr(demos, name), shape, what="the shape of demos.position")
    for name in ("time", "position", "velocity", "acceleration", "mask"):
        check_finite(f"demos.{name}", getattr(demos, name))


def distinct_sample_times(demos: Demonstrations, config: DMPConfig) -> np.ndarray:
    """The number of distinct (time-aligned) time stamps among the existing samples of concrete
    ``demos`` (``()``, or ``(B,)`` for a batch of skills with leaves ``(B, M, L, ...)``): the rank of the
    regression matrix H of eq. 2 when it has at least as many columns (:func:`check_supported_gaussians`).
    Times closer than 1e-9 of the duration count as one."""
    time, mask = np.asarray(demos.time, float), np.asarray(demos.mask) > 0
    duration_each = np.max(np.where(mask, time, 0.0), axis=-1)  # (..., M)
    t_final = np.mean(duration_each, axis=-1)  # (...)
    if config.rescale_time:
        time = time / (duration_each / t_final[..., None])[..., None]
    scaled = np.where(mask, time / t_final[..., None, None], np.nan).reshape(*time.shape[:-2], -1)
    ordered = np.sort(scaled, axis=-1)  # NaN (padding) last
    steps = np.diff(ordered, axis=-1) > 1e-9
    return np.sum(steps, axis=-1) + np.any(np.isfinite(ordered), axis=-1)


def check_supported_gaussians(demos: Demonstrations, config: DMPConfig) -> None:
    """Raise ``ValueError`` when the data cannot determine ``config.num_gaussians`` attractors.

    The least-squares attractors mu = H^+ Y (eq. 2-3) are unique iff H ``(N, K)``, h_i(t_j), has full
    column rank K. Its rows are the Gaussians N(t_j; mu_k, sigma) (distinct centres, one width) scaled
    by the positive normaliser of eq. 1; the Gaussian kernel matrix exp(-(t_j - c_k)^2 / 2 sigma^2) =
    diag(e^{-t_j^2/2s^2}) [e^{t_j c_k / s^2}] diag(e^{-c_k^2/2s^2}) is a generalised Vandermonde matrix
    of distinct nodes, strictly totally positive (Karlin 1968, "Total Positivity"; Gantmacher and
    Krein), so every K x K minor of rows at distinct times is non-zero, and rows at equal times are
    equal. Hence rank H = min(K, n_t) with n_t the number of distinct aligned sample times
    (:func:`distinct_sample_times`): the condition is K <= n_t. The consistent re-fit (module
    docstring) has design matrix (H (x) I_D) blockdiag(K_i^P) with every K_i^P invertible, so the same
    condition makes it full rank. With K > n_t the fit is underdetermined and only its 1e-10 ridge
    picks a solution: in float32 K = 200 on 50 samples gives NaN attractors, K = 51 attractors 20x
    outside the data. Given finite attractors the covariances of eq. 4 are finite, and the relative
    regularisation keeps them invertible. Skipped for traced ``demos``.
    """
    if is_traced(demos):
        return
    k = int(config.num_gaussians)
    counts = np.atleast_1d(distinct_sample_times(demos, config))
    distinct = int(counts.min())
    if k > distinct:
        where = f" (skill {int(np.argmin(counts))} of the batch)" if counts.size > 1 else ""
        raise ValueError(
            f"config.num_gaussians: expected K <= {distinct}, the number of distinct (time-aligned) sample times "
            f"in the demonstrations{where} (least squares for K attractors needs rank(H) = K, and rank(H) = "
            f"min(K, distinct times)), got K = {k}; use fewer Gaussians or more samples")


def _check_fitted(model: "DMPModel", config: DMPConfig) -> None:
    for name in ("attractors", "stiffness", "damping"):
        value = np.asarray(getattr(model, name))
        if not np.all(np.isfinite(value)):
            raise ValueError(
                f"the fit produced {int(np.sum(~np.isfinite(value)))} non-finite {name} (K = {config.num_gaussians}, "
                f"dtype {value.dtype}): the demonstrations are too degenerate for this K (e.g. no motion, or "
                f"samples clustered in time); use fewer Gaussians, more evenly sampled demonstrations or float64")


def fit_from_arrays(demos: Demonstrations, config: DMPConfig) -> DMPModel:
    """Fit a :class:`DMPModel` to padded demonstrations: pure, jittable (``config`` static), vmappable.

    Validates shapes always and, for concrete ``demos``, finite values and the Gaussian limit of
    :func:`check_supported_gaussians` (inside ``jit``/``vmap`` those are the caller's job:
    :func:`fit_dmp` and :func:`prepare_demonstrations` do them)."""
    _check_config(config)
    validate_demonstrations(demos)
    check_supported_gaussians(demos, config)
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
    Raises:
      ValueError / TypeError for bad demonstrations (:func:`prepare_demonstrations`), for more Gaussians
      than the data determine (:func:`check_supported_gaussians`) and, as a last guard, when the fit
      comes out non-finite.
    """
    config = _check_config(config)
    demos = prepare_demonstrations(times, positions, velocities, accelerations, config)
    check_supported_gaussians(demos, config)
    model = _fit_jit(demos, config)
    _check_fitted(model, config)
    return model


_fit_jit = jax.jit(fit_from_arrays, static_argnums=1)


def fit_many(demos: Demonstrations, config: DMPConfig, chunk_size: int = 1024) -> DMPModel:
    """Fit a batch of skills ``demos`` (every leaf with a leading axis B) in chunks of ``chunk_size``
    (``lax.map`` over vmapped chunks), so memory stays bounded for very large B (the consistent solve
    holds an (N, D, K D) design matrix per skill). Jittable with ``config`` and ``chunk_size`` static.
    Shapes are validated (and, for concrete ``demos``, finite values and the Gaussian limit of every skill)."""
    _check_config(config)
    validate_demonstrations(demos, batched=True)
    check_int("chunk_size", chunk_size, 1)
    check_supported_gaussians(demos, config)
    return jax.lax.map(lambda d: fit_from_arrays(d, config), demos, batch_size=chunk_size)
