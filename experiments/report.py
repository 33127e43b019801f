"""The reproduction report: every table and figure of the four papers, the paper's number or claim
beside vjax's, with the setting, the device and a verdict computed from the numbers.

    python -m experiments.report --out results          # after python -m experiments.reproduce --out results
    python -m experiments.report --out results --quick  # say that the results come from a quick run

``experiments.reproduce`` calls :func:`write_report` at its end. vjax's numbers are read from the
experiments' own ``OUT/<experiment>/summary.json`` files (never typed in); the papers' numbers are the
constants of ``experiments/paper_numbers.py`` (paper, section, table or figure cited there). An
experiment whose summary is missing (it failed or was not run) is reported as "not run". Writes
``OUT/report.md`` and ``OUT/report.html`` (the same tables, the figures embedded as base64 PNG).
"""

from __future__ import annotations

import argparse
import base64
import html
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from experiments import paper_numbers as P

EXPERIMENTS = ("fuzzy_tuning", "fuzzy_tuning_human", "sweep_fuzzy", "price_variants", "dmp_reaching",
               "dmp_lasa", "fault_recovery", "failure_atlas", "valve_mission", "persistent_autonomy")
NOT_RUN = "not run"
MISSION_NOT_RUN = ("valve_mission has no summary (not in reproduce's default set: "
                   "python -m experiments.reproduce --quick --only valve_mission)")
TOL = P.TOLERANCES


@dataclass
class Row:
    item: str            # the table cell / figure / claim
    paper: str           # the paper's number or claim
    vjax: str            # vjax's value (or "not run")
    verdict: str         # "reproduced", "differs", "not run", "not implemented", "vjax only"
    why: str = ""        # one line: the tolerance or the reason


@dataclass
class Section:
    title: str
    source: str
    setting: str = ""
    rows: list = field(default_factory=list)
    figures: list = field(default_factory=list)   # (label, path relative to OUT or None if missing)


# ------------------------------------------------------------------------------------ helpers


def load_summaries(out_dir: Path) -> dict:
    """``{experiment: summary dict or None}`` for every experiment (and ``fuzzy_tuning/rfdm3``)."""
    found = {}
    for name in (*EXPERIMENTS, "fuzzy_tuning/rfdm3"):
        path = Path(out_dir) / name / "summary.json"
        try:
            found[name] = json.loads(path.read_text())
        except (OSError, ValueError):
            found[name] = None
    return found


def get(summary, *keys):
    """``summary[k0][k1]...`` or None where any level is missing."""
    value = summary
    for key in keys:
        if isinstance(value, dict) and key in value:
            value = value[key]
        elif isinstance(value, list) and isinstance(key, int) and -len(value) <= key < len(value):
            value = value[key]
        else:
            return None
    return value


def number(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) else None


def fmt(value, digits: int = 4) -> str:
    if value is None:
        return NOT_RUN
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e-3 or abs(value) >= 1e4 else f"{value:.{digits}f}"
    return str(value)


def within(vjax, paper: float, tol: float, unit: str = "") -> tuple[str, str]:
    """(verdict, why) for |vjax - paper| <= tol."""
    v = number(vjax)
    if v is None:
        return NOT_RUN, "no value in the summary"
    gap = abs(v - paper)
    if gap <= tol:
        return "reproduced", f"|{v:.4g} - {paper:.4g}| = {gap:.3g} <= {tol:g}{unit}"
    return "differs", f"|{v:.4g} - {paper:.4g}| = {gap:.3g} > {tol:g}{unit}"


def compare(vjax, op: str, bound: float, what: str = "") -> tuple[str, str]:
    """(verdict, why) for ``vjax op bound`` (op in <, <=, >, >=, ==)."""
    v = number(vjax)
    if v is None:
        return NOT_RUN, "no value in the summary"
    ok = {"<": v < bound, "<=": v <= bound, ">": v > bound, ">=": v >= bound, "==": v == bound}[op]
    return ("reproduced" if ok else "differs"), f"{what}{v:.4g} {op if ok else 'not ' + op} {bound:g}"


def figure(out_dir: Path, label: str, relative: str):
    path = Path(out_dir) / relative
    return (label, relative if path.is_file() else None)


