"""The complete autonomous valve-turning mission as one pure function of a PRNG key (issue 12).

``mission(key, config, model, rfdm2, rfdm3) -> Outcome`` runs, in the MJX world of :mod:`vjax.sim.env`,
the hierarchy of Kormushev et al., "Robot Learning for Persistent Autonomy" §2-3 with the parts of
Carrera et al. 2012 (EKF, valve frame), 2014 (8-DoF DMP, eq. 11) and Ahmadzadeh et al. 2013 (RFDM,
valve oscillation): every control step (``config.timestep * config.substeps`` s)

1. sensing (:mod:`.sensing`): camera (rate, noise, field of view, drop-outs, outliers), AHRS/IMU, F/T;
2. estimation: the EKF of the tip in the valve frame (or, ablation ``use_ekf=False``, the raw camera);
3. layer 2 (:mod:`.layer2`): RFDM-2 on (movement, delay) far from the valve, RFDM-3 on (distance,
   movement, gamma) near it and in contact, as the DMP's phase rate and direction (-1 retracts along
   the path); ``use_rfdm=False`` runs the plain DMP (decision 1, no abort);
4. layer 1: one step of the 8-DoF DMP (:mod:`.layer1`) in the estimated valve frame;
5. operational / tactical / strategic levels (:mod:`.operational`, :mod:`.tactical`, :mod:`.strategic`);
6. execution (:mod:`.execution`): vehicle station keeping + allocation (``recovery``: 1 the learned
   fault-recovery policy of :mod:`.recovery`, 2 the health-aware re-allocation, 3 its tip-point control), the arm by eq. 11 with
   limits, the hybrid force/motion push (chapter eq. 2; ablation ``use_force_control=False``: a position
   push ``push_depth_m`` into the handle);
7. one MJX world step (``substeps`` MuJoCo steps) with the disturbance push (the valve oscillation,
   :mod:`.plant`) and the grasp torque.

**Panel oscillation** (2013's disturbance): the MJCF's panel is fixed, so the world is simulated in the panel's
frame; a panel moving by o(t) = a sin(w t + phi) (1, cos(phi)/2, 0) in the ocean frame appears there as the
fictitious force -m o''(t) on the vehicle (m: rigid + added mass per axis; the arm's share is left out), and the
robot's navigation (ocean frame) sees its tip velocity plus o'(t). The relative movement input is the low-passed
navigation tip velocity minus the EKF's relative velocity: the valve's velocity as the robot estimates it.

**Grasp model** [EST, documented]: the MJCF's end-effector is a sphere on the wrist-roll axis, which
cannot transmit a torque about that axis by contact. While the tip is in contact with the handle within
``capture_radius_m`` of the valve axis (pushing with more than the contact threshold), the gripper is
taken as closed on the bar (a damped spring, ``grip_*``, :func:`vjax.mission.execution.grip_force`, holds the
tip on the valve axis through the tip Jacobian until the retract, and, ``grip_axial``, resists a pull-off along the
axis (off by default, see below): the enclosed bar cannot leave the jaws backwards; the push is the contact's; the
jaws' force passes the wrist F/T sensor, so it is in the reading) and a torsional spring ``grasp_stiffness`` between the wrist roll (since the
grasp) and the valve angle applies tau (saturated at ``grasp_torque_max_nm``: the jaw slips above it)
to the valve through ``qfrc_external`` and -tau to the roll joint; tau is added to the F/T torque about
the approach axis. A locked valve (``WorldParams.valve_locked``) does not move, tau saturates, gamma (eq. 3
with |T| about the valve axis by default, ``gamma_bending_weight``) rises, RFDM-3 retracts, and the tactical
level reports the valve blocked after ``max_retries``.

**Arm in contact**: the servo targets are the measured joints plus eq. 11's step (``servo_lead_rad`` 0, the
default): the arm has no memory of its reference, so each impact folds it back along the force-masked push axis
and it stays there (the tip drifts 5-12 cm off the handle face; the contact force chatters 0-40 N, above the
contact threshold 17-34 % of the contact time on a calm panel). With ``servo_lead_rad`` > 0 the targets are a
joint reference integrating eq. 11's rates, kept within that lead of the measured joints (the windup clamp), which
the servos hold with their stiffness: the arm is a stiff lever through which the vehicle pushes. Measured on 16
nominal trials (seed 0) with ``grip_axial`` 1: the contact held longer (above threshold median 27 % -> 40 % of the
contact time, mean normal force 7.0 -> 9.8 N for F_des 8 N), but the panel oscillation's push then reaches the wrist
sensor (filtered |F| up to 64 N), gamma exceeds 1 and the untuned RFDM-3 aborted three free valves under a 4.6-4.8 cm
oscillation (false blocked): 11/16 against 14/16. So both stay off by default until layer 3 tunes RFDM-3 for it.

**Randomised per trial** (:func:`sample_conditions`, all from ``key``): start pose about the nominal
(panel pose uncertainty, ``start_std_m``, ``start_yaw_std``), oscillation amplitude in [0,
``oscillation_max_m``] and frequency in ``oscillation_hz``, current of speed up to ``current_max_mps``
(horizontal, random direction), camera drop-out probability up to ``dropout_max``, valve friction in
``friction_range_nm``, each valve blocked with ``blocked_probability``, thruster health (one thruster
broken with ``broken_thruster``).

Outcome causes (:data:`CAUSES`): none (all valves turned), collision (the vehicle's bow within
``collision_clearance_m`` of the panel), force limit (the low-passed |F| > ``force_limit_n``), lost valve (no camera
sample for ``lost_s``), timeout, blocked valve (a valve reported blocked and it was), false blocked (a
free valve reported blocked), diverged (the world became non-finite). ``Outcome.closest_m`` says how close a
failure came: the tip's smallest distance to the handle it was working on.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vjax import validation
from vjax.dmp.frames import TargetFrame
from vjax.dmp.model import DMPModel
from vjax.dmp.rollout import initial_state, validate_model
from vjax.estimation.ekf import EKFParams
from vjax.fuzzy.rfdm import RFDM2_RULES, RFDM3_RULES, force_torque_level_raw
from vjax.fuzzy.tsk import TSKParams, validate_params as validate_tsk
from vjax.tutor import expert_force_threshold, human_policy_2, human_policy_3, turn_gammas
from vjax.sim.env import VALVE_DAMPING_NMS
from vjax.mission import execution, layer1, layer2, operational as op, plant, recovery, sensing, strategic, tactical

CAUSES = ("none", "collision", "force_limit", "lost_valve", "timeout", "blocked_valve", "false_blocked", "diverged")
NONE, COLLISION, FORCE_LIMIT, LOST_VALVE, TIMEOUT, BLOCKED_VALVE, FALSE_BLOCKED, DIVERGED = range(8)
BOW_M = 0.75  # [m] the hull's front ahead of the body origin (mjcf's visual hulls: 0.6 + 0.1535)


@dataclasses.dataclass(frozen=True)
class MissionConfig:
    """Static mission settings (units: s, m, rad, N). See the module docstring for the meaning."""

    valves: tuple = (1,)
    horizon_s: float = 90.0
    timestep: float = 0.01
    substeps: int = 5
    # operational
    desired_force_n: float = 8.0
    contact_threshold_n: float = 3.0
    force_limit_n: float = 80.0
    push_s: float = 1.5
    # [rad] the turn starts only with the heading within this of the valve axis (the reference's yaw): the wrist
    # rolls about the gripper's axis, so a grasp off the axis would twist the stem sideways [GUESS: no public
    # tolerance]. A healthy vehicle holds its yaw far inside it; with a surge thruster dead the tip-point
    # recovery (recovery 3) reaches the handle with the heading free and aligns on the held tip first
    turn_yaw_tolerance_rad: float = 0.2
    push_timeout_s: float = 6.0
    push_depth_m: float = 0.05
    contact_arm_kp: float = 20.0  # [1/s] the arm's tip gain in contact (1/dt: a stiff lateral hold)
    end_tolerance_m: float = 0.01  # [m] the skill has arrived when its tip reference is this close to its goal
    turn_angle_rad: float = float(np.pi / 2)
    roll_rate: float = 0.6
    turn_timeout_s: float = 8.0
    home_fraction: float = 0.5
    # [1/m^2] Ijspeert et al. 2013's phase stopping (§3.2, layer2.phase_stop): the DMP's phase rate is divided by
    # 1 + phase_stop_gain ||e||^2, e the executed pose minus the reference in the estimated valve frame (layer1.
    # tracking_error: vehicle x, y, z, yaw times the tip's lever arm, tip x, y, z [m]); 0: off (the old phase, bit
    # for bit). Off by default: nominal ||e|| is already 0.2-0.28 m at most (the vehicle PD's lag, mostly depth), and
    # a broken thruster does not just lag, it fails to converge even on a stalled reference (e 0.5-2 m, growing), so
    # stopping the phase turns false-blocked pushes into timeouts. Measured (seed 0; broken thruster 8 trials none /
    # learned policy / re-allocation; main and paper 16): gain 0: 1/8, 1/8, 1/8; main 14/16, paper 16/16 (median
    # 26.7 s). gain 8 (half speed at 0.35 m, 1.25x the largest nominal error): 2/8, 1/8, 0/8; 14/16, 16/16 (31.2 s).
    # gain 25: 0/8, 0/8, 0/8; main 12/16 (3 false blocked), paper 16/16 (36.6 s)
    phase_stop_gain: float = 0.0
    # grasp model
    capture_radius_m: float = 0.035
    grip_stiffness_npm: float = 1000.0  # [N/m] the closed jaws' lateral hold on the bar
    grip_damping_nspm: float = 60.0  # [N s/m]
    grip_force_max_n: float = 30.0  # [N] the jaws slip above it
    push_damping_nspm: float = 200.0  # [N s/m] surge damping of the push (free-space approach speed ~F/d)
    # [-] eq. 2's k_p (the chapter gives no value). Measured (untuned RFDMs; 'strong': the trials' conditions with the
    # oscillation redrawn in 4-5 cm at 0.20-0.25 Hz, the top of the randomised range): under a strong oscillation
    # the fictitious push (up to ~37 N) swings the contact force, the push's bending moment at the wrist raises
    # gamma (eq. 3: |T| ~1.5 N m, gamma ~1) and RFDM-3 aborts free valves (reported blocked). Seed 0, 16 trials,
    # main / strong: k_p 1: 14 / 4, 2: 14 / 5, 3: 15 / 10, 4: 14 / 6, 6: 12 / 4 (force limit, false blocked). Held
    # out, 32 trials: seed 1: k_p 1: 25 / 8, k_p 3: 26 / 14; seed 2: 24 / 7 and 24 / 16; the paper's condition (48
    # trials, seed 3): 48 / 48 both.
    # The other measurements quoted in this class and in the module docstring were made at k_p 1
    force_gain: float = 3.0
    force_smoothing: float = 1.0  # [-] the low-pass weight per step of the F/T force fed to eq. 2 (1: raw)
    # [rad] the arm's joint reference may lead the measured joints by at most this (the servo's windup clamp); the
    # reference integrates eq. 11's rates. 0 (default): target = measured q + qd dt (no memory). Module docstring:
    # 0.1 with grip_axial 1 holds the contact better but passes the oscillation's push to the wrist sensor, and the
    # untuned RFDM-3 then aborts free turns under a 4.6-4.8 cm oscillation (16 trials: 11/16 against 14/16)
    servo_lead_rad: float = 0.0
    # [rad] eq. 11's joint limits this far inside the ECA's stops (execution.arm_targets; 0: the stops themselves).
    # Under the strongest oscillation the turns the RFDM lost to the force limit had the shoulder (joint 2) pressed
    # past its stop (1.455-1.457 against 1.45 rad), which then passes the panel's push to the wrist sensor (raw |F|
    # 278-316 N). Measured at 0 and 0.05 (experiments/valve_mission.py, 1,000 trials, seed 0, H100, 2026-12-22;
    # docs/results/valve_mission_1000_seed0_h100_joint_margin_summary.json, and every condition at 0.05 in
    # ..._margin_default_summary.json): the main trials 890 -> 894 (force limits 8 -> 3), the strongest
    # oscillation 843 -> 879 (force limits 45 -> 3; the plain DMP there 888 -> 893), no force control 822 -> 868;
    # 128-trial probes (docs/results/strong_oscillation_probes.json): 0.1 turns no more than 0.05. The default since
    # the twentieth session: the 1,000-trial numbers of earlier sessions were measured at 0
    joint_margin_rad: float = 0.05
    grip_axial: float = 0.0  # [0 / 1] the closed jaws also resist pulling the tip off the bar along the axis
    grasp_stiffness: float = 20.0
    grasp_torque_max_nm: float = 3.0
    # tactical
    max_retries: int = 1
    blocked_fraction: float = 0.2
    # [-] r below it (for abort_hold_s) in contact aborts the attempt. The untuned RFDM-3 answers about -0.96 for a
    # blocked valve (the grasp torque saturates: gamma 1) and -0.5 to -0.8 while turning a free valve (gamma =
    # (F_des + beta (friction + damping roll_rate)) / F_max = 0.6-0.8 for friction 0.6-1.0 N m); at -0.6 the free
    # turn straddled the threshold (16 random trials, blocked_probability 0.3: 2 free valves reported blocked,
    # success 8/16; at -0.8: none, 10/16, the 5 blocked valves still reported; -0.85 let a blocked valve be forced
    # to 54 N low-passed)
    abort_threshold: float = -0.8
    # [s] how long r must stay below abort_threshold in contact to abort. A blocked valve holds gamma high for as
    # long as the wrist turns; the panel oscillation's push raises it for about half a period (2-2.5 s at the top
    # of the randomised 0.05-0.25 Hz, where the push, ~ amplitude x omega^2, is largest). Measured (untuned RFDMs,
    # 'strong' as force_gain's comment, 32 trials a set): 0.5 s: strong seeds 1 + 2: 45/64, held-out seeds 3 + 4:
    # 46/64; 2 s: 50/64 and 52/64 (3 s: 50/64 on seeds 1 + 2); the plain DMP 51/64 and 55/64; main seed 0: 31/32
    # and held-out seed 1: 27/32 (every free valve) for both, every blocked valve still reported
    abort_hold_s: float = 2.0
    # layer 2 inputs
    force_max_n: float = 30.0
    beta: float = 10.0
    # [-] in [0, 1]: gamma's |T| (eq. 3) weighs the wrist's bending moments (the F/T torque about the panel's y and
    # z axes) by it, |T| = sqrt(T_x^2 + w^2 (T_y^2 + T_z^2)) with x the valve (approach) axis
    # (vjax.fuzzy.rfdm.force_torque_level). 1 is the chapter's full |T|; 0 (default) keeps the torque about the
    # valve axis, the one a valve resists with: a blocked valve saturates it (grasp_torque_max_nm, gamma 1 alone),
    # while under a strong oscillation the push's bending moment (1.1-1.9 N m: 11-19 N of beta |T|) made gamma ~1
    # and RFDM-3 abort free turns. Measured at k_p 3 (32 trials each; 'strong' as in force_gain's comment): strong,
    # seed 1: weight 1: 14, 0.3: 20, 0: 23 (no RFDM: 27); seed 2: 16, 20, 22 (no RFDM: 24); main seed 1: 26 -> 27
    # (5 blocked: the most possible), seed 2: 24 -> 24 (7 blocked); the paper's condition (48 trials, seed 3) 48 at
    # both; four valves in the paper's condition (16 trials, seed 4): 14 -> 15. The other measurements quoted in
    # this class and the module docstring were made with the full |T| (weight 1). vjax.tutor.turn_gammas (the
    # tutor's threshold) takes |T| as the valve's torque alone, which is what weight 0 reads
    gamma_bending_weight: float = 0.0
    movement_scale: float = 0.1  # [m/s] the valve speed read as relative movement 1
    movement_smoothing: float = 0.05  # [-] the movement input's first-order low-pass weight per step (~1 s)
    nav_std_mps: float = 0.01  # [m/s] the navigation's (DVL + AHRS + arm kinematics) tip-velocity noise
    delay_scale: float = 3.0
    distance_scale: float = 0.5  # [m] the distance read as 1 (RFDM-3)
    near_m: float = 0.25
    # sensors
    camera_period_steps: int = 4
    camera_std_m: float = 0.005
    camera_fov_deg: float = 60.0
    camera_range_m: float = 3.0
    outlier_probability: float = 0.01
    imu_std: float = 0.5
    ft_std_n: float = 0.3  # [N] F/T force noise per axis
    ft_smoothing: float = 0.2  # [-] the F/T low-pass weight per step for gamma (~0.2 s at 0.05 s steps)
    ft_torque_std_nm: float = 0.01  # [N m] F/T torque noise per axis (an ATI-class sensor)
    jerk_psd: float = 0.1  # [m^2/s^5] the EKF's constant-acceleration process noise (tuned on a calm approach)
    ekf_imu_std: float = 1.0  # [m/s^2] the filter's AHRS noise (the 0.5 m/s^2 sensor, inflated 2x for robustness)
    camera_gate: float = 16.3  # chi^2(3) 99.9 % (outliers rejected)
    # [m/s] the EKF's navigation aid at every step (not in the 2012 filter; 0: off, the default, leaving the aid
    # through camera gaps below, ekf_gap_aid_s): the tip's own velocity from
    # navigation (nav_std_mps) taken as a measurement of the relative velocity d(tip - valve)/dt, its noise the
    # panel's velocity the filter cannot see (bounded by the nominal oscillation: 0.05 m x 2 pi x 0.25 Hz =
    # 0.079 m/s) and the navigation's; it bounds the velocity error that dead-reckoning the AHRS accumulates through
    # long camera gaps (experiments/valve_mission.py's NAV_AID, 0.1, says how it was chosen and measured). Off by
    # default because that noise model is white about zero: it pulls the estimated relative velocity toward the
    # tip's own, so the relative movement input (the panel's estimated speed) shrinks and RFDM-2 retracts less for
    # a moving panel (docs/benchmarks.md, fifteenth session), while the 2012 filter without it follows the panel's
    # velocity (tests/test_ekf.py::test_relative_velocity_sees_an_oscillating_panel_and_the_aid_shrinks_it)
    ekf_velocity_std: float = 0.0
    # [s] the navigation aid through camera gaps only (not in the 2012 filter; vjax.mission.sensing.aid_schedule):
    # while no camera sample has arrived for at least this long (the handle out of view, drop-outs in a row), the
    # tip's navigation velocity is fused as above with noise ekf_gap_velocity_std [m/s], so the AHRS's dead-reckoning
    # cannot run the estimate away (strong_oscillation's trial 37: a 2.8 m drift after a full retract); while the
    # camera sees the valve the filter is the 2012 one and follows the panel's velocity. inf: never (the 2012
    # filter alone); at least one camera period (camera_period_steps * dt), else the aid would run between the
    # camera's ticks. 0.5 s = 2.5 camera periods: the aid starts after 2 drops in a row (at the nominal drop-outs,
    # up to 20 %, at most 4 % of the ticks). Measured on the H100, 1,000 trials of seed 0 with the installed layer-3
    # RFDMs (docs/benchmarks.md, twenty-second session, call 2): 0.5 s against the twenty-first session's 1 s, nominal
    # 896 against 890 turned, camera drop-outs up to 80 % 900 against 574 (the raw camera 714): the tuned RFDM-2
    # retracts harder on relative movement, which the 2012 filter's dead-reckoned velocity inflates in gaps < 1 s
    ekf_gap_aid_s: float = 0.5
    # [-] camera samples rejected by the EKF's gate in a row after which the filter restarts at the camera
    # (vjax.mission.sensing.gate_reset; not in the 2012 filter); 0: never, the default. Added for the one collision
    # of valve_mission's main run (seed 0, trial 49; docs/benchmarks.md, twenty-second session): an accepted camera
    # outlier ran the estimate away and the gate rejected every correct sample after it. Not measured at 1,000
    # trials yet, so not the default
    ekf_gate_reset: int = 0
    ekf_gap_velocity_std: float = 0.1
    lost_s: float = 8.0
    collision_clearance_m: float = 0.05
    # randomisation
    start_std_m: float = 0.08
    start_yaw_std: float = 0.05
    oscillation_max_m: float = 0.05
    oscillation_hz: tuple = (0.05, 0.25)
    current_max_mps: float = 0.1
    dropout_max: float = 0.2
    friction_range_nm: tuple = (0.2, 1.0)
    blocked_probability: float = 0.1
    # ablations
    use_rfdm: bool = True
    tutor: bool = False  # layer 3: the tutor's command (vjax.tutor.human_policy_2/3) is the decision
    # [-] the tutor's force threshold (human_policy_3's force_threshold; with the offline sessions' 0.45 the tutor
    # aborted free turns, which read gamma 0.46-0.75 here). An expert supervising this robot knows the force of a free turn: vjax.tutor.turn_gammas
    # from the push desired_force_n, beta, force_max_n, the top of friction_range_nm plus the world's valve damping
    # (vjax.sim.env.VALVE_DAMPING_NMS, World.default_params') at roll_rate, and of a blocked valve (grasp_torque_max_nm);
    # vjax.tutor.expert_force_threshold makes its calm command reach abort_threshold midway between the two
    tutor_gamma_threshold: float = expert_force_threshold(
        *turn_gammas(desired_force_n, beta, force_max_n, friction_range_nm[1], VALVE_DAMPING_NMS, roll_rate,
                     grasp_torque_max_nm),
        abort_threshold)
    use_ekf: bool = True
    use_force_control: bool = True
    broken_thruster: int = -1
    recovery: int = 0  # 0 / False none, 1 / True the learned policy (.recovery), 2 the re-allocation, 3 tip-point
    record: bool = False

    def __post_init__(self):
        if not self.valves or any((not isinstance(v, int)) or not 0 <= v < 4 for v in self.valves):
            raise ValueError(f"valves: expected a non-empty tuple of valve indices 0-3, got {self.valves!r}")
        for name in ("horizon_s", "timestep", "desired_force_n", "contact_threshold_n", "force_limit_n",
                     "turn_angle_rad", "roll_rate", "force_max_n", "movement_scale", "delay_scale",
                     "distance_scale", "grasp_torque_max_nm", "turn_yaw_tolerance_rad"):
            validation.check_real(name, getattr(self, name), 0.0, None, lo_open=True)
        validation.check_real("tutor_gamma_threshold", self.tutor_gamma_threshold)
        validation.check_int("substeps", self.substeps, 1)
        validation.check_int("camera_period_steps", self.camera_period_steps, 1)
        validation.check_int("max_retries", self.max_retries, 0)
        validation.check_int("ekf_gate_reset", self.ekf_gate_reset, 0)
        validation.check_real("phase_stop_gain", self.phase_stop_gain, 0.0, None)  # finite, >= 0
        validation.check_real("ekf_velocity_std", self.ekf_velocity_std, 0.0, None)  # 0: no navigation aid
        if self.ekf_gap_aid_s != float("inf"):  # inf: never
            validation.check_real("ekf_gap_aid_s", self.ekf_gap_aid_s, self.camera_period_steps * self.dt, None,
                                  what="at least one camera period, camera_period_steps * dt [s]; inf: never")
        validation.check_real("ekf_gap_velocity_std", self.ekf_gap_velocity_std, 0.0, None, lo_open=True)
        validation.check_real("joint_margin_rad", self.joint_margin_rad, 0.0, execution.MAX_JOINT_MARGIN_RAD)
        for name in ("dropout_max", "outlier_probability", "blocked_probability", "home_fraction",
                     "gamma_bending_weight"):
            validation.check_real(name, getattr(self, name), 0.0, 1.0)
        if self.recovery not in recovery.RECOVERY_MODES:  # False / True are 0 / 1
            raise ValueError(f"recovery: expected 0 / False (none), 1 / True (the learned policy), 2 (the "
                             f"health-aware re-allocation) or 3 (tip-point control), got {self.recovery!r}")
        for name in ("use_rfdm", "use_ekf", "use_force_control", "tutor", "record"):
            if getattr(self, name) not in (True, False):  # 0 / 1 allowed (a traced switch's value)
                raise ValueError(f"{name}: expected a bool (or 0 / 1), got {getattr(self, name)!r}")
        if not -1 <= self.broken_thruster < 5:
            raise ValueError(f"broken_thruster: expected -1 (none) or 0-4, got {self.broken_thruster}")

    @property
    def dt(self) -> float:
        return self.timestep * self.substeps

    @property
    def num_steps(self) -> int:
        return int(round(self.horizon_s / self.dt))


STATIC_FIELDS = ("valves", "horizon_s", "timestep", "substeps", "camera_period_steps", "record")
"""The fields that shape the compiled program; every other (numeric) field is a traced input, so configs that
differ only in numbers share one compilation (:func:`missions`). The ablation switches ``use_rfdm``, ``use_ekf``,
``use_force_control``, ``recovery``, ``broken_thruster`` and ``tutor`` are traced too (booleans as float32 0 / 1, selected by
``jnp.where`` with both branches computed), so every ablation runs the main program."""


def switch(value):
    """``()`` bool array of an ablation switch: a Python bool or a traced float32 0 / 1 (:data:`STATIC_FIELDS`)."""
    return jnp.asarray(value, jnp.float32) > 0.5


def split_config(config: MissionConfig):
    """``(static, numbers)``: ``config`` with its numeric fields at their defaults (the jit cache key) and a
    dict of those fields as float32 / int32 arrays (traced)."""
    numbers, defaults = {}, {}
    for f in dataclasses.fields(MissionConfig):
        if f.name in STATIC_FIELDS:
            continue
        value = getattr(config, f.name)
        dtype = jnp.int32 if isinstance(f.default, int) and not isinstance(f.default, bool) else jnp.float32
        numbers[f.name] = jax.tree.map(lambda v: jnp.asarray(v, dtype), value)
        defaults[f.name] = f.default
    return dataclasses.replace(config, **defaults), numbers


class _Traced:
    """A config view: the static fields of ``static`` and the (traced) ``numbers``."""

    def __init__(self, static: MissionConfig, numbers: dict):
        for f in dataclasses.fields(MissionConfig):
            setattr(self, f.name, numbers[f.name] if f.name in numbers else getattr(static, f.name))
        self.dt, self.num_steps = static.dt, static.num_steps


class Conditions(NamedTuple):
    """One trial's randomised conditions (module docstring)."""

    start_eta: jax.Array        # (6,) NED pose [m, rad]
    oscillation_m: jax.Array    # ()
    oscillation_hz: jax.Array   # ()
    oscillation_phase: jax.Array  # ()
    current_ned: jax.Array      # (3,) [m/s]
    dropout: jax.Array          # () probability
    friction_nm: jax.Array      # (4,)
    locked: jax.Array           # (4,) 1 blocked
    health: jax.Array           # (5,)


