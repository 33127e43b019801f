"""State estimation and simulated sensors for the valve-turning mission (issue 12).

:mod:`vjax.estimation.ekf`: the EKF of Carrera et al. 2012 §3.1 (constant acceleration, camera + AHRS,
multi-rate by masks, innovation gate) and the valve-frame transform (2012 eq. 1).
:mod:`vjax.estimation.sensors`: camera, AHRS/IMU and force-torque sensor models (noise, rates, drop-outs).
"""

from vjax.estimation.ekf import (
    CHI2_3DOF_999,
    EKFParams,
    EKFResult,
    EKFState,
    ekf_filter,
    ekf_filter_batch,
    from_valve_frame,
    to_valve_frame,
    transition_matrices,
    valve_transform,
)
from vjax.estimation.sensors import (
    CameraConfig,
    FTConfig,
    IMUConfig,
    camera_measurements,
    ft_measurements,
    imu_measurements,
    in_field_of_view,
)

__all__ = [
    "CHI2_3DOF_999", "CameraConfig", "EKFParams", "EKFResult", "EKFState", "FTConfig", "IMUConfig",
    "camera_measurements", "ekf_filter", "ekf_filter_batch", "from_valve_frame", "ft_measurements",
    "imu_measurements", "in_field_of_view", "to_valve_frame", "transition_matrices", "valve_transform",
]