def budget_line(summary, name: str) -> str:
    if summary is None:
        return f"{name}: {NOT_RUN}"
    opt = summary.get("optimisers") or {}
    parts = [f"{k}: {v.get('iterations')} iterations / {v.get('evaluations')} evaluations"
             for k, v in opt.items() if isinstance(v, dict)]
    restarts = summary.get("restarts")
    return f"{name}: tutor {summary.get('tutor')}, {restarts} restart(s), " + "; ".join(parts)


# ------------------------------------------------------------------------------- the sections


def icra2013(s: dict, out: Path) -> Section:
    tuned = s["fuzzy_tuning"]
    sec = Section("ICRA 2013: hierarchical valve turning (Table II, Fig. 2-7)", P.PAPERS["ICRA2013"])
    sec.setting = budget_line(tuned, "fuzzy_tuning") + "; " + budget_line(s["fuzzy_tuning_human"], "fuzzy_tuning_human")
    for cell, paper in P.TABLE2_ICRA2013.items():
        value = get(tuned, "table2", cell) if tuned else None
        verdict, why = within(value, paper, TOL["table2_abs"]) if tuned else (NOT_RUN, "fuzzy_tuning has no summary")
        if verdict == "differs":
            why += "; the tutor is a synthetic TSK (the paper's was a human), other budgets and sessions"
        sec.rows.append(Row(f"Table II {cell} (tutor tsk)", f"{paper:.4f}", fmt(number(value)), verdict, why))
    # the paper's qualitative reading of Table II
    refs = {m: number(get(tuned, "table2", f"Ref vs {m}")) for m in ("GD", "CEM", "CMA-ES", "Price")} if tuned else {}
    if refs and all(v is not None for v in refs.values()):
        closest = tuple(sorted(refs, key=refs.get)[:2])
        ok = set(closest) == set(P.TABLE2_CLOSEST_TWO)
        sec.rows.append(Row("Table II: the two closest to Ref", " and ".join(P.TABLE2_CLOSEST_TWO),
                            " and ".join(closest), "reproduced" if ok else "differs",
                            "the two smallest Ref-vs-optimiser RMSEs"))
    else:
        sec.rows.append(Row("Table II: the two closest to Ref", " and ".join(P.TABLE2_CLOSEST_TWO), NOT_RUN, NOT_RUN,
                            "fuzzy_tuning has no summary"))
    human = s["fuzzy_tuning_human"]
    for m in ("GD", "CEM", "CMA-ES", "Price"):
        value = number(get(human, "table2", f"Ref vs {m}"))
        paper = P.TABLE2_ICRA2013[f"Ref vs {m}"]
        verdict, why = within(value, paper, TOL["table2_abs"]) if human else (NOT_RUN, "fuzzy_tuning_human has no summary")
        if verdict == "differs":
            why += "; a simulated human tutor (noise, delay) is not the paper's tutor"
        sec.rows.append(Row(f"Table II Ref vs {m} (simulated human tutor)", f"{paper:.4f}", fmt(value), verdict, why))
    for m, claim in P.CONVERGENCE_ICRA2013.items():
        its, evals = get(tuned, "optimisers", m, "iterations"), get(tuned, "optimisers", m, "evaluations")
        vjax = NOT_RUN if its is None else f"budget {its} iterations, {evals} evaluations; RMSE vs Ref {fmt(number(get(tuned, 'optimisers', m, 'rmse_vs_ref')))}"
        sec.rows.append(Row(f"Fig. 3-6 convergence, {m}", claim, vjax, "not comparable" if its is not None else NOT_RUN,
                            "vjax runs a fixed budget (the papers report iterations to convergence); see the figure"))
    n_demo = len(get(s["dmp_reaching"], "reaching_3d", "demonstration_starts_reproduced") or []) or None
    err = number(get(s["dmp_reaching"], "reaching_3d", "final_position_error_m"))
    verdict, why = compare(err, "<", TOL["valve_reach_m"], "final error (m) ")
    sec.rows.append(Row("Fig. 2 reaching from 6 demonstrations", f"{P.FIG2_DEMONSTRATIONS} demonstrations, the reproduction reaches the valve",
                        NOT_RUN if err is None else f"{fmt(n_demo)} demonstrations, final error {fmt(err)} m",
                        verdict, why))
    cl = get(tuned, "closed_loop")
    if isinstance(cl, dict):
        for arm, rec in cl.items():
            sec.rows.append(Row(f"Fig. 8 closed loop: {arm}", "the RFDM slows / reverses the reach when the valve moves",
                                f"reach {fmt(number(rec.get('reach_rate')))}, collisions {fmt(number(rec.get('collision_rate')))} "
                                f"of {rec.get('trials')} trials", "vjax only", "the paper reports no rates; vjax's simulated loop"))
    for label, rel in (("Fig. 2 reaching", "dmp_reaching/fig2_reaching.png"),
                       ("Fig. 3-6 parameter convergence", "fuzzy_tuning/fig3-6_parameter_convergence.png"),
                       ("objective convergence", "fuzzy_tuning/objective_convergence.png"),
                       ("Fig. 7 surfaces and membership functions", "fuzzy_tuning/fig7_surfaces.png"),
                       ("closed loop with a moving valve (Fig. 8 setting)", "fuzzy_tuning/fig5_closed_loop.png"),
                       ("Fig. 7 (simulated human tutor)", "fuzzy_tuning_human/fig7_surfaces.png")):
        sec.figures.append(figure(out, label, rel))
    return sec