class Outcome(NamedTuple):
    """A mission's result (all arrays; a leading trial axis when vmapped)."""

    success: jax.Array          # () bool: every valve of config.valves turned
    cause: jax.Array            # () int, index into CAUSES
    valves_turned: jax.Array    # () int
    valves_blocked: jax.Array   # () int reported blocked
    blocked_correct: jax.Array  # () bool: every blocked report was a locked valve
    time_s: jax.Array           # () [s] until done (or the horizon)
    retries: jax.Array          # () int: retries over the whole mission (max_retries bounds each valve's)
    closest_m: jax.Array        # () [m] the tip's smallest distance to the handle it was working on (how close a failure came)
    trace: dict | None = None


OUTCOME_FIELDS = tuple(f for f in Outcome._fields if f != "trace")  # the per-trial numbers of an Outcome


def sample_conditions(key, config: MissionConfig) -> Conditions:
    """The randomised conditions of one trial (module docstring)."""
    k = jax.random.split(key, 10)
    start = jnp.concatenate([config.start_std_m * jax.random.normal(k[0], (3,)), jnp.zeros(2),
                             config.start_yaw_std * jax.random.normal(k[1], (1,))])
    lo, hi = config.oscillation_hz
    heading = 2 * np.pi * jax.random.uniform(k[5], ())
    speed = config.current_max_mps * jax.random.uniform(k[6], ())
    health = jnp.where(jnp.arange(5) == config.broken_thruster, 0.0, 1.0)  # -1: none broken
    f_lo, f_hi = config.friction_range_nm
    return Conditions(
        start_eta=start,
        oscillation_m=config.oscillation_max_m * jax.random.uniform(k[2], ()),
        oscillation_hz=lo + (hi - lo) * jax.random.uniform(k[3], ()),
        oscillation_phase=2 * np.pi * jax.random.uniform(k[4], ()),
        current_ned=jnp.stack([speed * jnp.cos(heading), speed * jnp.sin(heading), 0.0]),
        dropout=config.dropout_max * jax.random.uniform(k[7], ()),
        friction_nm=f_lo + (f_hi - f_lo) * jax.random.uniform(k[8], (4,)),
        locked=(jax.random.uniform(k[9], (4,)) < config.blocked_probability).astype(jnp.float32),
        health=health)


