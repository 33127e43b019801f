"""A persistent-autonomy run: one long valve-turning mission over the panel's 4 valves, re-configured between
segments, with blocked valves (issue 12; Kormushev et al., "Robot Learning for Persistent Autonomy" §2-3;
the PANDORA tank mission, which turned 29 valves in over 3 hours facing currents, blocked valves, an
unknown panel position and occlusion).

The mission is a sequence of K segments. Before each, the panel is re-configured: a new set of blocked
valves, new valve frictions, a new panel pose relative to the vehicle (the start pose offset), a new
oscillation (amplitude, frequency, phase), current and camera drop-out rate -- all drawn by
:func:`vjax.mission.mission.sample_conditions` from the segment's key, except the locked valves:
exactly ``--blocked`` of the 4, a new random set each time. In each segment the strategic level turns
valves 0, 1, 2, 3 in order (``MissionConfig(valves=(0, 1, 2, 3))``), the tactical level retries an aborted attempt and reports a
valve blocked after ``max_retries``, and the operational level approaches, pushes, turns and retracts.

How the segments are joined (``--join``):

* ``home`` (default): after each re-configuration the vehicle starts again from its home pose (the
  nominal start of the learned skill) plus the new panel pose offset, at rest, arm folded, EKF
  re-initialised, valves at angle 0 -- the tank procedure, where the vehicle backs off and returns to
  its start before the next run. Nothing of the world is carried; the experiment carries the clock (the
  segments' mission times add up) and the counts. The segments are then independent given their keys,
  so all K run as ONE vmapped call (the same result as K calls in sequence).
* ``chain``: the vehicle's final pose (NED position and yaw, from the last recorded world state) is
  carried into the next segment's start pose, plus the change of the panel pose offset (the panel moved
  relative to where it was: the vehicle finds itself offset by the difference). Carried: x, y, z, yaw.
  NOT carried (mission.py starts every mission from ``Conditions.start_eta`` only): the velocities (at
  rest), the arm joints (folded), the EKF state, the DMP phase (a new skill from the carried pose), the
  valve angles (the re-configuration resets them). K calls in sequence of one compiled program (batch 1).

Reported (``summary.json``, ``attempts.csv``, ``valves.csv``, ``fig_timeline.png``): valves turned,
blocked valves reported (correctly: the valve was locked, or not), valves failed (the segment ended on
them: timeout, collision, ...), retries, the time per valve and in total, beside the tank's 29 valves in
about 3 hours. Per-valve and per-attempt events are reconstructed from the recorded trace (mode, valve
angle, and the jump of the tip-to-handle vector when the strategic level moves to the next valve), and
checked against the mission's own counts (``Outcome.valves_turned`` / ``valves_blocked``).

    python -m experiments.persistent_autonomy --quick
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import Parts, Progress, base_parser, cli, format_table, parse_args, positive_float, positive_int
from experiments.paper_numbers import TANK_HOURS, TANK_VALVES  # the PANDORA tank mission
from experiments.valve_mission import cause_counts, skill_and_rfdms
from vjax.io import save_figure, write_csv, write_json
from vjax.mission import mission as M
from vjax.mission import operational as op
from vjax.mission import plant
from vjax.sim import frames

QUICK_TIME = "3 segments x 4 valves (one compilation, about 3-4 CPU min at idle)"
VALVES = (0, 1, 2, 3)
SWITCH_M = 0.1  # [m] a jump of the tip-to-handle vector above this is a move to the next valve (handles >= 0.25 m apart)
TRACE_FIELDS = ("time", "mode", "valve_angle", "p_true", "valve_index")


def segment_inputs(seed: int, segments: int, config: M.MissionConfig, blocked: int):
    """``(keys (K, 2), conditions)``: each segment's key and its re-configured panel (``sample_conditions``),
    with exactly ``blocked`` of the 4 valves locked, chosen at random per segment."""
    keys = jax.random.split(jax.random.PRNGKey(seed), segments)
    conditions = jax.jit(jax.vmap(lambda k: M.sample_conditions(jax.random.split(k)[0], config)))(keys)
    draws = jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(seed), 7), (segments, len(VALVES)))
    ranks = jnp.argsort(jnp.argsort(draws, axis=1), axis=1)
    return keys, conditions._replace(locked=(ranks < blocked).astype(conditions.locked.dtype))


def final_eta(qpos_last) -> np.ndarray:
    """The vehicle's pose ``(6,)`` from a recorded world state: NED position, roll and pitch set to 0, yaw."""
    eta = np.asarray(frames.qpos_to_eta(jnp.asarray(qpos_last[:7])), float)
    return np.concatenate([eta[:3], [0.0, 0.0], eta[5:6]])


