"""Standard global-optimisation test functions with known optima (batched: ``(P, D) -> (P,)``).

Definitions and optima from Dixon & Szegoe (1978), "Towards Global Optimisation 2", and the Surjanovic &
Bingham virtual library of simulation experiments (sfu.ca/~ssurjano): Goldstein-Price, Branin,
Hartman 3 and 6, Shekel 5/7/10, plus Rosenbrock and the sphere.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class TestFunction:
    """A test problem: ``function (P, D) -> (P,)``, box ``[lower, upper]^D``, known global minimum."""

    __test__ = False  # not a pytest class

    name: str
    function: Callable
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    minimum: float
    minimiser: tuple[float, ...]

    @property
    def num_dims(self) -> int:
        return len(self.lower)

    def bounds(self, dtype=jnp.float32):
        return jnp.asarray(self.lower, dtype), jnp.asarray(self.upper, dtype)

    def solved(self, value, relative_tolerance: float = 1e-4, absolute_tolerance: float = 1e-4):
        """Success criterion of Dixon & Szegoe style studies: |f - f*| <= atol + rtol |f*|."""
        return jnp.abs(value - self.minimum) <= absolute_tolerance + relative_tolerance * abs(self.minimum)


def goldstein_price(x):
    x1, x2 = x[..., 0], x[..., 1]
    a = 1 + (x1 + x2 + 1) ** 2 * (19 - 14 * x1 + 3 * x1**2 - 14 * x2 + 6 * x1 * x2 + 3 * x2**2)
    b = 30 + (2 * x1 - 3 * x2) ** 2 * (18 - 32 * x1 + 12 * x1**2 + 48 * x2 - 36 * x1 * x2 + 27 * x2**2)
    return a * b


def branin(x):
    x1, x2 = x[..., 0], x[..., 1]
    b, c, r, s, t = 5.1 / (4 * np.pi**2), 5 / np.pi, 6.0, 10.0, 1 / (8 * np.pi)
    return (x2 - b * x1**2 + c * x1 - r) ** 2 + s * (1 - t) * jnp.cos(x1) + s


_HARTMAN_ALPHA = np.array([1.0, 1.2, 3.0, 3.2])
_HARTMAN3_A = np.array([[3.0, 10, 30], [0.1, 10, 35], [3.0, 10, 30], [0.1, 10, 35]])
_HARTMAN3_P = 1e-4 * np.array([[3689, 1170, 2673], [4699, 4387, 7470], [1091, 8732, 5547], [381, 5743, 8828]])
_HARTMAN6_A = np.array(
    [[10, 3, 17, 3.5, 1.7, 8], [0.05, 10, 17, 0.1, 8, 14], [3, 3.5, 1.7, 10, 17, 8], [17, 8, 0.05, 10, 0.1, 14]]
)
_HARTMAN6_P = 1e-4 * np.array(
    [
        [1312, 1696, 5569, 124, 8283, 5886],
        [2329, 4135, 8307, 3736, 1004, 9991],
        [2348, 1451, 3522, 2883, 3047, 6650],
        [4047, 8828, 8732, 5743, 1091, 381],
    ]
)


def _hartman(x, a, p):
    inner = jnp.sum(a * (x[..., None, :] - p) ** 2, axis=-1)
    return -jnp.sum(_HARTMAN_ALPHA * jnp.exp(-inner), axis=-1)


def hartman3(x):
    return _hartman(x, _HARTMAN3_A, _HARTMAN3_P)


def hartman6(x):
    return _hartman(x, _HARTMAN6_A, _HARTMAN6_P)


_SHEKEL_A = np.array(
    [[4, 4, 4, 4], [1, 1, 1, 1], [8, 8, 8, 8], [6, 6, 6, 6], [3, 7, 3, 7],
     [2, 9, 2, 9], [5, 5, 3, 3], [8, 1, 8, 1], [6, 2, 6, 2], [7, 3.6, 7, 3.6]], dtype=float
)
_SHEKEL_C = np.array([0.1, 0.2, 0.2, 0.4, 0.4, 0.6, 0.3, 0.7, 0.5, 0.5])


def shekel(x, m: int = 10):
    diff = x[..., None, :] - _SHEKEL_A[:m]
    return -jnp.sum(1.0 / (jnp.sum(diff**2, axis=-1) + _SHEKEL_C[:m]), axis=-1)


def rosenbrock(x):
    return jnp.sum(100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2, axis=-1)


def sphere(x):
    return jnp.sum(x**2, axis=-1)


TEST_FUNCTIONS = {
    "goldstein_price": TestFunction("goldstein_price", goldstein_price, (-2.0, -2.0), (2.0, 2.0), 3.0, (0.0, -1.0)),
    "branin": TestFunction("branin", branin, (-5.0, 0.0), (10.0, 15.0), 0.397887357729738, (np.pi, 2.275)),
    "hartman3": TestFunction(
        "hartman3", hartman3, (0.0,) * 3, (1.0,) * 3, -3.86278214782076, (0.114614, 0.555649, 0.852547)
    ),
    "hartman6": TestFunction(
        "hartman6", hartman6, (0.0,) * 6, (1.0,) * 6, -3.32236801141551,
        (0.20169, 0.150011, 0.476874, 0.275332, 0.311652, 0.6573),
    ),
    "shekel5": TestFunction("shekel5", lambda x: shekel(x, 5), (0.0,) * 4, (10.0,) * 4, -10.1531996790582, (4.0,) * 4),
    "shekel7": TestFunction("shekel7", lambda x: shekel(x, 7), (0.0,) * 4, (10.0,) * 4, -10.4029405668187, (4.0,) * 4),
    "shekel10": TestFunction(
        "shekel10", lambda x: shekel(x, 10), (0.0,) * 4, (10.0,) * 4, -10.5364098166920, (4.0,) * 4
    ),
    "rosenbrock5": TestFunction("rosenbrock5", rosenbrock, (-2.048,) * 5, (2.048,) * 5, 0.0, (1.0,) * 5),
    "sphere5": TestFunction("sphere5", sphere, (-5.0,) * 5, (5.0,) * 5, 0.0, (0.0,) * 5),
}