def _world_params(world, c: Conditions):
    base = world.default_params()
    return base.replace(current_ned=c.current_ned.astype(base.current_ned.dtype), health=c.health,
                        valve_friction_nm=c.friction_nm, valve_locked=c.locked)


def _run(key, config: MissionConfig, model: DMPModel, rfdm2: TSKParams, rfdm3: TSKParams, c: Conditions,
         world=None, recovery_weights=None):
    if world is None:
        with jax.ensure_compile_time_eval():
            world = plant.make_world(config.timestep, config.substeps)
    ix = plant.Indices(world)
    gains = execution.Gains()
    dt = config.dt
    f32 = jnp.float32
    handles = jnp.asarray(plant.valve_handles_ned(world), f32)
    valves = jnp.asarray(config.valves)
    n_valves = len(config.valves)
    ekf_params = EKFParams(camera_std=config.camera_std_m, imu_std=config.ekf_imu_std, jerk_psd=config.jerk_psd,
                           camera_gate=config.camera_gate, dt=dt)
    folded = jnp.asarray(world.config.folded_arm, f32)
    m_eff = jnp.asarray(float(world.vehicle.mass_kg) + np.diag(np.asarray(world.vehicle.added_mass))[:3], f32)
    w_osc = 2 * np.pi * c.oscillation_hz
    osc_dir = jnp.stack([jnp.ones(()), 0.5 * jnp.cos(c.oscillation_phase), jnp.zeros(())]).astype(f32)
    s_params = _world_params(world, c)
    constants = world.step_constants(s_params)  # the parameters are fixed over a mission: built once

    def step_world(state, action):
        return world.step(state, action, constants)

    final_phase = jnp.exp(-model.alpha * model.duration)
    yaw_lever = layer1.yaw_lever_m()
    home_phase = jnp.exp(-model.alpha * model.duration * (1.0 - config.home_fraction))
    free_valves = 1.0 - c.locked

    key, k_reset = jax.random.split(key)
    s = world.reset(k_reset, s_params)
    d0 = world.initial_data(eta=c.start_eta.astype(f32))
    s = s.replace(data=jax.tree.map(lambda a, b: jnp.asarray(b, a.dtype), s.data, d0))
    s = step_world(s, jnp.concatenate([jnp.zeros(5), folded]))
    frame0 = TargetFrame(position=handles[valves[0]], yaw=jnp.zeros((), f32))
    pose0 = layer1.observe_pose8(ix, world, s, frame0)
    tip0 = plant.tip_ned(ix, s.data)
    mean0, cov0 = sensing.ekf_init(pose0[4:7] + 0.05 * jax.random.normal(key, (3,)), 0.1, f32)
    z0 = jnp.zeros((), f32)
    i0 = jnp.zeros((), jnp.int32)
    carry = dict(world=s, dmp=initial_state(model, pose0), mean=mean0, cov=cov0, rejected=i0, raw_p=mean0[:3],
                 raw_v=jnp.zeros(3),
                 age=z0, move=z0, valve_vel=jnp.zeros(3, f32), wrench_f=jnp.zeros(6, f32), low=z0, grip=jnp.zeros((), bool), mode=i0, timer=z0, vidx=i0, retries=i0, retries_total=i0, evidence=i0, turned=i0, blocked=i0,
                 wrong=i0, status=i0, valve0=z0, vstart=z0, vstarted=jnp.zeros((), bool), roll=z0, roll0=z0, integral=jnp.zeros(4), cause=i0,
                 deviation=mean0[:3] - pose0[4:7], done=jnp.zeros((), bool), time=z0, prev_tip=tip0, prev_vel=jnp.zeros(3), grasp=z0, key=key,
                 qref=s.observation[12:16].astype(f32), grip_x=z0, f_grip=jnp.zeros(3, f32), f_law=z0,
                 closest=jnp.linalg.norm(tip0 - handles[valves[0]]).astype(f32))

    def body(cr, step_index):
        s = cr["world"]
        obs = s.observation
        eta, nu, q, ft_site, valve_angles = obs[:6], obs[6:12], obs[12:16], obs[20:26], obs[26:30]
        d = s.data
        valve = valves[cr["vidx"]]
        handle = handles[valve]
        tip = plant.tip_ned(ix, d)
        p_true = tip - handle
        vel = (tip - cr["prev_tip"]) / dt
        acc = (vel - cr["prev_vel"]) / dt
        key, k_cam, k_imu, k_ft, k_nav = jax.random.split(cr["key"], 5)
        phase_t = w_osc * cr["time"] + c.oscillation_phase
        osc_vel = c.oscillation_m * w_osc * jnp.cos(phase_t) * osc_dir  # the panel's velocity (ocean frame, NED)
        # -- sensing
        forward = jnp.stack([jnp.cos(eta[5]), jnp.sin(eta[5]), 0.0])  # the vehicle's forward camera axis
        visible = sensing.camera_visible(eta[:3], forward, handle, config.camera_fov_deg, config.camera_range_m)
        tick = (step_index % config.camera_period_steps) == 0
        z_cam, received = sensing.camera_sample(k_cam, p_true, visible, tick, config.camera_std_m, c.dropout,
                                                config.outlier_probability)
        z_imu = acc + config.imu_std * jax.random.normal(k_imu, (3,))
        ft_noise = jnp.concatenate([jnp.full(3, config.ft_std_n), jnp.full(3, config.ft_torque_std_nm)])
        wrench = plant.ft_ned(ix, d, ft_site) + ft_noise * jax.random.normal(k_ft, (6,))
        # the jaws' force on the bar passes the wrist sensor: the reading (the gripper's push on its
        # surroundings, +x into the panel) carries minus the grip force applied to the tip last step
        force = wrench[:3] - cr["f_grip"]
        torque = wrench[3:].at[0].add(cr["grasp"])
        normal = force[0]  # the wrist pushes the gripper along +x (into the panel) against the contact
        f_law = (1 - config.force_smoothing) * cr["f_law"] + config.force_smoothing * normal  # eq. 2's F_act
        # gamma (chapter eq. 3) on the F/T reading low-passed (the sensor's filter, ~0.2 s): an impact spike
        # of one or two steps is not a sustained force
        wrench_f = (1 - config.ft_smoothing) * cr["wrench_f"] + config.ft_smoothing * jnp.concatenate([force, torque])
        gamma = force_torque_level_raw(wrench_f[:3], wrench_f[3:], config.beta, config.force_max_n,
                                       config.gamma_bending_weight)
        # -- estimation (the tip's velocity from navigation, ocean frame: the panel frame's velocity + the panel's)
        tip_nav_vel = vel + osc_vel + config.nav_std_mps * jax.random.normal(k_nav, (3,))
        aid, aid_std = sensing.aid_schedule(config.ekf_velocity_std, config.ekf_gap_aid_s, config.ekf_gap_velocity_std,
                                            cr["age"], dt, received)
        mean, cov, used = sensing.ekf_step(ekf_params, cr["mean"], cr["cov"], z_cam, received, z_imu,
                                           jnp.ones((), bool), tip_nav_vel, aid_std, aid)
        raw_v = jnp.where(received, (z_cam - cr["raw_p"]) / jnp.maximum(cr["age"] + dt, dt), cr["raw_v"])
        mean, cov, rejected = sensing.gate_reset(mean, cov, cr["rejected"], z_cam, received, used, raw_v,
                                                 config.ekf_gate_reset)
        raw_p = jnp.where(received, z_cam, cr["raw_p"])
        age = sensing.camera_age(cr["age"], dt, received)
        use_ekf = switch(config.use_ekf)
        p_hat, v_hat = jnp.where(use_ekf, mean[:3], raw_p), jnp.where(use_ekf, mean[3:6], raw_v)
        # -- layer 2
        ref = cr["dmp"].position
        mode = cr["mode"]
        contact_mode = (mode == op.PUSH) | (mode == op.TURN)
        # relative movement (2013): the valve's velocity as the robot sees it = its own tip velocity from
        # navigation (ocean frame: the panel frame's velocity + the panel's, module docstring) minus the
        # estimated relative velocity v_hat = d(tip - valve)/dt; ~0 for a calm panel
        deviation = p_hat - ref[4:7]
        valve_vel = (1 - config.movement_smoothing) * cr["valve_vel"] + config.movement_smoothing * (tip_nav_vel - v_hat)
        move = jnp.linalg.norm(valve_vel) / config.movement_scale
        dist = jnp.linalg.norm(p_hat)
        near = (dist < config.near_m) | contact_mode
        inputs2 = layer2.rfdm2_inputs(move, age / config.delay_scale)
        inputs3 = layer2.rfdm3_inputs(dist / config.distance_scale, move, gamma)
        r = layer2.decide(rfdm2, rfdm3, inputs2, inputs3, near, config.use_rfdm)
        r_tutor = jnp.where(near, human_policy_3(inputs3[0], inputs3[1], inputs3[2], config.tutor_gamma_threshold),
                            human_policy_2(inputs2[0], inputs2[1]))
        r = jnp.where(switch(config.tutor), r_tutor, r)
        # -- operational events
        contact = op.contact_detected(normal, config.contact_threshold_n)
        timer = cr["timer"] + dt
        at_end = (cr["dmp"].phase <= final_phase * 1.001) | (
            jnp.linalg.norm(cr["dmp"].position[4:7] - model.attractors[-1, 4:7]) < config.end_tolerance_m)
        lateral = jnp.linalg.norm(p_true[1:])
        grasped = (mode == op.TURN) & cr["grip"]
        progress = valve_angles[valve] - cr["valve0"]  # this attempt's turn (blocked-valve evidence)
        # the goal is the valve turned by turn_angle_rad from its angle at the first grasp (vstart): a retry
        # after a partial turn completes the remaining angle (it does not turn the valve by another full angle)
        turned = valve_angles[valve] - cr["vstart"] >= 0.95 * config.turn_angle_rad
        # layer 2's retract request in contact: r below the threshold for abort_hold_s (debounced)
        low = jnp.where(r < config.abort_threshold, cr["low"] + dt, 0.0)
        abort_rfdm = (low >= config.abort_hold_s) & switch(config.use_rfdm)
        abort = ((mode == op.TURN) & (abort_rfdm | (timer > config.turn_timeout_s))) | (
            (mode == op.PUSH) & (abort_rfdm | (timer > config.push_timeout_s)))
        pushed = op.ready_to_turn(contact, timer, config.push_s, execution.wrap(cr["dmp"].position[3] - eta[5]),
                                  config.turn_yaw_tolerance_rad)
        home = cr["dmp"].phase >= home_phase
        # -- tactical (on the abort / turned events)
        retries, evidence, give_up = tactical.after_abort(cr["retries"], cr["evidence"],
                                                          progress / config.turn_angle_rad, config.max_retries,
                                                          config.blocked_fraction)
        status = jnp.where(abort, tactical.valve_status(False, give_up, evidence), cr["status"])
        status = jnp.where((mode == op.TURN) & turned, tactical.TURNED, status)
        retries = jnp.where(abort, retries, cr["retries"])
        retries_total = cr["retries_total"] + (retries - cr["retries"])  # over the mission (Outcome.retries)
        evidence = jnp.where(abort, evidence, cr["evidence"])
        finished = (mode == op.RETRACT) & home & (status != tactical.PENDING)
        last = cr["vidx"] >= n_valves - 1
        new_mode, timer = op.transition(mode, timer, contact=contact, skill_at_end=at_end, pushed=pushed,
                                        turned=turned, abort=abort, home=home, valve_finished=status != tactical.PENDING,
                                        last_valve=last)
        # -- strategic: count and move on when a valve is finished
        turned_n = cr["turned"] + jnp.where(finished & (status == tactical.TURNED), 1, 0)
        blocked_n = cr["blocked"] + jnp.where(finished & (status == tactical.BLOCKED), 1, 0)
        wrong = cr["wrong"] + jnp.where(finished & (status == tactical.BLOCKED) & (c.locked[valve] < 0.5), 1, 0)
        vidx, _ = strategic.next_valve(cr["vidx"], jnp.where(finished, status, 0), n_valves)
        evidence = jnp.where(finished, 0, evidence)
        retries = jnp.where(finished, 0, retries)  # max_retries bounds each valve's attempts
        status = jnp.where(finished, tactical.PENDING, status)
        all_done = finished & last
        # -- layer 1: the DMP (advances in approach under r, frozen in contact, backward in retract), its rate
        # slowed while the executed pose lags the reference (phase stopping; the robot's estimate: vehicle =
        # eta - valve_hat with valve_hat = tip - p_hat, tip = p_hat, in this valve's frame, yaw 0)
        decision = jnp.where(mode == op.RETRACT, -1.0, r)
        executed = jnp.concatenate([eta[:3] - (tip - p_hat), eta[5:6], p_hat, q[3:4]])
        decision = layer2.phase_stop(decision, layer1.tracking_error(ref, executed, yaw_lever),
                                     config.phase_stop_gain)
        dmp = layer2.advance_skill(model, cr["dmp"], decision, dt, (mode == op.APPROACH) | (mode == op.RETRACT))
        # a new valve: the same skill and the estimates (EKF mean, held camera sample) in its frame
        position, mean, raw_p, p_exec = strategic.to_next_valve_frame(
            finished, handles[valves[vidx]] - handle, dmp.position, mean, raw_p, p_hat)
        dmp = dmp.replace(position=position)
        # -- execution
        valve_hat = tip - p_exec  # the estimated valve frame origin (NED; the robot knows its own tip)
        ref = dmp.position
        target = jnp.concatenate([ref[:3] + valve_hat, ref[3:4]])
        in_contact = (new_mode == op.PUSH) | (new_mode == op.TURN)
        use_force = switch(config.use_force_control)
        push = execution.hybrid_push(config.desired_force_n, f_law, config.force_gain) - config.push_damping_nspm * nu[0]
        surge_cmd = push * jnp.cos(eta[5])
        # the ablation: a position push push_depth_m into the handle
        target = target.at[0].add(jnp.where(in_contact & ~use_force, config.push_depth_m, 0.0))
        integral, w = execution.vehicle_wrench(gains, cr["integral"], eta, nu, target, dt=dt)
        w = w.at[0].set(jnp.where(in_contact & use_force, surge_cmd, w[0]))
        integral = integral.at[0].set(jnp.where(in_contact & use_force, 0.0, integral[0]))
        # the recovery switch (0 none, 1 the learned policy, 2 the health-aware re-allocation, 3 tip-point control;
        # recovery.vehicle_thrust)
        thrust = recovery.vehicle_thrust(world.vehicle.configuration, w, c.health, config.recovery, eta, nu, target,
                                          valve_hat, in_contact, recovery_weights, held=cr["grip"] & in_contact)
        yaw_r = execution.yaw_matrix(eta[5])
        # the joint reference (eq. 11's rates integrated, kept within servo_lead_rad of the measured joints): the
        # servos hold it with their stiffness against the contact (with target = q + qd dt the arm had no memory
        # and yielded to every impact along the masked push axis: the tip drifted 5-12 cm off the handle)
        q_base = jnp.clip(cr["qref"], q - config.servo_lead_rad, q + config.servo_lead_rad)
        tip_body = jax.lax.stop_gradient(plant.arm_tip_body(q_base))
        # in contact the arm holds the tip on the handle's axis (lateral target 0 in the valve frame, from the
        # estimate) stiffly (kp = contact_arm_kp: the servo target is the tip target itself)
        tip_ref = jnp.where(in_contact, ref[4:7] * jnp.array([1.0, 0.0, 0.0]), ref[4:7])
        tip_target_body = yaw_r.T @ (tip_ref + valve_hat - eta[:3])
        ee_vel_body = yaw_r.T @ (dmp.velocity[4:7] - dmp.velocity[0:3]) * jnp.where(in_contact, 0.0, 1.0)
        mask = jnp.where(in_contact & use_force, jnp.array([0.0, 1.0, 1.0]), jnp.ones(3))
        roll = jnp.where(new_mode == op.TURN, cr["roll"] + config.roll_rate * dt, jnp.where(in_contact, cr["roll"], 0.0))
        joints, _ = execution.arm_targets(gains, q_base, tip_body, tip_target_body, ee_vel_body, 0.0, dt, mask,
                                          kp=jnp.where(in_contact, config.contact_arm_kp, gains.arm_kp),
                                          margin=config.joint_margin_rad)
        joints = joints.at[3].set(ref[7] + roll)
        # grasp torque (module docstring)
        start_turn = (new_mode == op.TURN) & (mode != op.TURN)
        valve0 = jnp.where(start_turn, valve_angles[valve], cr["valve0"])
        first_turn = start_turn & ~cr["vstarted"]
        vstart = jnp.where(first_turn, valve_angles[valve], cr["vstart"])
        vstarted = (cr["vstarted"] | start_turn) & ~finished  # a new valve: a new goal
        roll0 = jnp.where(start_turn, q[3], cr["roll0"])
        twist = (q[3] - roll0) - (valve_angles[valve] - valve0)
        tau = jnp.where(grasped, jnp.clip(config.grasp_stiffness * twist, -config.grasp_torque_max_nm,
                                          config.grasp_torque_max_nm), 0.0)
        # the panel frame accelerates with the panel: the fictitious force -m o''(t) on the vehicle (NED -> MuJoCo)
        push_ned = m_eff * c.oscillation_m * w_osc ** 2 * jnp.sin(phase_t) * osc_dir
        qfrc = jnp.zeros(ix.nv, f32).at[:3].set(plant.to_ned(push_ned))
        qfrc = qfrc.at[jnp.asarray(ix.valve_dofs)[valve]].add(tau).at[ix.roll_dof].add(-tau)
        # the gripper closed on the bar (module docstring): latched at a contact within capture_radius_m of
        # the valve axis while pushing / turning; the jaws hold the tip on the axis laterally (a damped
        # spring on the tip's y, z offset, saturated at grip_force_max_n), released on the retract
        grip = in_contact & (cr["grip"] | (contact & (lateral < config.capture_radius_m)))
        grip_x = jnp.where(grip & ~cr["grip"], p_true[0], cr["grip_x"])  # the grasp point along the axis
        f_lat = jnp.where(grip, execution.grip_force(p_true, vel, grip_x, config.grip_stiffness_npm,
                                                     config.grip_damping_nspm, config.grip_force_max_n,
                                                     config.grip_axial), 0.0)
        qfrc = qfrc + plant.tip_jacobian(constants.model, ix, d) @ plant.to_ned(f_lat).astype(f32)
        s_new = s.replace(info=dict(s.info, qfrc_external=qfrc))
        s_new = step_world(s_new, jnp.concatenate([thrust, joints]).astype(s.observation.dtype))
        # -- failures
        bow = eta[0] + BOW_M * jnp.cos(eta[5])
        cause = jnp.where(bow > ix.panel_north - config.collision_clearance_m, COLLISION, NONE)
        # a sustained force (the low-passed reading, ~0.2 s), not a one-step impact spike of the rigid contact
        cause = jnp.where(jnp.linalg.norm(wrench_f[:3]) > config.force_limit_n, FORCE_LIMIT, cause)
        cause = jnp.where(age > config.lost_s, LOST_VALVE, cause)
        cause = jnp.where(s_new.done, DIVERGED, cause)
        failed = cause != NONE
        done_now = failed | all_done
        new = dict(world=s_new, dmp=dmp, mean=mean, cov=cov, rejected=rejected, raw_p=raw_p, raw_v=raw_v, age=age, move=move, valve_vel=valve_vel, wrench_f=wrench_f, low=low, grip=grip,
                   mode=jnp.where(all_done, op.DONE, new_mode).astype(jnp.int32), timer=timer, vidx=vidx,
                   retries=retries, retries_total=retries_total, evidence=evidence, turned=turned_n, blocked=blocked_n, wrong=wrong, status=status,
                   valve0=valve0, vstart=vstart, vstarted=vstarted, roll=roll, roll0=roll0, integral=integral, cause=cause.astype(jnp.int32),
                   deviation=deviation, done=done_now, time=cr["time"] + dt, prev_tip=tip, prev_vel=vel, grasp=tau, key=key,
                   qref=joints.astype(f32), grip_x=grip_x, f_grip=f_lat.astype(f32), f_law=f_law,
                   closest=jnp.minimum(cr["closest"], jnp.linalg.norm(p_true)))
        out = jax.tree.map(lambda a, b: jnp.where(cr["done"], a, b), cr, new)
        trace = None
        if config.record:
            trace = dict(time=cr["time"], qpos=d.qpos, valve_index=cr["vidx"], mode=mode, decision=jnp.where(mode == op.RETRACT, -1.0, r), p_true=p_true,
                         p_hat=p_hat, camera=z_cam, received=received, normal_force=normal, gamma=gamma,
                         valve_angle=valve_angles[valve], phase=cr["dmp"].phase, reference=cr["dmp"].position,
                         pose=layer1.observe_pose8(ix, world, s, TargetFrame(position=handle, yaw=jnp.zeros((), f32))),
                         movement=move, grip=grip, f_grip=f_lat, valve_vel=valve_vel, force=force, ft_torque=torque, wrench_f=wrench_f, tip_vel=vel, v_hat=v_hat, torque=tau, inputs2=inputs2, inputs3=inputs3, near=near,
                         active=(~cr["done"]) & (mode != op.RETRACT))
        return out, trace

    final, trace = jax.lax.scan(body, carry, jnp.arange(config.num_steps))
    n_turned = final["turned"]
    cause = jnp.where(final["done"], final["cause"], TIMEOUT)
    cause = jnp.where((cause == NONE) & (final["wrong"] > 0), FALSE_BLOCKED, cause)
    cause = jnp.where((cause == NONE) & (final["blocked"] > 0), BLOCKED_VALVE, cause)
    success = (cause == NONE) & (n_turned == n_valves)
    del free_valves
    return Outcome(success=success, cause=cause, valves_turned=n_turned, valves_blocked=final["blocked"],
                   blocked_correct=final["wrong"] == 0, time_s=final["time"], retries=final["retries_total"], closest_m=final["closest"], trace=trace)