# ------------------------------------------------------------------------------------- reconstruction


def reconstruct(trace: dict, handles: np.ndarray, valves, turn_angle: float, locked) -> tuple[list, list, list]:
    """Per-valve and per-attempt events of one segment's trace (module docstring).

    ``trace``: ``time (T,)``, ``mode (T,)``, ``valve_angle (T,)``, ``p_true (T, 3)`` (tip minus the
    current valve's handle) and ``valve_index (T,)`` (the strategic level's position in ``valves``);
    ``handles (4, 3)`` NED; ``locked (4,)``. The valve windows are where ``valve_index`` changes; the
    jump of ``p_true`` there is checked against the handles' offset (a trace without ``valve_index``
    falls back to the jumps alone). Returns ``(valve_rows, attempt_rows, problems)``: a dict per valve
    the segment reached (valve, status turned / blocked / failed, blocked_correct, t_start, t_end,
    attempts) and per attempt (valve, attempt, t_start, t_contact, t_end, result turned / aborted /
    unfinished), and the inconsistencies found (a jump that matches no handle pair, a valve switch
    without a jump)."""
    t, mode, angle, p = (np.asarray(trace[k]) for k in ("time", "mode", "valve_angle", "p_true"))
    end = int(np.argmax(mode == op.DONE)) if (mode == op.DONE).any() else mode.size
    t, mode, angle, p = t[:end], mode[:end], angle[:end], p[:end]
    problems = []
    jumps = np.flatnonzero(np.linalg.norm(np.diff(p, axis=0), axis=1) > SWITCH_M) + 1  # first step of a new valve
    if "valve_index" in trace:
        index = np.asarray(trace["valve_index"])[:end]
        switches = np.flatnonzero(np.diff(index) != 0) + 1
        for step in sorted(set(switches.tolist()) ^ set(jumps.tolist())):
            what = "a valve switch without a jump" if step in switches else "a jump without a valve switch"
            problems.append(f"{what} of the tip-to-handle vector at t = {t[step]:.2f} s")
        jumps = switches
    for j, step in enumerate(jumps):
        if j + 1 < len(valves):
            expected = handles[valves[j]] - handles[valves[j + 1]]
            if np.linalg.norm((p[step] - p[step - 1]) - expected) > 0.05:
                problems.append(f"the jump at t = {t[step]:.2f} s does not match valve {valves[j]} -> {valves[j + 1]}")
        else:
            problems.append(f"a jump at t = {t[step]:.2f} s after the last valve")
    bounds = [0, *jumps.tolist(), end]
    valve_rows, attempt_rows = [], []
    for j in range(min(len(bounds) - 1, len(valves))):
        a, b = bounds[j], bounds[j + 1]
        m, ang = mode[a:b], angle[a:b]
        turn_steps = np.flatnonzero(m == op.TURN)
        vstart = ang[turn_steps[0]] if turn_steps.size else np.nan
        # attempts: an attempt ends when RETRACT gives way to APPROACH (retry / next valve) or the window ends
        ends = [a + int(i) + 1 for i in np.flatnonzero((m[:-1] == op.RETRACT) & (m[1:] != op.RETRACT))]
        finished_window = j < len(jumps) or (mode.size and end < np.asarray(trace["mode"]).size)
        starts = [a, *ends]
        if not ends or ends[-1] < b:
            ends = ends + [b]
        turned_valve = False
        for k, (s0, s1) in enumerate(zip(starts, ends)):
            mm, aa = mode[s0:s1], angle[s0:s1]
            contact = np.flatnonzero(mm == op.PUSH)
            retract = np.flatnonzero(mm == op.RETRACT)
            if retract.size:
                before = mm[retract[0] - 1] if retract[0] > 0 else op.APPROACH
                turned = (before == op.TURN) and (aa[retract[0] - 1] - vstart >= 0.95 * turn_angle)
                result = "turned" if turned else "aborted"
                turned_valve |= bool(turned)
            else:
                result = "unfinished"
            attempt_rows.append({"valve": int(valves[j]), "attempt": k + 1, "t_start": float(t[s0]),
                                 "t_contact": float(t[s0 + contact[0]]) if contact.size else None,
                                 "t_end": float(t[min(s1, end) - 1]), "result": result})
        if turned_valve:
            status = "turned"
        elif finished_window:
            status = "blocked"
        else:
            status = "failed"
        valve_rows.append({"valve": int(valves[j]), "status": status, "locked": bool(locked[valves[j]] > 0.5),
                           "blocked_correct": (bool(locked[valves[j]] > 0.5) if status == "blocked" else None),
                           "t_start": float(t[a]), "t_end": float(t[b - 1]),
                           "attempts": sum(1 for r in attempt_rows if r["valve"] == valves[j])})
    return valve_rows, attempt_rows, problems


