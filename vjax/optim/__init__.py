"""Layer 3 optimisers behind one interface (:mod:`vjax.optim.base`): GD, CEM, CMA-ES (with IPOP / BIPOP
restarts), OpenAI-ES, Modified Price, CRS2 with local mutation, SA, DE. Every result carries an
:class:`OptimiserStatus`; :func:`status_summary` says in one line what is wrong with a run (None if nothing)."""

from vjax.optim.base import OptimiserHistory, OptimiserResult, OptimiserStatus, status_summary
from vjax.optim.cem import CrossEntropyMethod
from vjax.optim.evosax_backed import CMAES, DifferentialEvolution, OpenES, SimulatedAnnealing
from vjax.optim.gd import GradientDescent
from vjax.optim.price import ControlledRandomSearch, ModifiedPrice

OPTIMISERS = {
    "gd": GradientDescent,
    "cem": CrossEntropyMethod,
    "cma_es": CMAES,
    "openes": OpenES,
    "price": ModifiedPrice,
    "crs2_lm": ControlledRandomSearch,
    "sa": SimulatedAnnealing,
    "de": DifferentialEvolution,
}


def make_optimiser(name: str, **settings):
    """Build an optimiser by name (``gd``, ``cem``, ``cma_es``, ``openes``, ``price``, ``crs2_lm``, ``sa``, ``de``)."""
    if not isinstance(name, str):
        raise TypeError(f"optimiser name must be a string, got {name!r}")
    key = name.lower().replace("-", "_")
    if key not in OPTIMISERS:
        raise ValueError(f"unknown optimiser {name!r}; expected one of {sorted(OPTIMISERS)}")
    return OPTIMISERS[key](**settings)


__all__ = [
    "CMAES", "ControlledRandomSearch", "CrossEntropyMethod", "DifferentialEvolution", "GradientDescent",
    "ModifiedPrice", "OPTIMISERS", "OpenES", "OptimiserHistory", "OptimiserResult", "OptimiserStatus",
    "SimulatedAnnealing", "make_optimiser", "status_summary",
]