def _check(config, model, rfdm2, rfdm3):
    validation.check_instance("config", config, MissionConfig)
    validate_model(model)
    if model.num_dims != 8:
        raise ValueError(f"model: expected the 8-DoF skill (vehicle x, y, z, yaw, tip x, y, z, roll), got "
                         f"{model.num_dims} dimensions")
    validate_tsk(rfdm2, RFDM2_RULES, "rfdm2")
    validate_tsk(rfdm3, RFDM3_RULES, "rfdm3")


def check_conditions(conditions: Conditions | None, batch: tuple[int, ...] = ()) -> None:
    """Raise ``ValueError`` for ``conditions`` of the wrong shapes (``batch`` leading axes) or, where they
    are concrete, out of range: probabilities and health in [0, 1], friction and the oscillation >= 0."""
    if conditions is None:
        return
    validation.check_instance("conditions", conditions, Conditions)
    shapes = dict(start_eta=(6,), oscillation_m=(), oscillation_hz=(), oscillation_phase=(), current_ned=(3,),
                  dropout=(), friction_nm=(4,), locked=(4,), health=(5,))
    for name, shape in shapes.items():
        validation.check_array(f"conditions.{name}", getattr(conditions, name), batch + shape)
    for name in ("dropout", "locked", "health"):
        validation.check_range(f"conditions.{name}", getattr(conditions, name), 0.0, 1.0)
    for name in ("oscillation_m", "oscillation_hz", "friction_nm"):
        validation.check_range(f"conditions.{name}", getattr(conditions, name), 0.0, None)