# --------------------------------------------------------------------------------------------- figure


def plot_timeline(out, valve_rows: list, offsets: list, durations: list) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"turned": "tab:green", "blocked_correct": "tab:orange", "blocked_wrong": "tab:red", "failed": "k"}
    fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    ax = axes[0]
    for r in valve_rows:
        kind = r["status"] if r["status"] != "blocked" else ("blocked_correct" if r["blocked_correct"] else "blocked_wrong")
        t0 = (offsets[r["segment"]] + r["t_start"]) / 60
        t1 = (offsets[r["segment"]] + r["t_end"]) / 60
        ax.barh(r["valve"], t1 - t0, left=t0, color=colours[kind], edgecolor="w", height=0.7)
        label = (f"x{r['attempts']}" if r["attempts"] > 1 else "") + (f" {r['cause']}" if r.get("cause") else "")
        if label:
            ax.text((t0 + t1) / 2, r["valve"], label.strip(), ha="center", va="center", fontsize=7, color="w")
    for k, o in enumerate(offsets):
        ax.axvline(o / 60, color="0.6", lw=0.8, ls=":")
        ax.text(o / 60, 3.55, f"seg {k}", fontsize=7, color="0.4")
    for kind, c in colours.items():
        ax.barh(-10, 0, color=c, label=kind.replace("_", " ").replace("blocked correct", "blocked (reported, locked)")
                .replace("blocked wrong", "blocked (reported, was free)"))
    ax.set_ylim(-0.6, 3.8)
    ax.set_yticks(range(4), [f"valve {v}" for v in VALVES])
    ax.set_title("valves over the mission (bar: approach to back-off; xN: attempts; dotted: panel re-configured)",
                 fontsize=9)
    ax.legend(fontsize=7, loc="lower right", ncol=4)
    ax = axes[1]
    ends = sorted((offsets[r["segment"]] + r["t_end"], r["status"] == "turned") for r in valve_rows)
    times = np.array([0.0] + [e for e, _ in ends]) / 60
    counts = np.concatenate([[0], np.cumsum([ok for _, ok in ends])])
    ax.step(times, counts, where="post", label="vjax: cumulative valves turned")
    total = (offsets[-1] + durations[-1]) / 60
    rate = TANK_VALVES / (TANK_HOURS * 60)
    ax.plot([0, total], [0, rate * total], "--", color="tab:red",
            label=f"the tank's average rate ({TANK_VALVES} valves in ~{TANK_HOURS:g} h)")
    ax.set_xlabel("mission time [min] (segments end to end; re-configuration time not counted)")
    ax.set_ylabel("valves turned")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out / "fig_timeline.png", dpi=85)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------- main


