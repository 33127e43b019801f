"""Layer 1, imitation: the extended DMP (Kormushev et al. 2011) learned from demonstrations."""

from vjax.dmp.frames import TargetFrame, points_from_frame, points_to_frame, pose8_from_frame, pose8_to_frame
from vjax.dmp.metrics import dtw_distance, final_point_error, swept_error_area, time_aligned_rmse
from vjax.dmp.model import DMPConfig, DMPModel, Demonstrations, fit_dmp, fit_from_arrays, fit_many, prepare_demonstrations, time_weights, wrap_angle
from vjax.dmp.rollout import RolloutConfig, RolloutState, Trajectory, initial_state, manipulator_command, reproduce, rollout

__all__ = [
    "DMPConfig", "DMPModel", "Demonstrations", "RolloutConfig", "RolloutState", "TargetFrame", "Trajectory",
    "dtw_distance", "final_point_error", "fit_dmp", "fit_from_arrays", "fit_many", "initial_state", "manipulator_command",
    "points_from_frame", "points_to_frame", "pose8_from_frame", "pose8_to_frame", "prepare_demonstrations",
    "reproduce", "rollout", "swept_error_area", "time_aligned_rmse", "time_weights", "wrap_angle",
]