def mission(key, config: MissionConfig, model: DMPModel, rfdm2: TSKParams, rfdm3: TSKParams,
            conditions: Conditions | None = None, world=None, recovery_weights=None) -> Outcome:
    """One complete mission (pure; ``jit`` with ``config`` static, ``vmap`` over ``key``/``conditions``).

    ``conditions`` default: :func:`sample_conditions` of ``key``. ``world``: the MJX world (default
    :func:`vjax.mission.plant.make_world` of the config's time step; pass another object with the same
    public API to swap the step function). ``recovery_weights (2, F)``: the learned recovery policy's gains
    (``config.recovery`` 1; default :func:`vjax.mission.recovery.learned_weights`), an input so that other gains
    (a search over them in this world, a researcher's own policy) run in the same compiled program. Raises
    ``ValueError`` for a bad key, config, model, RFDM or weights."""
    validation.check_key("key", key)
    _check(config, model, rfdm2, rfdm3)
    check_conditions(conditions)
    check_recovery_weights(recovery_weights)
    if world is None:
        world = plant.make_world(config.timestep, config.substeps)
    k_cond, k_run = jax.random.split(key)
    c = sample_conditions(k_cond, config) if conditions is None else conditions
    return _run(k_run, config, model, rfdm2, rfdm3, c, world, recovery_weights)