def chapter(s: dict, out: Path) -> Section:
    fr, reach = s["fault_recovery"], s["dmp_reaching"]
    sec = Section("Book chapter: persistent autonomy (§3.5 reversal, §3.7 3-input RFDM, §4 Fig. 12-14)",
                  P.PAPERS["CHAPTER"])
    task = get(fr, "task") or {}
    sec.setting = (f"fault_recovery: {task.get('repeats', NOT_RUN)} repeats (paper {P.RECOVERY_REPEATS}), "
                   f"{task.get('evaluations_budget', NOT_RUN)} evaluations per search")
    retract = number(get(reach, "retract", "final_distance_to_first_attractor_m"))
    verdict, why = compare(retract, "<=", TOL["retract_m"], "distance (m) ")
    sec.rows.append(Row("§3.5 reversal mid-way (Fig. 5)", P.REVERSAL_CLAIM,
                        NOT_RUN if retract is None else f"final distance to the first attractor {fmt(retract)} m",
                        verdict, why))
    r3 = s["fuzzy_tuning/rfdm3"]
    n3 = len(get(r3, "parameter_names") or []) or None
    best3 = min((number(v.get("rmse_vs_ref")) for v in (get(r3, "optimisers") or {}).values()
                 if isinstance(v, dict) and number(v.get("rmse_vs_ref")) is not None), default=None)
    sec.rows.append(Row("§3.7 3-input RFDM (36 rules, Fig. 8 surface)", "no tuning numbers published",
                        f"{fmt(n3)} parameters tuned; best RMSE vs Ref {fmt(best3)}", "vjax only" if r3 else NOT_RUN,
                        "the chapter reports the structure only"))
    for what, key, paper in (("horizon T (s)", "horizon_s", P.RECOVERY_HORIZON_S),
                             ("stop radius (m)", "stop_radius_m", P.RECOVERY_STOP_RADIUS_M)):
        verdict, why = within(task.get(key), paper, 1e-9)
        sec.rows.append(Row(f"eq. 8 {what}", fmt(paper), fmt(number(task.get(key))), verdict, why))
    healthy = number(get(fr, "original_controller", "final_error_healthy_m"))
    broken = number(get(fr, "original_controller", "final_error_broken_m"))
    if healthy is None or broken is None:
        sec.rows.append(Row("Fig. 12 original controller", P.FIG12_CLAIM, NOT_RUN, NOT_RUN, "fault_recovery has no summary"))
    else:
        ok = healthy < TOL["reach_m"] <= broken
        sec.rows.append(Row("Fig. 12 original controller", P.FIG12_CLAIM,
                            f"final error healthy {healthy:.3f} m, broken {broken:.3f} m", "reproduced" if ok else "differs",
                            f"healthy < {TOL['reach_m']} m <= broken"))
    policies = get(fr, "policies") or {}
    for kind, n_par in P.POLICY_PARAMETERS.items():
        for opt in P.RECOVERY_OPTIMISERS:
            rec = get(policies, kind, opt)
            rate = number(get(rec, "success_rate"))
            verdict, why = compare(rate, ">=", TOL["success_rate_min"], "success rate ")
            par = get(rec, "parameters")
            if rec is not None and par != n_par:
                verdict, why = "differs", f"{par} parameters, the paper has {n_par}"
            vjax = NOT_RUN if rec is None else (f"success {fmt(rate)}, final distance median "
                                                f"{fmt(number(rec.get('final_distance_median')))} m, {par} parameters")
            sec.rows.append(Row(f"Fig. 13 {kind} policy, {opt}", f"reaches the target; {n_par} parameters", vjax, verdict, why))
        for opt in ("CMA-ES", "GD-BPTT"):
            rec = get(policies, kind, opt)
            if rec is not None:
                sec.rows.append(Row(f"{kind} policy, {opt} (beyond the chapter)", "-",
                                    f"success {fmt(number(rec.get('success_rate')))}", "vjax only", "not in the chapter"))
    state = [number(get(policies, "state", o, "final_distance_median")) for o in P.RECOVERY_OPTIMISERS]
    state = [v for v in state if v is not None]
    if state and broken is not None:
        ok = max(state) < TOL["reach_m"] <= broken
        sec.rows.append(Row("Fig. 14 simulated recovery", P.FIG14_CLAIM,
                            f"state policy median final distance <= {max(state):.3f} m; original {broken:.3f} m",
                            "reproduced" if ok else "differs", f"state policy < {TOL['reach_m']} m <= original"))
    else:
        sec.rows.append(Row("Fig. 14 simulated recovery", P.FIG14_CLAIM, NOT_RUN, NOT_RUN, "fault_recovery has no summary"))
    mission = s["valve_mission"]
    found = get(mission, "retract_resume", "plotted")
    if mission is None:
        sec.rows.append(Row("Fig. 5 retract and resume in the closed-loop mission", P.RETRACT_RESUME_CLAIM, NOT_RUN,
                            NOT_RUN, MISSION_NOT_RUN))
    else:
        ok = bool(found) and get(found, "segment") is not None
        sec.rows.append(Row("Fig. 5 retract and resume in the closed-loop mission", P.RETRACT_RESUME_CLAIM,
                            f"{get(found, 'conditions')}: {get(found, 'outcome')}, retreat "
                            f"{fmt(number(get(found, 'segment', 'retreat_s')), 3)} s of the skill" if ok
                            else "no recorded episode retracted and resumed",
                            "reproduced" if ok else "differs",
                            "an approach retraction by the untuned RFDM-2 followed by progress (valve_mission)"))
    sec.rows.append(Row("§4 broken thruster in the complete mission (learned recovery)", "-",
                        mission_rates(mission, ("broken_thruster", "broken_thruster_recovery")),
                        "vjax only" if mission else NOT_RUN, "the chapter recovers the vehicle alone, not a valve-turning mission"))
    persistent = s["persistent_autonomy"]
    m0 = get(persistent, "missions", 0)
    if m0 is None:
        sec.rows.append(Row("§2 persistent autonomy (tank mission)", f"{P.TANK_VALVES} valves in over {P.TANK_HOURS:g} h",
                            NOT_RUN, NOT_RUN, "persistent_autonomy has no summary (not in reproduce)"))
    else:
        minutes = number(m0.get("total_time_s"))
        sec.rows.append(Row("§2 persistent autonomy (tank mission)", f"{P.TANK_VALVES} valves in over {P.TANK_HOURS:g} h",
                            f"{m0.get('valves_turned')} of {m0.get('valve_tasks')} valve tasks turned, "
                            f"{m0.get('blocked_reported_correctly')} of {m0.get('locked_valves')} blocked ones reported, "
                            + (f"{minutes / 60:.1f} min simulated" if minutes is not None else "time " + NOT_RUN),
                            "not comparable",
                            "the tank's attempts and re-configurations are not public; simulated time leaves out "
                            "transit and re-configuration"))
    sec.rows.append(Row("Fig. 14 real-robot trajectory", "the learned policy on Girona 500 behaves as in simulation", "-",
                        "not implemented", "vjax has no real robot"))
    atlas = s["failure_atlas"]
    sec.rows.append(Row("failure atlas (every single-thruster failure)", "-",
                        NOT_RUN if atlas is None else f"reachable fraction {fmt(number(atlas.get('reachable_fraction')))} "
                                                      f"of {atlas.get('cells')} cells", "vjax only" if atlas else NOT_RUN,
                        "an extension beyond the chapter"))
    for label, rel in (("Fig. 5 reversal mid-way", "dmp_reaching/fig5_retract.png"),
                       ("Fig. 5 retract and resume in the mission", "valve_mission/fig_retract_resume.png"),
                       ("persistent-autonomy timeline", "persistent_autonomy/fig_timeline.png"),
                       ("§3.7 3-input RFDM surfaces", "fuzzy_tuning/rfdm3/fig7_surfaces.png"),
                       ("Fig. 12 thruster commands", "fault_recovery/fig12_thruster_commands.png"),
                       ("Fig. 13 policies", "fault_recovery/fig13_policies.png"),
                       ("Fig. 14 trajectories", "fault_recovery/fig14_trajectories.png"),
                       ("failure atlas", "failure_atlas/atlas.png")):
        sec.figures.append(figure(out, label, rel))
    return sec


