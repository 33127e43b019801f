"""Layer 3 optimisers behind one interface (:mod:`vjax.optim.base`): GD, CEM, CMA-ES, Price, SA, DE."""

from vjax.optim.base import OptimiserHistory, OptimiserResult
from vjax.optim.cem import CrossEntropyMethod
from vjax.optim.evosax_backed import CMAES, DifferentialEvolution, SimulatedAnnealing
from vjax.optim.gd import GradientDescent
from vjax.optim.price import ModifiedPrice

OPTIMISERS = {
    "gd": GradientDescent,
    "cem": CrossEntropyMethod,
    "cma_es": CMAES,
    "price": ModifiedPrice,
    "sa": SimulatedAnnealing,
    "de": DifferentialEvolution,
}


def make_optimiser(name: str, **settings):
    """Build an optimiser by name (``gd``, ``cem``, ``cma_es``, ``price``, ``sa``, ``de``)."""
    key = name.lower().replace("-", "_")
    if key not in OPTIMISERS:
        raise ValueError(f"unknown optimiser {name!r}; expected one of {sorted(OPTIMISERS)}")
    return OPTIMISERS[key](**settings)


__all__ = [
    "CMAES", "CrossEntropyMethod", "DifferentialEvolution", "GradientDescent", "ModifiedPrice", "OPTIMISERS",
    "OptimiserHistory", "OptimiserResult", "SimulatedAnnealing", "make_optimiser",
]