def check_recovery_weights(weights, batch: tuple[int, ...] | None = None) -> None:
    """Raise ``ValueError`` unless ``weights`` is None, ``(2, F)`` or (with ``batch``) ``batch + (2, F)``, finite."""
    if weights is None:
        return
    shape = (2, recovery.NUM_FEATURES)
    allowed = [shape] if batch is None else [shape, tuple(batch) + shape]
    validation.check_shape_in("recovery_weights", weights, allowed,
                              f"the recovery policy's gains, thrusters {recovery.WORKING} x {recovery.NUM_FEATURES} features"
                              + (", shared or one per trial" if batch else ""))
    validation.check_finite("recovery_weights", weights)


def missions(keys, config: MissionConfig, model: DMPModel, rfdm2: TSKParams, rfdm3: TSKParams,
             conditions: Conditions | None = None, recovery_weights=None, batch_size: int | None = None) -> Outcome:
    """``len(keys)`` missions in one vmapped, jitted call (``keys (N, 2)``; ``conditions`` batched or None;
    ``recovery_weights`` None, ``(2, F)`` shared or ``(N, 2, F)`` one per trial, :func:`mission`).

    ``batch_size``: None vmaps all N trials at once; an integer runs them in vmapped chunks of that many, one
    chunk after the other inside the same program (``jax.lax.map(..., batch_size=)``; the same outcomes, less
    memory). On XLA:CPU (jaxlib 0.10.2, 2 cores) one vmapped program of 256 or more trials never returned in
    this project's runs (every worker thread idle; docs/benchmarks.md), so the experiments chunk on the CPU.

    The program is compiled once per :func:`split_config` static part (and batch shape): configs that differ
    only in numeric fields (forces, thresholds, noise levels, randomisation ranges) reuse it."""
    static, numbers = _prepare(keys, config, model, rfdm2, rfdm3, conditions, recovery_weights, batch_size)
    return _missions_jit(keys, static, numbers, model, rfdm2, rfdm3, conditions, _weights(recovery_weights, keys),
                         batch_size)