def gradient_comparison(s: dict, out: Path) -> Section:
    """Issue 13: GD-BPTT beside the derivative-free methods on one engine (fault_recovery's ``comparison``)."""
    comp = get(s["fault_recovery"], "comparison") or {}
    sec = Section("Beyond the chapter: gradient descent through the dynamics vs derivative-free search (Fig. 13 task)",
                  "vjax (experiments/fault_recovery.py)")
    sec.setting = comp.get("counting", "")
    kinds = comp.get("kinds") or {}
    if not kinds:
        sec.rows.append(Row("GD-BPTT vs Price, SA, DE, CMA-ES", "-", NOT_RUN, NOT_RUN, "fault_recovery has no comparison"))
    for kind, block in kinds.items():
        for name, m in (block.get("methods") or {}).items():
            vjax = (f"success {fmt(number(m.get('success_rate')))}, final distance median "
                    f"{fmt(number(m.get('final_distance_median')))} m; {fmt(number(m.get('wall_s')))} s, "
                    f"{m.get('evaluations')} evaluations ({fmt(number(m.get('gradient_evaluations')))} gradients, "
                    f"{fmt(number(m.get('episodes_simulated')))} episodes simulated), engine {m.get('engine')}; "
                    f"success at equal wall time ({fmt(number(block.get('equal_wall_s')))} s) "
                    f"{fmt(number(m.get('success_rate_at_equal_wall')))}, at equal episodes "
                    f"({fmt(number(block.get('equal_episodes')))}) {fmt(number(m.get('success_rate_at_equal_episodes')))}")
            sec.rows.append(Row(f"{kind} policy, {name}", "-", vjax, "vjax only", "not in the chapter"))
    sec.figures.append(figure(out, "success and final distance vs wall time and episodes",
                              "fault_recovery/fig_gradient_vs_derivative_free.png"))
    return sec


