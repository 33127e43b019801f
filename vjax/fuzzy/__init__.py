"""Layer 2, reaction: zero-order TSK fuzzy systems and the Reactive Fuzzy Decision Maker (RFDM)."""

from vjax.fuzzy.rfdm import (
    RFDM2_RULES,
    RFDM3_RULES,
    force_torque_level,
    rfdm2_hidden_reference,
    rfdm2_untuned,
    rfdm3_hidden_reference,
    rfdm3_untuned,
    rfdm_inputs_3,
    untuned_params,
)
from vjax.fuzzy.tsk import (
    RuleBase,
    TSKParams,
    from_vector,
    input_grid,
    make_params,
    memberships,
    normalised_firing_strengths,
    output_surface,
    to_vector,
    tsk_output,
    validate_inputs,
    validate_params,
)

__all__ = [
    "RFDM2_RULES", "RFDM3_RULES", "RuleBase", "TSKParams", "force_torque_level", "from_vector", "input_grid",
    "make_params", "memberships", "normalised_firing_strengths", "output_surface", "rfdm2_hidden_reference",
    "rfdm2_untuned", "rfdm3_hidden_reference", "rfdm3_untuned", "rfdm_inputs_3", "to_vector", "tsk_output",
    "untuned_params", "validate_inputs", "validate_params",
]