def lower_missions(keys, config: MissionConfig, model: DMPModel, rfdm2: TSKParams, rfdm3: TSKParams,
                   conditions: Conditions | None = None, recovery_weights=None, batch_size: int | None = None):
    """The program :func:`missions` runs, lowered for these inputs (inputs checked as there):
    ``(lowered, call)``, where ``lowered.compile(options)`` gives the compiled program and
    ``call(compiled)`` runs it on these inputs (ahead-of-time compilation, e.g. to time it apart)."""
    static, numbers = _prepare(keys, config, model, rfdm2, rfdm3, conditions, recovery_weights, batch_size)
    lowered = _missions_jit.lower(keys, static, numbers, model, rfdm2, rfdm3, conditions,
                                  _weights(recovery_weights, keys), batch_size)
    return lowered, lambda compiled: call_compiled(compiled, keys, config, model, rfdm2, rfdm3, conditions,
                                                   recovery_weights)


def call_compiled(compiled, keys, config: MissionConfig, model: DMPModel, rfdm2: TSKParams, rfdm3: TSKParams,
                  conditions: Conditions | None = None, recovery_weights=None) -> Outcome:
    """Run a program compiled from :func:`lower_missions` on other inputs of the same shapes and static config
    (other keys, conditions, RFDMs, numeric config fields or recovery gains; inputs checked as in :func:`missions`)."""
    _, numbers = _prepare(keys, config, model, rfdm2, rfdm3, conditions, recovery_weights)
    return compiled(keys, numbers, model, rfdm2, rfdm3, conditions, _weights(recovery_weights, keys))