def iauv2014(s: dict, out: Path) -> Section:
    reach = s["dmp_reaching"]
    sec = Section("IAUV 2014: an I-AUV learns valve turning (8 DoF, four valves, Fig. 7-12)", P.PAPERS["IAUV2014"])
    dofs = get(reach, "auv_8dof", "dofs")
    verdict, why = within(len(dofs) if dofs else None, P.IAUV_DOFS, 0)
    sec.rows.append(Row("learned DoF (AUV x, y, z, yaw + end-effector x, y, z, roll)", str(P.IAUV_DOFS),
                        fmt(len(dofs) if dofs else None), verdict, why))
    valves = get(reach, "auv_8dof", "valves") or []
    errors = [number(v.get("end_effector_final_error_m")) for v in valves if isinstance(v, dict)]
    errors = [e for e in errors if e is not None]
    if errors:
        rate = sum(e < TOL["valve_reach_m"] for e in errors) / len(errors)
        verdict, why = compare(rate, ">=", P.IAUV_SUCCESS_RATE, f"fraction of valves within {TOL['valve_reach_m']} m ")
        vjax = f"{len(errors)} valves, {rate:.0%} within {TOL['valve_reach_m']} m (largest {max(errors):.3f} m)"
    else:
        verdict, why, vjax = NOT_RUN, "dmp_reaching has no summary", NOT_RUN
    sec.rows.append(Row("Fig. 10-11 four valves, success", f"{P.IAUV_VALVES} valves, {P.IAUV_SUCCESS_RATE:.0%} success (water tank)",
                        vjax, verdict, why + " (simulated reproduction, not the tank)"))
    via = get(reach, "via_point_refinement") or {}
    sec.rows.append(Row("via-point refinement by gradients", "-",
                        NOT_RUN if not via else f"miss {fmt(number(via.get('via_point_miss_before_m')))} -> "
                                                f"{fmt(number(via.get('via_point_miss_after_m')))} m",
                        "vjax only" if via else NOT_RUN, "an extension (gradients through the rollout)"))
    lasa = s["dmp_lasa"]
    ours, theirs = number(get(lasa, "mean_rmse", "vjax-consistent")), number(get(lasa, "mean_rmse", "movement_primitives-mean"))
    if ours is not None and theirs is not None:
        ok = ours <= 1.2 * theirs
        sec.rows.append(Row("LASA shapes: vjax vs movement_primitives", "-",
                            f"mean RMSE {ours:.3f} vs {theirs:.3f} ({len(get(lasa, 'shapes') or [])} shapes)",
                            "reproduced" if ok else "differs", "vjax-consistent <= 1.2 x movement_primitives-mean"))
    else:
        sec.rows.append(Row("LASA shapes: vjax vs movement_primitives", "-", NOT_RUN, NOT_RUN, "dmp_lasa has no summary"))
    mission = s["valve_mission"]
    tank = number(get(mission, "paper_conditions", "success_rate"))
    verdict, why = compare(tank, ">=", P.IAUV_SUCCESS_RATE, "success under the tank's conditions ")
    sec.rows.append(Row("§V valve turning in the tank (complete mission)",
                        f"{P.IAUV_SUCCESS_RATE:.0%} success ({P.IAUV_VALVES} valves, water tank)",
                        NOT_RUN if tank is None else
                        f"{tank:.3f} of {mission.get('trials')} simulated tank missions (valves {mission.get('valves')})",
                        verdict, (MISSION_NOT_RUN if mission is None else why) if tank is None
                        else why + " (MJX tank: no current, fixed panel, valves free)"))
    for label, rel in (("Fig. 10-12 (8-DoF AUV + end-effector)", "dmp_reaching/auv8dof.png"),
                       ("Fig. 10-12 closed-loop 8-DoF reproduction vs the demonstrations",
                        "valve_mission/fig_reproduction_8dof.png"),
                       ("a complete mission episode", "valve_mission/fig_episode.png"),
                       ("success vs disturbance", "valve_mission/fig_success_vs_disturbance.png"),
                       ("LASA shapes", "dmp_lasa/lasa_shapes.png")):
        sec.figures.append(figure(out, label, rel))
    return sec