def main(argv=None):
    parser = base_parser(__doc__, "results/persistent_autonomy", quick=QUICK_TIME, resumable=True)
    parser.add_argument("--segments", type=positive_int, default=None,
                        help="panel re-configurations, each a mission over the 4 valves (default 8, quick 3)")
    parser.add_argument("--trials", type=positive_int, default=1, help="independent long missions (all in one call)")
    parser.add_argument("--join", choices=("home", "chain"), default="home",
                        help="how segments are joined (module docstring): home = the vehicle returns to its start; "
                             "chain = its final pose is carried")
    parser.add_argument("--blocked", type=int, default=1, choices=range(5),
                        help="valves blocked in each segment (a new random set at every re-configuration)")
    parser.add_argument("--horizon-per-valve-s", type=positive_float, default=90.0, help="each segment's horizon per valve")
    args = parse_args(parser, argv)
    progress = Progress("persistent_autonomy")
    parts = Parts(args, __file__, progress)
    segments = args.segments or (3 if args.quick else 8)
    config = M.MissionConfig(valves=VALVES, horizon_s=args.horizon_per_valve_s * len(VALVES), record=True)
    model, rfdm2, rfdm3 = skill_and_rfdms()
    world = plant.make_world(config.timestep, config.substeps)
    handles = plant.valve_handles_ned(world)
    device = jax.devices()[0].device_kind
    n = segments * args.trials
    keys, cond = segment_inputs(args.seed, n, config, args.blocked)  # trial i's segment k is row i * segments + k
    progress(f"{args.trials} mission(s) x {segments} segments x 4 valves, join {args.join}, horizon "
             f"{config.horizon_s:g} s per segment ({config.num_steps} steps), {args.blocked} valve(s) blocked per segment; "
             f"device {device}")
    start = time.perf_counter()

    def record_of(out, compile_s, run_s, etas):
        rec = {f: np.asarray(getattr(out, f)).tolist() for f in M.OUTCOME_FIELDS}
        rec["trace"] = {f: np.round(np.asarray(out.trace[f]).astype(float), 5).tolist() for f in TRACE_FIELDS}
        rec.update(compile_s=compile_s, run_s=run_s, start_eta=np.asarray(etas).tolist())
        return rec

    def compute_home():
        t0 = time.perf_counter()
        lowered, _ = M.lower_missions(keys, config, model, rfdm2, rfdm3, cond)
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t0
        progress(f"compiled in {compile_s:.1f} s; running {n} segments in one call")
        t1 = time.perf_counter()
        out = jax.block_until_ready(M.call_compiled(compiled, keys, config, model, rfdm2, rfdm3, cond))
        return record_of(out, compile_s, time.perf_counter() - t1, cond.start_eta)

    def compute_chain():
        t0 = time.perf_counter()
        one = jax.tree.map(lambda a: a[:1], cond)
        lowered, _ = M.lower_missions(keys[:1], config, model, rfdm2, rfdm3, one)
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t0
        progress(f"compiled in {compile_s:.1f} s; running {n} segments in sequence")
        outs, etas = [], []
        t1 = time.perf_counter()
        for i in range(n):
            c = jax.tree.map(lambda a: a[i:i + 1], cond)
            if i % segments:  # carried: the last pose, moved by the change of the panel's pose offset
                eta = final_eta(np.asarray(outs[-1].trace["qpos"])[0, -1]) + np.asarray(cond.start_eta[i] - cond.start_eta[i - 1])
                c = c._replace(start_eta=jnp.asarray(eta[None], c.start_eta.dtype))
            etas.append(np.asarray(c.start_eta[0]))
            outs.append(jax.block_until_ready(M.call_compiled(compiled, keys[i:i + 1], config, model, rfdm2, rfdm3, c)))
            progress(f"segment {i}: {int(outs[-1].valves_turned[0])} turned, {int(outs[-1].valves_blocked[0])} "
                     f"blocked reported, {M.CAUSES[int(outs[-1].cause[0])]}")
        out = jax.tree.map(lambda *a: np.concatenate(a), *outs)
        return record_of(out, compile_s, time.perf_counter() - t1, etas)

    rec = parts.get(f"segments_{args.join}", compute_home if args.join == "home" else compute_chain,
                    segments=segments, config=repr(config), device=device)
    wall = time.perf_counter() - start
    progress(f"segments: causes {cause_counts(rec['cause'])} (compile {rec['compile_s']:.1f} s, run {rec['run_s']:.1f} s)")

    # ---- reconstruct valves and attempts, per long mission
    locked = np.asarray(cond.locked)
    valve_rows, attempt_rows, problems = [], [], []
    missions_summary = []
    for trial in range(args.trials):
        offsets, durations = [], []
        clock = 0.0
        rows_t = []
        for k in range(segments):
            i = trial * segments + k
            trace = {f: np.asarray(rec["trace"][f][i]) for f in TRACE_FIELDS if f in rec["trace"]}  # older parts: no valve_index
            v, a, p = reconstruct(trace, handles, VALVES, config.turn_angle_rad, locked[i])
            for r in v + a:
                r.update(trial=trial, segment=k)
            problems += [f"mission {trial} segment {k}: {x}" for x in p]
            turned, blocked = sum(r["status"] == "turned" for r in v), sum(r["status"] == "blocked" for r in v)
            if (turned, blocked) != (rec["valves_turned"][i], rec["valves_blocked"][i]):
                problems.append(f"mission {trial} segment {k}: reconstructed {turned} turned / {blocked} blocked, "
                                f"the mission counted {rec['valves_turned'][i]} / {rec['valves_blocked'][i]}")
            for r in v:
                if r["status"] == "failed":
                    r["cause"] = M.CAUSES[int(rec["cause"][i])]
            # the valves a segment did not reach (it ended before them) are 'not reached'
            for valve in VALVES[len(v):]:
                v.append({"valve": valve, "status": "not_reached", "locked": bool(locked[i, valve] > 0.5),
                          "blocked_correct": None, "t_start": None, "t_end": None, "attempts": 0,
                          "trial": trial, "segment": k})
            offsets.append(clock)
            durations.append(float(rec["time_s"][i]))
            clock += float(rec["time_s"][i])
            rows_t += v
            valve_rows += v
            attempt_rows += a
        reached = [r for r in rows_t if r["status"] != "not_reached"]
        turned = [r for r in reached if r["status"] == "turned"]
        blocked = [r for r in reached if r["status"] == "blocked"]
        missions_summary.append({
            "mission": trial, "segments": segments, "valve_tasks": 4 * segments, "valves_turned": len(turned),
            "blocked_reported": len(blocked), "blocked_reported_correctly": sum(bool(r["blocked_correct"]) for r in blocked),
            "blocked_reported_but_free": sum(not r["blocked_correct"] for r in blocked),
            "locked_valves": int(locked[trial * segments:(trial + 1) * segments].sum()),
            "locked_valves_turned": sum(r["locked"] for r in turned),
            "valves_failed": sum(r["status"] == "failed" for r in reached),
            "valves_not_reached": sum(r["status"] == "not_reached" for r in rows_t),
            "retries": sum(max(r["attempts"] - 1, 0) for r in reached),
            "retries_counted_by_mission": int(sum(rec["retries"][trial * segments:(trial + 1) * segments])),
            "attempts": sum(1 for r in attempt_rows if r["trial"] == trial),
            "total_time_s": clock, "time_per_valve_turned_s": clock / len(turned) if turned else None,
            "median_turn_time_s": float(np.median([r["t_end"] - r["t_start"] for r in turned])) if turned else None,
            "segment_causes": [M.CAUSES[int(c)] for c in rec["cause"][trial * segments:(trial + 1) * segments]]})
        if trial == 0:
            plot_timeline(args.out, [r for r in rows_t if r["status"] != "not_reached"], offsets, durations)
    m0 = missions_summary[0]
    tank_per_valve = TANK_HOURS * 3600 / TANK_VALVES
    rows = [["PANDORA tank mission", f"{TANK_VALVES}", "-", "-", f"~{TANK_HOURS:g} h", f"~{tank_per_valve:.0f} s"],
            [f"vjax, {segments} re-configurations x 4 valves ({args.join})", m0["valves_turned"],
             f"{m0['blocked_reported']} ({m0['blocked_reported_correctly']} locked)", m0["retries"],
             f"{m0['total_time_s'] / 60:.1f} min",
             f"{m0['time_per_valve_turned_s']:.0f} s" if m0["time_per_valve_turned_s"] else "-"]]
    print("\nPersistent autonomy (mission 0):\n" + format_table(
        ["", "valves turned", "blocked reported", "retries", "total time", "time / valve turned"], rows) + "\n")
    notes = [
        "Join '" + args.join + "': " + ("the vehicle starts every segment from its home pose (nominal start + the "
                                        "new panel pose offset), at rest, arm folded, EKF re-initialised, valves at 0; "
                                        "nothing of the world state is carried, only the clock and the counts; the "
                                        "segments ran as one vmapped call." if args.join == "home" else
                                        "the vehicle's final position and yaw are carried into the next segment (plus "
                                        "the change of the panel pose offset); velocities, arm joints, EKF, DMP phase "
                                        "and valve angles are not (mission.py starts from Conditions.start_eta only)."),
        "Times are simulated mission time: the re-configuration of the panel, the transit between runs and any "
        "operator time are not counted, whereas the tank's ~3 h include them; the tank mission's own number of "
        "attempts, re-configurations and blocked valves are not public, so only the totals compare.",
        "Valves and attempts are reconstructed from the trace (modes, valve angle, the jump of the tip-to-handle "
        "vector at a move to the next valve); mission.py's trace has no valve index or status field (a "
        "requested addition), and the reconstruction is checked against Outcome.valves_turned / valves_blocked.",
        "The RFDMs are layer 3's tuned ones installed in the package (as valve_mission's main condition; "
        "experiments/mission_tuning.py --install).",
        "retries = attempts beyond the first on each valve reached (from the trace). Outcome.retries counts fewer: "
        "mission.py never resets its retry counter at a new valve (retries_valve_reset is computed, then dropped), "
        "so max_retries bounds the whole mission; once spent, an abort with no blocked evidence (the valve moved by "
        "more than blocked_fraction) retries without being counted, one with evidence gives up at once.",
    ]
    switch_lost = [r for r in valve_rows if r["status"] == "failed" and r["valve"] != VALVES[0]
                   and r.get("cause") == "lost_valve"]
    if switch_lost:
        notes.append(
            f"{len(switch_lost)} of {sum(r['status'] == 'failed' for r in valve_rows)} failed valves were lost (no "
            "camera sample for lost_s) on a valve reached by a move to the next one. Diagnosed in a run that recorded "
            "p_hat: when the strategic level moves on, mission.py shifts the DMP into the new valve's frame but not "
            "the EKF (mean, covariance, raw camera state), so the estimate stays relative to the previous handle; "
            "the camera's samples of the new handle differ from it by the handle spacing (0.25-0.35 m), far outside "
            "the chi^2 gate (sigma 0.005 m); in the diagnosis run p_hat left the truth by 0.5-4 m within 2-6 s of a "
            "switch, the estimated valve frame (tip - p_hat) steered the vehicle off, the handle left the camera's "
            "view and the segment ended lost_valve (once the filter re-converged and the valve was turned). The fix belongs in "
            "mission.py (shift mean[:3] and raw_p by the handle change at a valve switch, as the DMP is shifted); "
            "until then the valves after the first are mostly not reached and these totals understate the stack.")
    if problems:
        notes.append("Reconstruction problems: " + "; ".join(problems[:10]))
    summary = {"missions": missions_summary, "segments": segments, "join": args.join, "seed": args.seed,
               "blocked_per_segment": args.blocked, "horizon_s_per_segment": config.horizon_s, "device": device,
               "compile_s": rec["compile_s"], "run_s": rec["run_s"], "wall_s": wall,
               "segment_causes": cause_counts(rec["cause"]), "reconstruction_problems": problems,
               "tank": {"valves_turned": TANK_VALVES, "hours": TANK_HOURS, "time_per_valve_s": tank_per_valve,
                        "source": "PANDORA tank mission (16 x 8 x 5 m tank; currents, blocked valves, unknown panel "
                                  "position, occlusion)"},
               "paper_table": rows, "notes": notes}
    write_json(args.out / "summary.json", summary)
    write_csv(args.out / "attempts.csv", ["mission", "segment", "valve", "attempt", "t_start", "t_contact", "t_end", "result"],
              [[r["trial"], r["segment"], r["valve"], r["attempt"], round(r["t_start"], 2),
                None if r["t_contact"] is None else round(r["t_contact"], 2), round(r["t_end"], 2), r["result"]]
               for r in attempt_rows])
    write_csv(args.out / "valves.csv", ["mission", "segment", "valve", "status", "cause", "locked", "blocked_correct",
                                        "attempts", "t_start", "t_end"],
              [[r["trial"], r["segment"], r["valve"], r["status"], r.get("cause", ""), int(r["locked"]), r["blocked_correct"],
                r["attempts"], r["t_start"], r["t_end"]] for r in valve_rows])
    progress(f"wrote {args.out / 'summary.json'} (wall {wall:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(cli(main))
