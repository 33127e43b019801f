"""Apprenticeship tuning of the RFDM: Fig. 3-7 and Table II of Ahmadzadeh et al. (ICRA 2013), §VI.

From the same untuned RFDM-2, tune its 15 parameters on a simulated tutor session with GD (eq. 3,
plain, its step alpha chosen at every iteration by an Armijo backtracking line search in the paper's
range [0, 1] by default (``--gd-step-rule``; :class:`vjax.optim.GradientDescent`), and Adam as the optax
variant), the Cross-Entropy Method, CMA-ES and Modified Price's algorithm;
then do the same for the 3-input RFDM-3 of the book chapter (§3.7). Writes, under ``--out``:

* ``convergence.csv``: optimiser, restart, iteration, evaluations, objective (RFDM-2; RFDM-3 in ``rfdm3/``);
* ``table2.csv``: pairwise RMSE between the tuned systems laid out like Table II; Ref is the hidden
  TSK's surface (``--tutor tsk``) or, for ``--tutor human``, the tutor's recorded commands after
  reaction-time alignment (``--align-delay``, ``--align-smoothing``; default ``auto``: the tutor's
  reaction delay and slider smoothing are estimated from the recording alone, each command is paired
  with the inputs the tutor reacted to, and the RFDM's decisions pass through the estimated slider lag
  before they are compared; :func:`vjax.apprenticeship.estimate_reaction_delay`). The text output
  also gives every tuned RFDM's RMSE to the raw and to the delay-aligned commands;
* ``summary.json``: per optimiser ``rmse_vs_ref``, ``iterations``, ``evaluations``, ``wall_s``
  (plus the spread over restarts, compile time, objective, the RMSE to the commands and to the tutor's
  own policy), the tutor's noise floors, and ``closed_loop``: the tutor, every tuned RFDM, the untuned
  RFDM and no RFDM (r = 1) driving the same DMP in the same oscillating-valve worlds (collisions, time
  to reach; :mod:`vjax.closed_loop`);
* ``fig3-6_parameter_convergence.png``, ``objective_convergence.png``, ``fig7_surfaces.png``;
* ``fig5_closed_loop.png``: chapter Fig. 5 in closed loop: the tuned RFDM (CMA-ES) reverses the
  reproduction when the valve starts to oscillate mid-way and resumes when it calms down;
* ``session.npz``: the recorded tutor session.

The session is the closed loop itself: the arm follows a DMP fitted to reaching demonstrations, with
the tutor's slider as its phase rate, while the valve oscillates; the tutor sees what the robot
perceives (:mod:`vjax.tutor`). With ``--restarts N`` every optimiser runs from N random initial
guesses in one vmapped call and the tables report the median over starts and the interquartile
range; Table II and the closed loop use each optimiser's median run.

    python -m experiments.fuzzy_tuning --quick --tutor tsk --out results/fuzzy_tuning
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import paper_numbers
from experiments.common import (Progress, base_parser, cli, ensure_dir, format_table, parse_args, positive_int,
                                status_note)
from vjax import apprenticeship, closed_loop, tutor
from vjax.fuzzy import (
    RFDM2_RULES,
    RFDM3_RULES,
    from_vector,
    memberships,
    rfdm2_hidden_reference,
    rfdm2_untuned,
    rfdm3_hidden_reference,
    rfdm3_untuned,
    to_vector,
    tsk_output,
)
from vjax.data.demonstrations import valve_reaching_demonstrations
from vjax.io import save_figure, write_csv, write_json
from vjax.optim import CMAES, CrossEntropyMethod, GradientDescent, ModifiedPrice

QUICK_TIME = "about 1 to 2 minutes on 2 CPU cores"
TABLE2_NAMES = ("Ref", "GD", "CEM", "CMA-ES", "Price")
# the paper's Table II, from the one place the papers' numbers live (experiments/paper_numbers.py)
PAPER_TABLE2 = {tuple(pair.split(" vs ")): value for pair, value in paper_numbers.TABLE2_ICRA2013.items()}
PAPER_GOAL = 2 * PAPER_TABLE2[("Ref", "GD")]  # issue 16: GD and CMA-ES within 2x of the paper's GD
MAX_REACTION_S = 1.0  # the tutor's reaction delay is searched in [0, 1] s
SMOOTHING_TIMES_S = apprenticeship.DEFAULT_SMOOTHING_TIMES_S  # and its slider's time constant in [0, 0.5] s
# chapter Fig. 5 in closed loop: the valve oscillates "in specific times" (2013 §VI): one big oscillation
# (start [s], duration [s], amplitude [m], frequency [Hz], axis y) while the arm is 40 % of the way there
FIG5_EPISODE = (4.0, 6.0, 0.12, 1.0, 1)
REVERSAL = 0.2  # a decision below -0.2 counts as reversing (Fig. 5 summary)
PAPER_ITERATIONS = {"GD": "200-300 (good guess) to 10000-15000", "CEM": "50-500", "CMA-ES": "~10000 (pop 8)",
                    "Price": "~15000 (pop 300)", "GD-Adam": "-"}


@dataclasses.dataclass(frozen=True)
class Budget:
    """Iteration budgets and settings of one mode (quick or full)."""

    session_s: float
    gd_iterations: int
    cem_iterations: int
    cem_samples: int
    cma_iterations: int
    price_iterations: int
    gd_step: float = 1.0  # plain GD learning rate times the number of samples (lr = gd_step / N)
    # plain GD's step rule: "armijo" (backtracking from gd_step / N, then from twice the last accepted step,
    # alpha <= 1) or "fixed" (alpha = gd_step / N at every step, which oscillates on the human tutor's
    # session: the 1/N step is too large for the curvature near the minimum; docs/benchmarks.md)
    gd_step_rule: str = "armijo"
    adam_learning_rate: float = 0.01
    cma_population: int = 8
    price_population: int = 300
    loop_trials: int = 16  # closed-loop comparison: worlds per policy
    loop_duration_s: float = 60.0  # [s] per trial (a full-speed approach takes ~10.6 s)


QUICK = Budget(session_s=60.0, gd_iterations=4000, cem_iterations=150, cem_samples=200, cma_iterations=1500,
               price_iterations=6000)
FULL = Budget(session_s=240.0, gd_iterations=15000, cem_iterations=500, cem_samples=400, cma_iterations=10000,
              price_iterations=15000, loop_trials=64)


def make_optimisers(budget: Budget, num_samples: int) -> dict:
    """name -> (optimiser, iterations). Plain GD's (first trial) rate is scaled by 1/N because J sums
    over N samples; with the Armijo rule its step then follows the objective's curvature, alpha <= 1."""
    return {
        "GD": (GradientDescent(budget.gd_step / num_samples, "sgd", step_rule=budget.gd_step_rule, max_step=1.0),
               budget.gd_iterations),
        "GD-Adam": (GradientDescent(budget.adam_learning_rate, "adam", name="GD-Adam"), budget.gd_iterations),
        "CEM": (CrossEntropyMethod(initial_std=0.2, num_samples=budget.cem_samples), budget.cem_iterations),
        "CMA-ES": (CMAES(initial_std=0.1, population_size=budget.cma_population), budget.cma_iterations),
        "Price": (ModifiedPrice(population_size=budget.price_population), budget.price_iterations),
    }