def mission_rates(mission, names) -> str:
    """The vjax cell of valve_mission's success rates for ``names`` (``main`` or ablations)."""
    if mission is None:
        return NOT_RUN
    cells = []
    for name in names:
        rate = number(get(mission, "success_rate") if name == "main" else get(mission, "ablations", name, "success_rate"))
        cells.append(f"{name} {NOT_RUN}" if rate is None else f"{name} {rate:.3f}")
    return "; ".join(cells) + f" ({mission.get('trials')} trials)"


def carrera2012(s: dict, out: Path) -> Section:
    sec = Section("Carrera et al. 2012: towards autonomous valve turning", P.PAPERS["CARRERA2012"])
    mission = s["valve_mission"]
    if mission is not None:
        sec.setting = (f"valve_mission: {mission.get('trials')} randomised trials, valves {mission.get('valves')}, "
                       f"{mission.get('rfdm')}")
    ekf = get(mission, "ekf")
    gap_ekf, gap_cam = number(get(ekf, "gaps_rmse_ekf_m", "norm")), number(get(ekf, "gaps_rmse_camera_held_m", "norm"))
    if gap_ekf is None or gap_cam is None:
        sec.rows.append(Row("§3.1 EKF (constant acceleration, camera + AHRS)", P.EKF_CLAIM, NOT_RUN, NOT_RUN,
                            "valve_mission has no recorded episode with a camera gap" if mission else MISSION_NOT_RUN))
    else:
        verdict, why = compare(gap_ekf, "<=", gap_cam, "RMSE in the gaps (m), EKF vs the held camera sample: ")
        sec.rows.append(Row("§3.1 EKF (constant acceleration, camera + AHRS)", P.EKF_CLAIM,
                            f"RMSE in the gaps {gap_ekf:.4f} m (held camera {gap_cam:.4f} m), overall "
                            f"{fmt(number(get(ekf, 'rmse_ekf_m', 'norm')))} m over {get(ekf, 'steps')} steps",
                            verdict, why))
    free = number(get(mission, "success_rate_free_valves", "success_rate"))
    verdict, why = compare(free, ">=", TOL["success_rate_min"], "free-valve trials turned ")
    sec.rows.append(Row("Fig. 5-6 grasp-and-turn loop with perturbations", P.GRASP_TURN_CLAIM,
                        NOT_RUN if free is None else
                        f"{free:.3f} of the free-valve trials turned under the randomised disturbance "
                        f"(all trials {fmt(number(mission.get('success_rate')), 3)}, {mission.get('trials')} trials)",
                        verdict, (MISSION_NOT_RUN if mission is None else why) if free is None
                        else why + " (panel oscillation, current, drop-outs; MJX world)"))
    sec.rows.append(Row("ablations of the complete mission (same trials)", "-",
                        mission_rates(mission, ("main", "no_rfdm", "no_ekf", "no_force_control", "no_gap_aid",
                                                "nav_aid")),
                        "vjax only" if mission else NOT_RUN, "each part removed in turn; the ones not run are 'not run'"))
    sec.figures.append(figure(out, "EKF vs camera and truth, gaps filled", "valve_mission/fig_ekf.png"))
    sec.figures.append(figure(out, "Fig. 5-6 a rendered mission (MuJoCo frames)", "valve_mission/fig_rendered_episode.png"))
    sec.rows.append(Row("Table 1 fuzzy rule base (2 inputs)", "9 rules",
                        fmt(len([n for n in (get(s["fuzzy_tuning"], "parameter_names") or []) if n.startswith("y")]) or None),
                        "vjax only" if s["fuzzy_tuning"] else NOT_RUN, "output constants of the 2-input RFDM (ICRA 2013 Table I)"))
    return sec