def _weights(recovery_weights, keys):
    """The weights as the program takes them, ``(N, 2, F)`` one per trial (the stored policy when None), so that the
    default, a shared and per-trial weights share one compilation."""
    w = recovery.learned_weights() if recovery_weights is None else recovery_weights
    w = jnp.asarray(w, jnp.float32)
    return jnp.broadcast_to(w, (len(keys),) + w.shape[-2:])


def _prepare(keys, config, model, rfdm2, rfdm3, conditions, recovery_weights=None, batch_size=None):
    validation.check_key("keys", keys, batch_ndim=1)
    if batch_size is not None:
        validation.check_int("batch_size", batch_size, 1)
    _check(config, model, rfdm2, rfdm3)
    n = validation.shape_of("keys", keys)[0]
    check_conditions(conditions, (n,))
    check_recovery_weights(recovery_weights, (n,))
    plant.make_world(config.timestep, config.substeps)  # built (and cached) outside the trace
    return split_config(config)


def _missions(keys, static, numbers, model, rfdm2, rfdm3, conditions, weights, batch_size=None):
    config = _Traced(static, numbers)

    def one(args):
        key, cond, w = args
        k_cond, k_run = jax.random.split(key)
        c = sample_conditions(k_cond, config) if cond is None else cond
        return _run(k_run, config, model, rfdm2, rfdm3, c, recovery_weights=w)

    xs = (keys, conditions, weights)
    if batch_size is None or batch_size >= keys.shape[0]:
        return jax.vmap(one)(xs)
    return jax.lax.map(one, xs, batch_size=batch_size)


_missions_jit = jax.jit(_missions, static_argnums=(1, 8))
