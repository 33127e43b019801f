"""The Girona 500 I-AUV: Fossen 6-DoF dynamics, five thrusters with health, integrators, original PID."""

from vjax.auv.integrators import SimulationConfig, VehicleState, initial_state, simulate
from vjax.auv.params import VehicleParams, cola2_params, geometric_added_mass_params, validate_health, validate_params

__all__ = ["SimulationConfig", "VehicleParams", "VehicleState", "cola2_params", "geometric_added_mass_params",
           "initial_state", "simulate", "validate_health", "validate_params"]