def beyond(s: dict, out: Path) -> Section:
    sec = Section("Beyond the papers: hyperparameter sweeps and Modified Price variants", "vjax")
    sweep = s["sweep_fuzzy"]
    if sweep:
        best = {}
        for r in sweep.get("rows", []):
            rate = number(r.get("success_rate"))
            if rate is not None and rate >= best.get(r.get("block"), -1):
                best[r.get("block")] = rate
        for block, rate in best.items():
            sec.rows.append(Row(f"sweep_fuzzy {block}: best success rate to RMSE {sweep.get('target_rmse')}", "-",
                                fmt(rate), "vjax only", "the papers give no sweeps"))
    else:
        sec.rows.append(Row("sweep_fuzzy", "-", NOT_RUN, NOT_RUN, "no summary"))
    pv = s["price_variants"]
    if pv:
        for variant, problems in (pv.get("variants") or {}).items():
            text = ", ".join(f"{p} {fmt(number(r.get('success_rate')))}" for p, r in problems.items() if isinstance(r, dict))
            sec.rows.append(Row(f"Modified Price, {variant}: success rate", "-", text, "vjax only",
                                "Brachetti et al.'s choices on standard test functions"))
    else:
        sec.rows.append(Row("price_variants", "-", NOT_RUN, NOT_RUN, "no summary"))
    sec.figures.append(figure(out, "sweep heatmaps", "sweep_fuzzy/sweep_heatmaps.png"))
    return sec


# ------------------------------------------------------------------------------------- output


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(sections, header: dict) -> str:
    lines = ["# vjax reproduction report", ""]
    lines += [f"* **{k}**: {v}" for k, v in header.items()]
    lines += ["", "Verdicts are computed from the numbers: *reproduced* if the stated tolerance holds, *differs* "
              "otherwise, *not run* where the experiment left no summary, *not implemented* where vjax has no "
              "counterpart yet, *vjax only* for results the papers do not report, *not comparable* where the "
              f"settings differ in kind. Tolerances: {', '.join(f'{k} = {v}' for k, v in TOL.items())}.", ""]
    for sec in sections:
        lines += [f"## {sec.title}", "", f"Source: {sec.source}.", ""]
        if sec.setting:
            lines += [f"Setting: {sec.setting}.", ""]
        if sec.rows:
            lines += ["| item | paper | vjax | verdict | why |", "|---|---|---|---|---|"]
            lines += [f"| {_cell(r.item)} | {_cell(r.paper)} | {_cell(r.vjax)} | **{r.verdict}** | {_cell(r.why)} |"
                      for r in sec.rows]
            lines += [""]
        if sec.figures:
            lines += ["Figures:", ""]
            lines += [f"* [{label}]({rel})" if rel else f"* {label}: not produced" for label, rel in sec.figures]
            lines += [""]
    return "\n".join(lines) + "\n"


