"""The four papers' published numbers and claims, in one place, each with its source.

The reproduction report (``experiments/report.py``) sets these beside the values read from the
experiments' own ``summary.json`` files. Nothing here is a vjax result. The papers' plain-text copies
carry no page numbers, so each constant cites its paper, section and table or figure (no page).

Sources (the three numbering schemes are independent):

* ICRA2013: S. R. Ahmadzadeh, P. Kormushev, D. G. Caldwell, "Autonomous Robotic Valve Turning: A
  Hierarchical Learning Approach", ICRA 2013.
* CHAPTER: P. Kormushev, S. R. Ahmadzadeh et al., "Robot Learning for Persistent Autonomy" (book
  chapter, PANDORA).
* IAUV2014: A. Carrera, N. Palomeras, D. Ribas, P. Kormushev, M. Carreras, "An Intervention-AUV
  learns how to perform an underwater valve turning", OCEANS 2014.
* CARRERA2012: A. Carrera, S. R. Ahmadzadeh et al., "Towards Autonomous Robotic Valve Turning",
  2012.
"""

from __future__ import annotations

PAPERS = {
    "ICRA2013": "Ahmadzadeh, Kormushev & Caldwell, ICRA 2013, \"Autonomous Robotic Valve Turning: "
                "A Hierarchical Learning Approach\"",
    "CHAPTER": "Kormushev, Ahmadzadeh et al., book chapter \"Robot Learning for Persistent Autonomy\"",
    "IAUV2014": "Carrera, Palomeras, Ribas, Kormushev & Carreras, 2014, \"An Intervention-AUV learns how "
                "to perform an underwater valve turning\"",
    "CARRERA2012": "Carrera, Ahmadzadeh et al., 2012, \"Towards Autonomous Robotic Valve Turning\"",
}

# ICRA 2013, §VI.E "Results and Comparison", Table II "RMSE table": pairwise RMSE between the tuned
# RFDM output surfaces (Ref = the tutor's reference surface).
TABLE2_ICRA2013 = {
    "Ref vs GD": 0.0263, "Ref vs CEM": 0.1015, "Ref vs CMA-ES": 0.0044, "Ref vs Price": 0.1665,
    "GD vs CEM": 0.1067, "GD vs CMA-ES": 0.0285, "GD vs Price": 0.1558,
    "CEM vs CMA-ES": 0.0994, "CEM vs Price": 0.1955,
    "CMA-ES vs Price": 0.1699,
}
TABLE2_SOURCE = "ICRA2013 §VI.E, Table II"
# ICRA 2013, §VI.E: "the closest solutions to the reference ... are obtained from the CMA-ES and the GD methods".
TABLE2_CLOSEST_TWO = ("CMA-ES", "GD")

# ICRA 2013, §VI.A-D (Fig. 3-6): iterations to convergence reported for each optimiser.
CONVERGENCE_ICRA2013 = {
    "GD": "200-300 iterations with a proper initial guess (Fig. 3, §VI.A)",
    "CEM": "50-500 iterations, 50-400 samples, best 10 % kept (Fig. 4, §VI.B)",
    "CMA-ES": "about 10000 iterations at population 8, 3000-4000 at 3x the population (Fig. 5, §VI.C)",
    "Price": "about 15000 iterations at population 300 (Fig. 6, §VI.D)",
}

# CHAPTER §4 (thruster-failure recovery on Girona 500).
RECOVERY_TARGET_M = 3.0            # §4, Fig. 12/14: "move 3m in the surge direction"
RECOVERY_HORIZON_S = 60.0          # §4, eq. 8: T = 60 s
RECOVERY_STOP_RADIUS_M = 0.2       # §4, eq. 8: the episode stops within 0.2 m of the target
RECOVERY_REPEATS = 50              # §4: "the optimization process was repeated 50 times for each optimization algorithm"
POLICY_PARAMETERS = {"constant": 2, "time": 8, "state": 32}  # §4: 2, 8 and 32 optimisation parameters
RECOVERY_OPTIMISERS = ("Price", "SA", "DE")  # §4: Modified Price's, Simulated Annealing, Differential Evolution
# Fig. 12: the original controller reaches the target healthy and fails with the right surge thruster off.
FIG12_CLAIM = "original controller reaches the 3 m target when healthy, fails (position error grows) with the right surge thruster broken"
FIG13_CLAIM = "every policy kind found by every optimiser brings the damaged AUV to the target (trajectories similar)"
FIG14_CLAIM = "the state-dependent policy recovers the damaged AUV in simulation; the original controller does not"
# CHAPTER §3.5: reversible DMP timing t = t_final + ln(s)/alpha: the robot retracts along the skill.
REVERSAL_CLAIM = "reversing the phase mid-way retracts the arm back towards the start of the skill"
# CHAPTER §3.7: the 3-input RFDM has 3 x 4 x 3 = 36 rules and 7 output constants.
RFDM3_RULES = 36

# IAUV2014 §V (Fig. 10-11): four valves on a panel, 8 learned DoF, 80 % success in the water tank.
IAUV_DOFS = 8
IAUV_VALVES = 4
IAUV_SUCCESS_RATE = 0.80
IAUV_GAUSSIANS = 20
IAUV_DEMONSTRATIONS = 3

# CARRERA2012 §3.1: the EKF "fills the gaps" of the low-rate camera with the AHRS (a claim, no number).
EKF_CLAIM = "the EKF fills the camera's gaps (camera 0.005 m, AHRS 0.5 m/s^2)"
# CARRERA2012 Fig. 5-6: the complete grasp-and-turn loop under the valve's perturbation (a claim, no rate).
GRASP_TURN_CLAIM = "the valve is grasped and turned in closed loop while the panel is perturbed"
# ICRA2013 Fig. 5 / CHAPTER §3.5: the RFDM's negative decision retracts along the skill and the approach resumes.
RETRACT_RESUME_CLAIM = "the RFDM retracts along the learned path while the valve moves, then resumes"
# CHAPTER §2 / the PANDORA tank mission: 29 valves turned in over 3 hours (currents, blocked valves, unknown panel pose).
TANK_VALVES = 29
TANK_HOURS = 3.0

# ICRA 2013 §IV, Fig. 2: six demonstrations, one reproduction reaching the valve.
FIG2_DEMONSTRATIONS = 6

# What the report calls "reproduced" (stated in the report itself).
TOLERANCES = {
    "table2_abs": 0.03,          # |vjax - paper| RMSE between surfaces (the surfaces span [0, 1])
    "success_rate_min": 0.8,     # a recovery claim holds if at least 80 % of the repeats succeed
    "reach_m": 0.2,              # the chapter's stop radius: "reached"
    "retract_m": 0.01,           # back within 1 cm of the first attractor
    "valve_reach_m": 0.05,       # the 8-DoF reproduction ends within 5 cm of the valve
}
