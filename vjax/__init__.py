"""vjax: a JAX reimplementation of the PANDORA valve-turning learning stack (Girona 500 I-AUV).

Layers (Ahmadzadeh et al., ICRA 2013, §III): imitation (extended DMP), reaction (RFDM fuzzy decision
maker, :mod:`vjax.fuzzy`), apprenticeship (tuning the RFDM on a tutor's commands, :mod:`vjax.tutor`,
:mod:`vjax.optim`).
"""

__version__ = "0.1.0"