def to_html(sections, header: dict, out_dir: Path) -> str:
    e = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>vjax reproduction report</title>",
             "<style>body{font-family:sans-serif;max-width:75em;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 6px;vertical-align:top}.reproduced{color:#070}"
             ".differs{color:#a00}img{max-width:100%}</style></head><body><h1>vjax reproduction report</h1><ul>"]
    parts += [f"<li><b>{e(k)}</b>: {e(str(v))}</li>" for k, v in header.items()]
    parts.append("</ul>")
    for sec in sections:
        parts.append(f"<h2>{e(sec.title)}</h2><p>Source: {e(sec.source)}.</p>")
        if sec.setting:
            parts.append(f"<p>Setting: {e(sec.setting)}.</p>")
        if sec.rows:
            parts.append("<table><tr><th>item</th><th>paper</th><th>vjax</th><th>verdict</th><th>why</th></tr>")
            parts += [f"<tr><td>{e(r.item)}</td><td>{e(r.paper)}</td><td>{e(r.vjax)}</td>"
                      f"<td class='{e(r.verdict.split()[0])}'>{e(r.verdict)}</td><td>{e(r.why)}</td></tr>"
                      for r in sec.rows]
            parts.append("</table>")
        for label, rel in sec.figures:
            if rel is None:
                parts.append(f"<p>{e(label)}: not produced</p>")
                continue
            data = base64.b64encode((Path(out_dir) / rel).read_bytes()).decode("ascii")
            parts.append(f"<figure><img alt='{e(label)}' src='data:image/png;base64,{data}'>"
                         f"<figcaption>{e(label)} (<a href='{e(rel)}'>{e(rel)}</a>)</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)


def device_description() -> str:
    import jax

    return f"{jax.default_backend()}: " + ", ".join(str(d) for d in jax.devices())


def build_sections(out_dir: Path) -> list:
    summaries = load_summaries(out_dir)
    return [f(summaries, Path(out_dir)) for f in (icra2013, chapter, gradient_comparison, iauv2014, carrera2012, beyond)]


def write_report(out_dir, *, setting: str | None = None, device: str | None = None, html_too: bool = True) -> Path:
    """Write ``out_dir/report.md`` (and ``report.html`` with the figures embedded) from the summaries
    under ``out_dir/<experiment>/summary.json``; returns the Markdown file's path.

    ``setting``: "quick" or "full" (what the experiments were run with; None = not stated);
    ``device``: where they ran (default: this process's ``jax.devices()``)."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ValueError(f"out_dir: expected an existing folder holding the experiments' results, got {str(out_dir)!r}")
    if setting not in (None, "quick", "full"):
        raise ValueError(f"setting: expected 'quick', 'full' or None, got {setting!r}")
    sections = build_sections(out_dir)
    linked = {rel for sec in sections for _, rel in sec.figures if rel}
    others = sorted(p.relative_to(out_dir).as_posix() for p in out_dir.glob("*/**/*.png"))
    others = [rel for rel in others if rel not in linked and not rel.split("/")[-2:-1] == ["parts"]]
    if others:
        sections.append(Section("Every other figure of the run", "the experiments' output folders",
                                figures=[(rel, rel) for rel in others]))
    header = {"setting": setting or "not stated (see each section's budgets)",
              "device": device or device_description(),
              "results folder": str(out_dir),
              "experiments with a summary": ", ".join(n for n, v in load_summaries(out_dir).items() if v) or "none"}
    path = out_dir / "report.md"
    path.write_text(to_markdown(sections, header))
    if html_too:
        (out_dir / "report.html").write_text(to_html(sections, header, out_dir))
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results"), help="the reproduce run's output folder")
    parser.add_argument("--quick", action="store_true", help="the results come from a quick run")
    parser.add_argument("--full", action="store_true", help="the results come from a full run")
    args = parser.parse_args(argv)
    if not args.out.is_dir():
        parser.exit(2, f"{parser.prog}: error: --out {args.out}: not a folder\n")
    setting = "quick" if args.quick else "full" if args.full else None
    print(write_report(args.out, setting=setting))
    return 0


if __name__ == "__main__":
    sys.exit(main())
