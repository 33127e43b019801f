"""Linear policies on a Fourier basis, u = Pi(chi | theta) = theta^T Phi(chi) (Konidaris, Osentoski &
Thomas 2011, "Value function approximation in reinforcement learning using the Fourier basis"), as in
Kormushev et al., "Robot Learning for Persistent Autonomy" §4.4-4.5:

* ``"constant"``: one value per working thruster (2 parameters with 2 working thrusters);
* ``"time"``: phi_c(t) = cos(pi c t / T), c = 0..order (order 3: 4 per thruster, 8 in all);
* ``"state"``: the *independent* Fourier basis of order n over k normalised state variables,
  phi = [1, cos(pi c chi_j) for j = 1..k, c = 1..n], i.e. 1 + n k per thruster. With n = 3 and the k = 5
  horizontal-plane variables chi = (x, y, psi, u, v) this is the chapter's 16 per thruster, 32 for two
  working thrusters (its count fixes the reading: the coupled basis would have 4^k terms).

Angles among the state variables (the yaw psi of :func:`horizontal_observation`, which grows without
bound when a vehicle with a broken thruster spins) are wrapped to [-pi, pi) before the normalisation,
so the policy is 2 pi-periodic in them; on [-pi, pi) the features are the chapter's. (The half-range
cosines with odd c differ at chi = 0 and 1, so the features of an angle jump where psi crosses +-pi.)

Outputs are normalised setpoints saturated to [-1, 1] (the thrusters' range after
:func:`vjax.auv.thrusters.setpoint_to_force`); the broken thruster gets no parameters.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from vjax.numerics import matmul

POLICY_KINDS = ("constant", "time", "state")


@dataclasses.dataclass(frozen=True)
class FourierPolicy:
    """Static structure of a policy.

    Attributes:
      kind: ``"constant"``, ``"time"`` or ``"state"``.
      num_outputs: number of controlled (working) thrusters.
      order: Fourier order n >= 0.
      horizon_s: T, the time normalisation of the time basis.
      state_low / state_high: the box that normalises chi to [0, 1] (clipped), one pair per variable.
      angle_variables: indices of the state variables that are angles [rad], wrapped to [-pi, pi)
        before the normalisation. Default (None): ``(2,)``, the yaw of :func:`horizontal_observation`,
        when there are 5 state variables (the horizontal observation), else ``()``.
    """

    kind: str = "state"
    num_outputs: int = 2
    order: int = 3
    horizon_s: float = 60.0
    state_low: tuple[float, ...] = (-2.0, -3.5, -np.pi, -1.0, -1.0)
    state_high: tuple[float, ...] = (5.0, 3.5, np.pi, 1.0, 1.0)
    angle_variables: tuple[int, ...] | None = None

    def __post_init__(self):
        if self.kind not in POLICY_KINDS:
            raise ValueError(f"unknown policy kind {self.kind!r}; expected one of {POLICY_KINDS}")
        if int(self.order) < 0:
            raise ValueError(f"the Fourier order must be >= 0, got {self.order}")
        if self.num_outputs < 1:
            raise ValueError(f"num_outputs must be >= 1, got {self.num_outputs}")
        if len(self.state_low) != len(self.state_high) or any(
                lo >= hi for lo, hi in zip(self.state_low, self.state_high)):
            raise ValueError("state_low and state_high must have equal length and low < high")
        k = len(self.state_low)
        angles = ((2,) if k == 5 else ()) if self.angle_variables is None else self.angle_variables
        try:
            angles = tuple(sorted({int(i) for i in angles}))
        except (TypeError, ValueError) as error:
            raise TypeError(f"angle_variables must be a tuple of integer indices, got {self.angle_variables!r}") \
                from error
        if any(i < 0 or i >= k for i in angles):
            raise ValueError(f"angle_variables must be indices in [0, {k}) of the {k} state variables, "
                             f"got {self.angle_variables!r}")
        object.__setattr__(self, "angle_variables", angles)

    @property
    def num_features(self) -> int:
        if self.kind == "constant":
            return 1
        if self.kind == "time":
            return self.order + 1
        return 1 + self.order * len(self.state_low)

    @property
    def num_parameters(self) -> int:
        return self.num_features * self.num_outputs


def features(policy: FourierPolicy, observation, time):
    """Phi ``(num_features,)`` for a state observation ``(k,)`` and a time [s]."""
    dtype = jnp.asarray(observation).dtype
    if policy.kind == "constant":
        return jnp.ones(1, dtype)
    if policy.kind == "time":
        c = jnp.arange(policy.order + 1, dtype=dtype)
        return jnp.cos(jnp.pi * c * time / policy.horizon_s)
    low, high = jnp.asarray(policy.state_low, dtype), jnp.asarray(policy.state_high, dtype)
    if policy.angle_variables:
        is_angle = np.zeros(len(policy.state_low), bool)
        is_angle[list(policy.angle_variables)] = True
        observation = jnp.where(is_angle, wrap_angle(observation), observation)
    chi = jnp.clip((observation - low) / (high - low), 0.0, 1.0)
    c = jnp.arange(1, policy.order + 1, dtype=dtype)
    return jnp.concatenate([jnp.ones(1, dtype), jnp.cos(jnp.pi * chi[:, None] * c[None, :]).ravel()])


def policy_output(policy: FourierPolicy, theta, observation, time):
    """Setpoints ``(num_outputs,)`` in [-1, 1] = clip(theta^T Phi); ``theta (num_parameters,)``."""
    weights = theta.reshape(policy.num_outputs, policy.num_features)
    return jnp.clip(matmul(weights, features(policy, observation, time)), -1.0, 1.0)


def wrap_angle(angle):
    """``angle`` [rad] wrapped to [-pi, pi) (any shape): angle - 2 pi floor((angle + pi) / (2 pi))."""
    return angle - 2 * np.pi * jnp.floor((angle + np.pi) / (2 * np.pi))


def horizontal_observation(eta, nu):
    """chi = (x, y, psi, u, v) ``(5,)``: the horizontal-plane state the state-dependent policy sees. psi
    is the integrated yaw (not wrapped here); the policy wraps it (``FourierPolicy.angle_variables``)."""
    return jnp.stack([eta[0], eta[1], eta[5], nu[0], nu[1]])


def policy_output_components(policy: FourierPolicy, theta: list, observation: list, time) -> list:
    """:func:`policy_output` over lists of arrays of one shape (one entry per parameter / state
    variable, e.g. ``(N,)`` lanes): the form that the fleet and fused recovery episodes run.

    ``theta``: ``num_parameters`` arrays (row-major ``(num_outputs, num_features)``); ``observation``:
    the ``k`` state variables (angles as integrated: they are wrapped here, as in :func:`features`);
    ``time`` [s]. Returns ``num_outputs`` setpoints in [-1, 1]."""
    if len(theta) != policy.num_parameters:
        raise ValueError(f"the policy has {policy.num_parameters} parameters, got {len(theta)}")
    if policy.kind == "constant":
        phi = [1.0]
    elif policy.kind == "time":
        phi = [jnp.cos(jnp.pi * float(c) * time / policy.horizon_s) for c in range(policy.order + 1)]
    else:
        phi = [1.0]
        for j, (value, low, high) in enumerate(zip(observation, policy.state_low, policy.state_high)):
            if j in policy.angle_variables:
                value = wrap_angle(value)
            chi = jnp.clip((value - low) / (high - low), 0.0, 1.0)
            phi += [jnp.cos(jnp.pi * chi * float(c)) for c in range(1, policy.order + 1)]
    outputs = []
    for o in range(policy.num_outputs):
        weights = theta[o * policy.num_features:(o + 1) * policy.num_features]
        total = weights[0] * phi[0]
        for w, f in zip(weights[1:], phi[1:]):
            total = total + w * f
        outputs.append(jnp.clip(total, -1.0, 1.0))
    return outputs