def run_optimiser(optimiser, iterations, objective, keys, initial_guesses, bounds):
    """One vmapped, jitted call over restarts; returns (result, compile seconds, run seconds)."""
    fn = jax.jit(jax.vmap(lambda k, x: optimiser.run(k, objective, x, iterations, bounds)))
    t0 = time.perf_counter()
    compiled = fn.lower(keys, initial_guesses).compile()
    t1 = time.perf_counter()
    result = jax.block_until_ready(compiled(keys, initial_guesses))
    t2 = time.perf_counter()
    return result, t1 - t0, t2 - t1


def alignment_setting(text: str):
    """``--align-delay`` / ``--align-smoothing``: ``auto`` (estimated from the recording), ``none`` or a
    number of seconds >= 0."""
    if text in ("auto", "none"):
        return text
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and value >= 0):
        import argparse

        raise argparse.ArgumentTypeError(f"expected auto, none or a number of seconds >= 0, got {text!r}")
    return value


def align_demonstration(session, config, align_delay, align_smoothing):
    """The reaction-time alignment of a recorded session: ``(aligned session, delay_steps, tau_s,
    estimate or None)``. ``auto`` settings are estimated from the recording alone
    (:func:`vjax.apprenticeship.estimate_reaction_delay`), never from ``config``."""
    dt = config.dt_s
    if align_delay == "auto":
        delays = None
    else:
        delays = (0,) if align_delay == "none" else (int(round(align_delay / dt)),)
    if align_smoothing == "auto":
        taus = SMOOTHING_TIMES_S
    else:
        taus = (0.0,) if align_smoothing == "none" else (float(align_smoothing),)
    estimate = None
    if delays is None or len(taus) > 1:
        max_delay = min(MAX_REACTION_S, (session.inputs.shape[0] // 4) * dt)
        estimate = apprenticeship.estimate_reaction_delay(session, max_delay, taus, delay_steps=delays)
        delay, tau = estimate.delay_steps, estimate.smoothing_time_s
    else:
        delay, tau = delays[0], taus[0]
    return apprenticeship.align_session(session, delay), delay, tau, estimate


def tune_rfdm(num_inputs: int, tutor_kind: str, seed: int, budget: Budget, restarts: int, progress: Progress,
              align_delay="none", align_smoothing="none"):
    """Simulate a session, align it for the tutor's reaction (``align_*``: ``auto``, ``none`` or seconds)
    and tune the RFDM with every optimiser. Returns a dict of everything computed."""
    rules = RFDM2_RULES if num_inputs == 2 else RFDM3_RULES
    untuned = rfdm2_untuned() if num_inputs == 2 else rfdm3_untuned()
    reference = rfdm2_hidden_reference() if num_inputs == 2 else rfdm3_hidden_reference()
    key_session, key_guess, key_opt = jax.random.split(jax.random.key(seed), 3)
    model = closed_loop.reaching_skill()
    config = tutor.SessionConfig(duration_s=budget.session_s, num_inputs=num_inputs)
    session = tutor.simulate_session(key_session, config, tutor_kind, num_inputs=num_inputs, model=model)
    # reaction-time alignment: pair each command with the inputs the tutor reacted to, and model its slider lag
    aligned, shift, tau, estimate = align_demonstration(session, config, align_delay, align_smoothing)
    smoothing = None if tau == 0 else apprenticeship.smoothing_factor(tau, config.dt_s)
    inputs, commands = aligned.inputs, aligned.command
    floors = apprenticeship.tutor_floors(session.command, session.command_noise_free, session.intent, shift,
                                         smoothing=smoothing)
    floors["ref"] = floors["total_response"] if smoothing is not None else floors["total"]
    floors["reaction_delay_s"] = shift * config.dt_s
    floors["smoothing_time_s"] = tau
    floors["alignment"] = {"delay": str(align_delay), "smoothing": str(align_smoothing),
                           "estimated": estimate is not None,
                           "criterion_rmse": None if estimate is None else estimate.residual_rmse}
    # the simulator's settings, printed beside the estimate as a check (never used to align)
    floors["true_reaction_delay_s"] = config.reaction_delay_steps * config.dt_s if tutor_kind == "human" else 0.0
    floors["true_smoothing_time_s"] = config.smoothing_time_s if tutor_kind == "human" else 0.0
    floors.update(floor_attribution(session, shift, config))
    objective = apprenticeship.tuning_objective(rules, inputs, commands, smoothing)
    bounds = apprenticeship.parameter_bounds(rules)
    grid = apprenticeship.comparison_grid(rules)
    if restarts == 1:
        initial = to_vector(untuned)[None]
    else:
        initial = apprenticeship.random_initial_guesses(key_guess, untuned, restarts)
    keys = jax.random.split(key_opt, restarts)
    progress(f"RFDM-{num_inputs}, tutor {tutor_kind}: {session.inputs.shape[0]} samples, "
             f"{rules.num_parameters} parameters, {restarts} restart(s); reaction delay "
             f"{floors['reaction_delay_s']:.2f} s, "
             f"smoothing {tau:.3f} s ({'estimated' if estimate is not None else 'given'}; simulated "
             f"{floors['true_reaction_delay_s']:.2f} s, {floors['true_smoothing_time_s']:.3f} s); floor vs Ref "
             f"(tutor's own policy) {floors['ref']:.4f}")

    def rmse_vs_ref(params):
        if tutor_kind == "tsk":
            return float(apprenticeship.surface_rmse(params, reference, rules, grid))
        return float(apprenticeship.data_rmse(params, rules, inputs, commands, smoothing))

    runs = {}
    for name, (optimiser, iterations) in make_optimisers(budget, session.inputs.shape[0]).items():
        result, compile_s, wall_s = run_optimiser(optimiser, iterations, objective, keys, initial, bounds)
        values = np.asarray(result.best_value)
        finite = np.isfinite(values)
        rmses = np.array([rmse_vs_ref(from_vector(result.best_x[i], rules)) if finite[i] else np.nan
                          for i in range(restarts)])
        best = int(np.nanargmin(np.where(finite, values, np.nan))) if finite.any() else 0
        runs[name] = dict(result=result, rmses=rmses, best=best, median=median_run(rmses), compile_s=compile_s,
                          wall_s=wall_s,
                          iterations=iterations, finite=finite,
                          status=status_note(result, f"RFDM-{num_inputs} {name}"))
        progress(f"  {name:8s} {iterations:6d} iterations  J = {values[best]:.3e}  RMSE vs Ref (median) "
                 f"{np.nanmedian(rmses) if finite.any() else float('nan'):.4f}  run {wall_s:.2f} s, compile {compile_s:.1f} s")
    return dict(rules=rules, untuned=untuned, reference=reference, session=session, grid=grid, runs=runs,
                objective_untuned=float(objective(to_vector(untuned)[None])[0]), model=model, config=config,
                shift=shift, inputs=inputs, commands=commands, floors=floors, smoothing=smoothing, estimate=estimate,
                gd_step_rule=budget.gd_step_rule)


JUMP = 0.2  # an input step larger than this between two periods (a sensor-age reset, a force pulse...)
AFTER_JUMP_S = 1.0


def floor_attribution(session, shift: int, config) -> dict:
    """How much of the tutor's floor comes from the ``AFTER_JUMP_S`` after a jump of a perceived input
    (the sensor age resets when a sample arrives after a drop-out; a force pulse): the floor over the
    other periods and the share of periods that are near a jump."""
    inputs = np.asarray(session.inputs, dtype=float)
    jump = np.concatenate([[False], np.max(np.abs(np.diff(inputs, axis=0)), axis=1) > JUMP])
    window = int(round(AFTER_JUMP_S / config.dt_s)) + shift
    near = np.convolve(jump.astype(float), np.ones(window + 1), mode="full")[: jump.shape[0]] > 0
    if near.all():
        return {"periods_near_input_jumps": 1.0, "total_away_from_input_jumps": None}
    away = apprenticeship.tutor_floors(session.command, session.command_noise_free, session.intent, shift, ~near)
    return {"periods_near_input_jumps": float(near.mean()), "total_away_from_input_jumps": away["total"]}


def median_run(rmses) -> int:
    """The restart whose RMSE vs Ref is the median of the finite ones (the lower middle for an even count)."""
    rmses = np.asarray(rmses, dtype=float)
    finite = np.flatnonzero(np.isfinite(rmses))
    if finite.size == 0:
        return 0
    return int(finite[np.argsort(rmses[finite], kind="stable")[(finite.size - 1) // 2]])


def best_params(run, rules):
    return from_vector(run["result"].best_x[run["best"]], rules)


def median_params(run, rules):
    return from_vector(run["result"].best_x[run["median"]], rules)


def pairwise_table(outcome, tutor_kind: str, names) -> dict:
    """Table II: RMSE between every pair of systems (Ref first; each optimiser's median run)."""
    rules, grid, runs = outcome["rules"], outcome["grid"], outcome["runs"]
    params = {n: median_params(runs[n], rules) for n in names if n != "Ref"}
    table = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if a == "Ref":
                table[(a, b)] = (float(apprenticeship.surface_rmse(outcome["reference"], params[b], rules, grid))
                                 if tutor_kind == "tsk" else
                                 float(apprenticeship.data_rmse(params[b], rules, outcome["inputs"],
                                                                outcome["commands"], outcome["smoothing"])))
            else:
                table[(a, b)] = float(apprenticeship.surface_rmse(params[a], params[b], rules, grid))
    return table


def write_outputs(out: Path, outcome, tutor_kind: str, restarts: int, progress: Progress, paper: bool):
    ensure_dir(out)
    rules, runs = outcome["rules"], outcome["runs"]
    tutor.save_session(out / "session.npz", outcome["session"])
    rows = []
    for name, run in runs.items():
        evaluations = np.asarray(run["result"].history.evaluations)
        values = np.asarray(run["result"].history.best_value)
        n_iter = run["iterations"]
        stride = max(1, n_iter // 400)
        for r in range(restarts):
            for it in range(stride - 1, n_iter, stride):
                rows.append([name, r, it + 1, int(evaluations[r, it]), float(values[r, it])])
    write_csv(out / "convergence.csv", ["optimiser", "restart", "iteration", "evaluations", "objective"], rows)

    names = TABLE2_NAMES + ("GD-Adam",)
    table = pairwise_table(outcome, tutor_kind, names)
    grid_rows = [[a] + [("" if names.index(b) <= names.index(a) else f"{table[(a, b)]:.6f}") for b in names[1:]]
                 for a in names[:-1]]
    write_csv(out / "table2.csv", ["", *names[1:]], grid_rows)

    session, inputs, commands = outcome["session"], outcome["inputs"], outcome["commands"]
    summary = {
        "rfdm_inputs": rules.num_inputs, "tutor": tutor_kind, "restarts": restarts,
        "ref": ref_description(tutor_kind, outcome),
        "samples": int(session.inputs.shape[0]), "tuning_pairs": int(inputs.shape[0]),
        "objective_untuned": outcome["objective_untuned"],
        "tutor_floors": outcome["floors"],
        "goal_rmse_vs_commands": PAPER_GOAL if tutor_kind == "human" else None,
        "gd_step_rule": outcome.get("gd_step_rule"),
        "optimisers": {},
    }

    def raw_rmse(params):
        return float(apprenticeship.data_rmse(params, rules, session.inputs, session.command))

    for name, run in runs.items():
        rmses = run["rmses"]
        result = run["result"]
        params = median_params(run, rules)
        summary["optimisers"][name] = {
            "rmse_vs_commands": float(apprenticeship.data_rmse(params, rules, inputs, commands, outcome["smoothing"])),
            "rmse_vs_commands_raw": raw_rmse(params),
            "rmse_vs_commands_unaligned": raw_rmse(params),
            "rmse_vs_commands_delay_aligned": float(apprenticeship.data_rmse(params, rules, inputs, commands)),
            "rmse_vs_tutor_policy": float(apprenticeship.data_rmse(params, rules, session.inputs, session.intent)),
            "median_run": run["median"],
            "rmse_vs_ref": float(rmses[run["best"]]),
            "rmse_vs_ref_median": float(np.nanmedian(rmses)) if np.isfinite(rmses).any() else None,
            "rmse_vs_ref_q25": float(np.nanpercentile(rmses, 25)) if np.isfinite(rmses).any() else None,
            "rmse_vs_ref_q75": float(np.nanpercentile(rmses, 75)) if np.isfinite(rmses).any() else None,
            "rmse_vs_ref_all": [None if not np.isfinite(v) else float(v) for v in rmses],
            "diverged_runs": int((~run["finite"]).sum()),
            "objective": float(result.best_value[run["best"]]),
            "iterations": run["iterations"],
            "evaluations": int(result.evaluations[run["best"]]),
            "wall_s": run["wall_s"],
            "compile_s": run["compile_s"],
            "best_parameters": [float(v) for v in result.best_x[run["best"]]],
        }
    summary["parameter_names"] = rules.parameter_names()
    summary["table2"] = {f"{a} vs {b}": v for (a, b), v in table.items()}
    summary["table2_runs"] = "each optimiser's median run over restarts"
    summary["closed_loop"] = outcome["closed_loop"]
    summary["fig5_closed_loop"] = outcome["fig5"]["summary"]
    write_json(out / "summary.json", summary)
    plot_figures(out, outcome, tutor_kind)
    plot_fig5_closed_loop(out, outcome, tutor_kind)

    header = ["optimiser", "RMSE vs Ref: median [IQR] over starts", "best run", "vs raw commands",
              "vs delay-aligned", "vs tutor policy", "iterations", "evaluations", "run s", "paper iterations"]
    body = []
    for name, s in summary["optimisers"].items():
        spread = (f"{s['rmse_vs_ref_median']:.4f} [{s['rmse_vs_ref_q25']:.4f}, {s['rmse_vs_ref_q75']:.4f}]"
                  if s["rmse_vs_ref_median"] is not None else "diverged")
        body.append([name, spread, s["rmse_vs_ref"], s["rmse_vs_commands_raw"], s["rmse_vs_commands_delay_aligned"],
                     s["rmse_vs_tutor_policy"], s["iterations"], s["evaluations"], f"{s['wall_s']:.2f}",
                     PAPER_ITERATIONS[name]])
    floors = outcome["floors"]
    rule = summary["gd_step_rule"]
    lines = [f"RFDM-{rules.num_inputs}, tutor = {tutor_kind}; Ref = {summary['ref']}", format_table(header, body),
             "GD: plain gradient descent (eq. 3), step "
             + ("alpha = 1/N at every iteration" if rule == "fixed" else
                "alpha <= 1 by an Armijo backtracking line search (first trial 1/N, then twice the last accepted "
                "step; every trial counts as an evaluation)") + "; GD-Adam: Adam on the same gradient",
             f"reaction alignment: delay {floors['reaction_delay_s']:.2f} s, slider smoothing "
             f"{floors['smoothing_time_s']:.3f} s "
             f"({'estimated from the recording' if floors['alignment']['estimated'] else 'given'}"
             f"; the simulator's settings, as a check: {floors['true_reaction_delay_s']:.2f} s, "
             f"{floors['true_smoothing_time_s']:.3f} s)",
             f"tutor floors (the tutor's own policy used as an RFDM): vs Ref {floors['ref']:.4f}, vs the raw commands "
             f"{floors['total_raw']:.4f}, vs the delay-aligned commands {floors['total']:.4f}; motor noise "
             f"{floors['motor_noise']:.4f}, delay + smoothing left after the delay alignment {floors['dynamics']:.4f}"
             + (f"; inverting the slider lag on the commands instead would leave {floors['total_inverse']:.4f} "
                f"(the inverse amplifies the motor noise)" if "total_inverse" in floors else "")]
    if floors.get("total_away_from_input_jumps") is not None and floors["total"] > 0:
        lines.append(f"  of the delay-aligned floor: {100 * floors['periods_near_input_jumps']:.0f} % of the periods "
                     f"lie within {AFTER_JUMP_S:g} s (+ the delay) after an input jump > {JUMP} (sensor-age resets, "
                     f"force pulses); away from them it is {floors['total_away_from_input_jumps']:.4f}")
    if tutor_kind == "human":
        for key, label, floor in (("rmse_vs_commands", "Ref", floors["ref"]),
                                  ("rmse_vs_commands_delay_aligned", "the delay-aligned commands", floors["total"]),
                                  ("rmse_vs_commands_raw", "the raw commands", floors["total_raw"])):
            worst = max(summary["optimisers"][m][key] for m in ("GD", "CMA-ES"))
            verdict = ("reached" if worst <= PAPER_GOAL else
                       "not reached: the tutor's own policy already scores above the goal" if floor > PAPER_GOAL else
                       "not reached, though the floor is below the goal")
            lines.append(f"goal (issue 16): GD and CMA-ES <= {PAPER_GOAL:.4f} (2 x the paper's GD "
                         f"{PAPER_TABLE2[('Ref', 'GD')]}) vs {label}: GD {summary['optimisers']['GD'][key]:.4f}, "
                         f"CMA-ES {summary['optimisers']['CMA-ES'][key]:.4f}, floor {floor:.4f}: {verdict}")
    if paper:
        pair_rows = [[f"{a} vs {b}", table[(a, b)], PAPER_TABLE2[(a, b)]] for (a, b) in PAPER_TABLE2]
        lines += ["", f"Table II (RMSE between solutions, median runs): vjax vs the paper (ICRA 2013 Table II). "
                      f"Ref: {summary['ref']}; the paper's Ref is its tutor's recorded knowledge",
                  format_table(["pair", "vjax", "paper"], pair_rows)]
    lines += ["", closed_loop_text(outcome["closed_loop"], outcome["loop_config"])]
    lines += [f"note: {run['status']}" for run in runs.values() if run.get("status")]
    text = "\n".join(lines)
    progress(f"wrote {out}")
    return summary, text


def ref_description(tutor_kind: str, outcome) -> str:
    if tutor_kind == "tsk":
        return "the hidden TSK tutor's output surface on the comparison grid"
    floors = outcome["floors"]
    how = "estimated from the recording" if floors["alignment"]["estimated"] else "given"
    text = (f"the human tutor's recorded commands, each paired with the perceived inputs "
            f"{floors['reaction_delay_s']:.2f} s earlier (its reaction delay, {how})")
    if outcome["smoothing"] is not None:
        text += (f", the RFDM's decisions passed through the tutor's slider lag (first order, "
                 f"{floors['smoothing_time_s']:.3f} s, {how}) before they are compared")
    return text


def loop_summary(metrics: closed_loop.LoopMetrics) -> dict:
    """Statistics over the trials of one policy (times in s, distances in m)."""
    m = jax.tree.map(np.asarray, metrics)
    reached = m.reached.astype(bool)
    clearance = m.min_moving_clearance_m[np.isfinite(m.min_moving_clearance_m)]
    return {
        "trials": int(m.reached.shape[0]),
        "collision_rate": float(np.mean(m.collided)),
        "collision_time_s_mean": float(np.mean(m.collision_time_s)),
        "reach_rate": float(np.mean(reached)),
        "time_to_reach_s_median": float(np.median(m.time_to_reach_s[reached])) if reached.any() else None,
        "time_to_reach_s_mean": float(np.mean(m.time_to_reach_s[reached])) if reached.any() else None,
        "min_moving_clearance_m_median": float(np.median(clearance)) if clearance.size else None,
    }


def compare_in_closed_loop(outcome, tutor_kind: str, budget: Budget, seed: int, progress: Progress):
    """The tutor, every tuned RFDM (median run), the untuned RFDM and no RFDM driving the same DMP in the
    same worlds: ``budget.loop_trials`` sampled ones (metrics) plus the scripted world of chapter Fig. 5
    (last in the batch). All decision makers run as one compiled program (a
    :class:`vjax.closed_loop.SwitchPolicy` vmapped over which member decides and the RFDM's parameters)."""
    rules, model = outcome["rules"], outcome["model"]
    config = dataclasses.replace(outcome["config"], duration_s=budget.loop_duration_s, repeat=False)
    world_keys, policy_keys = jax.random.split(jax.random.key(seed + 1))  # fresh worlds, not the session's
    worlds = closed_loop.stack_worlds(closed_loop.sample_worlds(jax.random.split(world_keys, budget.loop_trials),
                                                                config),
                                      closed_loop.scripted_world(config, [FIG5_EPISODE]))
    keys = jax.random.split(policy_keys, budget.loop_trials + 1)
    tutor_policy = tutor.make_tutor(tutor_kind, config, rules.num_inputs, outcome["reference"], rules)
    untuned = to_vector(outcome["untuned"])
    # name -> (member that decides: 0 tutor, 1 RFDM, 2 r = 1; the RFDM's parameters)
    entries = {"tutor": (0, untuned), "no RFDM (r = 1)": (2, untuned), "untuned RFDM": (1, untuned)}
    entries.update({f"RFDM tuned by {name}": (1, run["result"].best_x[run["median"]])
                    for name, run in outcome["runs"].items()})
    indices = jnp.asarray([i for i, _ in entries.values()])
    thetas = jnp.stack([jnp.asarray(theta, untuned.dtype) for _, theta in entries.values()])

    def one(index, theta):
        policy = closed_loop.SwitchPolicy((tutor_policy, closed_loop.RFDMPolicy(from_vector(theta, rules), rules),
                                           closed_loop.ConstantPolicy(1.0)), index)
        runs = jax.vmap(lambda w, k: closed_loop.closed_loop_in_world(w, model, policy, config, k))(worlds, keys)
        return runs, jax.vmap(lambda r: closed_loop.loop_metrics(r, config))(runs)

    runs, metrics = jax.jit(jax.vmap(one))(indices, thetas)
    results, fig5_runs = {}, {}
    for i, name in enumerate(entries):
        results[name] = loop_summary(jax.tree.map(lambda a: a[i, :-1], metrics))
        if name in ("tutor", "no RFDM (r = 1)", "RFDM tuned by CMA-ES"):
            fig5_runs[name] = jax.tree.map(lambda a: a[i, -1], runs)
    progress(f"closed loop: {budget.loop_trials} worlds of {budget.loop_duration_s:g} s per decision maker")
    outcome["loop_config"] = config
    outcome["fig5"] = fig5_closed_loop(fig5_runs, config)
    return results


def closed_loop_text(results: dict, config) -> str:
    header = ["decision", "collision rate", "collision s (mean)", "reach rate", "time to reach s (median)",
              "clearance m (median)"]
    rows = [[name, r["collision_rate"], r["collision_time_s_mean"], r["reach_rate"],
             "-" if r["time_to_reach_s_median"] is None else f"{r['time_to_reach_s_median']:.2f}",
             "-" if r["min_moving_clearance_m_median"] is None else f"{r['min_moving_clearance_m_median']:.3f}"]
            for name, r in results.items()]
    trials = next(iter(results.values()))["trials"]
    return (f"Closed loop ({trials} oscillating-valve worlds of {config.duration_s:g} s, the same for every decision; "
            f"collision: end-effector within {config.contact_radius_m} m of the valve while it moves faster than "
            f"{config.moving_speed_mps} m/s; reached: within {config.reach_tolerance_m} m of a calm valve at the "
            f"end of the phase)\n" + format_table(header, rows))


def fig5_closed_loop(runs: dict, config) -> dict:
    """Chapter Fig. 5 in closed loop: in the scripted world (one big oscillation mid-way) the
    CMA-ES-tuned RFDM (median run), the tutor and no RFDM drive the reproduction; when and how far each
    reversed, and whether it resumed and reached."""
    summary = {}
    for name, run in runs.items():
        metrics = jax.tree.map(np.asarray, closed_loop.loop_metrics(run, config))
        decision, phase = np.asarray(run.decision), np.asarray(run.trajectory.phase)
        reversed_ = decision < -REVERSAL  # a deliberate backward command (not the slider's noise around 0)
        first = int(np.argmax(reversed_)) if reversed_.any() else None
        summary[name] = {
            "reversed": bool(reversed_.any()),
            "reversal_time_s": None if first is None else float(run.time_s[first]),
            "phase_at_reversal": None if first is None else float(phase[first]),
            "largest_phase_after_reversal": None if first is None else float(phase[first:].max()),
            "reached": bool(metrics.reached),
            "time_to_reach_s": float(metrics.time_to_reach_s) if bool(metrics.reached) else None,
            "collision_time_s": float(metrics.collision_time_s),
        }
    summary["episode"] = dict(zip(("start_s", "duration_s", "amplitude_m", "frequency_hz", "axis"), FIG5_EPISODE))
    return {"summary": summary, "runs": runs, "config": config}


def plot_fig5_closed_loop(out: Path, outcome, tutor_kind: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig5, rules = outcome["fig5"], outcome["rules"]
    runs, config = fig5["runs"], fig5["config"]
    rfdm = runs["RFDM tuned by CMA-ES"]
    tutor_name = "hidden TSK tutor" if tutor_kind == "tsk" else "human tutor"
    fig = plt.figure(figsize=(13, 5.2))
    ax = fig.add_subplot(1, 2, 1)
    _, demos = valve_reaching_demonstrations(jax.random.key(0), num_demos=6, num_dofs=3)
    for i, p in enumerate(demos):
        ax.plot(p[:, 0], p[:, 2], color="0.7", lw=1, label="demonstrations" if i == 0 else None)
    position, decision = np.asarray(rfdm.end_effector_m), np.asarray(rfdm.decision)
    for sign, color, label in ((1, "tab:red", "RFDM: forward (r > 0)"), (-1, "tab:orange", "RFDM: backward (r < 0)")):
        segment = np.where((decision * sign > 0)[:, None], position, np.nan)
        ax.plot(segment[:, 0], segment[:, 2], color=color, lw=2.2, label=label)
    ax.plot(*np.asarray(runs["no RFDM (r = 1)"].end_effector_m)[:, [0, 2]].T, ":", color="k", lw=1,
            label="no RFDM (r = 1)")
    ax.plot(0.0, 0.0, "y*", ms=14, label="valve (nominal)")
    ax.set_xlabel("x (valve frame, approach axis) [m]")
    ax.set_ylabel("z [m]")
    ax.legend(fontsize=7)
    ax.set_title("path", fontsize=9)
    t = np.asarray(rfdm.time_s)
    right = [fig.add_subplot(3, 2, 2), fig.add_subplot(3, 2, 4), fig.add_subplot(3, 2, 6)]
    for name, style in (("RFDM tuned by CMA-ES", "-"), ("tutor", "--"), ("no RFDM (r = 1)", ":")):
        run = runs[name]
        right[0].plot(t, np.asarray(run.decision), style, lw=1.3, label=name if name != "tutor" else tutor_name)
        right[1].plot(t, np.asarray(run.distance_m), style, lw=1.3)
    movement_index = 0 if rules.num_inputs == 2 else 1
    right[2].plot(t, np.asarray(rfdm.inputs)[:, movement_index], lw=1.3, label="perceived movement (input)")
    right[2].plot(t, np.asarray(rfdm.true_inputs)[:, movement_index], "--", lw=1, label="true amplitude / max")
    right[2].plot(t, np.asarray(rfdm.valve_position_m)[:, FIG5_EPISODE[4]] / config.max_amplitude_m, lw=0.6,
                  color="0.5", label="valve displacement / max")
    right[0].set_ylabel("decision r [-1, 1]")
    right[0].legend(fontsize=7)
    right[1].set_ylabel("end-effector to\nvalve distance [m]")
    right[1].axhline(config.contact_radius_m, color="tab:red", lw=0.7)
    right[2].set_ylabel("normalised [-]")
    right[2].set_xlabel("time [s]")
    right[2].legend(fontsize=7)
    fig.suptitle(f"Chapter Fig. 5 in closed loop: RFDM-{rules.num_inputs} tuned by CMA-ES on the {tutor_name}'s "
                 f"session reverses mid-way when the valve oscillates ({FIG5_EPISODE[2]} m, {FIG5_EPISODE[3]} Hz from "
                 f"t = {FIG5_EPISODE[0]} s), then resumes", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig5_closed_loop.png", dpi=100)
    plt.close(fig)


def plot_figures(out: Path, outcome, tutor_kind: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rules, runs = outcome["rules"], outcome["runs"]
    names = list(runs)
    n_sets = sum(rules.num_sets)
    # Fig. 3-6: convergence of the parameters (natural units: widths = exp(log width))
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names):
        run = runs[name]
        path = np.asarray(run["result"].history.best_x[run["best"]])
        path = np.concatenate([path[:, :n_sets], np.exp(path[:, n_sets:2 * n_sets]), path[:, 2 * n_sets:]], axis=1)
        iterations = np.arange(1, path.shape[0] + 1)
        for j in range(path.shape[1]):
            style = "-" if j < n_sets else ("--" if j < 2 * n_sets else ":")
            ax.plot(iterations, path[:, j], style, lw=1)
        ax.set_xscale("log")
        ax.set_title(f"{name}")
        ax.set_xlabel("iteration")
    axes[0][0].set_ylabel("parameter value\n(- centre, -- width, : output)")
    tutor_label = {"tsk": "hidden-TSK tutor", "human": "simulated human tutor"}.get(tutor_kind, f"{tutor_kind} tutor")
    fig.suptitle(f"Fig. 3-6: parameter convergence, RFDM-{rules.num_inputs} on the {tutor_label} (best run of each "
                 "optimiser; centres and widths in normalised input units)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig3-6_parameter_convergence.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for name in names:
        run = runs[name]
        hist = run["result"].history
        ax.loglog(np.asarray(hist.evaluations[run["best"]]), np.asarray(hist.best_value[run["best"]]), label=name)
    ax.set_xlabel("objective evaluations")
    ax.set_ylabel("best J (eq. 4)")
    ax.set_title(f"RFDM-{rules.num_inputs} tuning on the {tutor_label}: objective", fontsize=9)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out / "objective_convergence.png", dpi=110)
    plt.close(fig)

    # Fig. 7: surfaces on top, tuned membership functions below
    ref = ("Ref (hidden TSK)", outcome["reference"]) if tutor_kind == "tsk" else ("human tutor's own policy", None)
    systems = [ref] + [(n, median_params(runs[n], rules)) for n in names]  # Table II's median runs
    k = 41
    axis = np.linspace(0, 1, k)
    uu, vv = np.meshgrid(axis, axis, indexing="ij")
    if rules.num_inputs == 2:
        points = np.stack([uu.ravel(), vv.ravel()], -1)
        labels = rules.input_names
    else:  # Fig. 8 style: movement x force at a fixed middle distance
        points = np.stack([np.full(uu.size, 0.5), uu.ravel(), vv.ravel()], -1)
        labels = (rules.input_names[1], rules.input_names[2] + " (distance 0.5)")
    fig = plt.figure(figsize=(3.2 * len(systems), 6.4))
    xs = np.linspace(0, 1, 201)
    for i, (label, params) in enumerate(systems):
        ax = fig.add_subplot(2, len(systems), i + 1, projection="3d")
        z = np.asarray(tsk_output(params, rules, jnp.asarray(points)) if params is not None
                       else tutor.human_intent(jnp.asarray(points))).reshape(k, k)
        ax.plot_surface(uu, vv, z, cmap="viridis", linewidth=0)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel(labels[0], fontsize=7)
        ax.set_ylabel(labels[1], fontsize=7)
        ax.set_zlim(-1, 1)
        ax.set_zlabel("decision", fontsize=7)
        ax2 = fig.add_subplot(2, len(systems), len(systems) + i + 1)
        if params is None:  # the human's policy is no fuzzy system: no membership functions
            ax2.set_axis_off()
            continue
        for j in range(rules.num_inputs):
            x = np.zeros((xs.size, rules.num_inputs))
            x[:, j] = xs
            mu = np.asarray(memberships(params, jnp.asarray(x))[j])
            ax2.plot(xs, mu + 1.1 * j, lw=1)
        ax2.set_yticks([0.5 + 1.1 * j for j in range(rules.num_inputs)], [n[:10] for n in rules.input_names],
                       fontsize=7)
        ax2.set_xlabel("normalised input")
        if i == 0:
            ax2.set_ylabel("membership (one row per input)", fontsize=7)
    fig.suptitle(f"Fig. 7: RFDM-{rules.num_inputs} decision surfaces (top) and membership functions (bottom), "
                 f"tuned on the {tutor_label}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "fig7_surfaces.png", dpi=100)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = base_parser(__doc__, "results/fuzzy_tuning", quick=QUICK_TIME)
    parser.add_argument("--tutor", choices=tutor.TUTORS, default="tsk",
                        help="tsk: a hidden TSK surface; human: the simulated human tutor")
    parser.add_argument("--restarts", type=positive_int, default=1,
                        help="random initial guesses per optimiser (vmapped)")
    parser.add_argument("--rfdm", choices=("2", "3", "both"), default="both",
                        help="the 2-input RFDM (ICRA 2013), the 3-input one (chapter), or both")
    parser.add_argument("--align-delay", type=alignment_setting, default=None,
                        help="reaction-time alignment of the recording: auto (the tutor's reaction delay estimated "
                             "from the recording), none, or seconds (default: auto for --tutor human, none for tsk)")
    parser.add_argument("--align-smoothing", type=alignment_setting, default=None,
                        help="the tutor's slider lag (first order) modelled in the tuning objective: auto "
                             "(estimated from the recording with the delay), none, or a time constant in seconds "
                             "(default: auto for --tutor human, none for tsk)")
    parser.add_argument("--gd-step-rule", choices=("armijo", "fixed"), default="armijo",
                        help="plain GD's step (eq. 3): armijo (a backtracking line search picks alpha <= 1 at every "
                             "iteration, from 1/N at the first) or fixed (alpha = 1/N throughout, N the samples)")
    args = parse_args(parser, argv)
    default_alignment = "auto" if args.tutor == "human" else "none"
    align_delay = default_alignment if args.align_delay is None else args.align_delay
    align_smoothing = default_alignment if args.align_smoothing is None else args.align_smoothing
    progress = Progress("fuzzy_tuning")
    budget = dataclasses.replace(QUICK if args.quick else FULL, gd_step_rule=args.gd_step_rule)
    summaries, texts = {}, []
    for inputs in ((2, 3) if args.rfdm == "both" else (int(args.rfdm),)):
        outcome = tune_rfdm(inputs, args.tutor, args.seed, budget, args.restarts, progress, align_delay,
                            align_smoothing)
        outcome["closed_loop"] = compare_in_closed_loop(outcome, args.tutor, budget, args.seed, progress)
        out = args.out if inputs == 2 else args.out / "rfdm3"
        summary, text = write_outputs(out, outcome, args.tutor, args.restarts, progress, paper=inputs == 2)
        summaries[f"rfdm{inputs}"] = summary
        texts.append(text)
    print("\n\n".join(texts))
    return summaries


if __name__ == "__main__":
    sys.exit(cli(main))
