"""Layer 3: apprenticeship tuning of the mission's RFDMs in the mission world (Ahmadzadeh et al. 2013
§VI; :mod:`vjax.apprenticeship`'s objective, eq. 4).

A tutor supervises the robot in the MJX mission world while the panel oscillates: the missions run with
the tutor's command as the decision (``MissionConfig(tutor=True, record=True)``:
:func:`vjax.tutor.human_policy_2` during the approach, :func:`vjax.tutor.human_policy_3` near the valve
and in contact, on the robot's own perceived inputs), the perceived inputs are recorded, and the RFDM-2 /
RFDM-3 parameters are fitted to the tutor's commands on them by Adam (optax) on eq. 4 from the untuned
systems.

Which samples (:func:`mission_samples`): a control step of a trace is a sample of the RFDM that decided
it, i.e. RFDM-2 where ``active & ~near`` and RFDM-3 where ``active & near`` (``active``: the mission is
not over and the mode is not RETRACT, where the decision is the fixed -1 of the back-off, not the
tutor's). The masks enter the objective as weights (``J = 1/2 sum_i w_i (f(u_i) - y_i)^2 / sum_i w_i``,
eq. 4 scaled by the constant ``1 / sum w``, which does not move its minimiser), never as a boolean
index, so that the whole fit has static shapes and runs under ``jit``; masked-out inputs (which may be
non-finite after a diverged trial) are replaced before the RFDM sees them, so they cannot put a NaN
into the objective or its gradient.

Targets (:func:`tutor_targets`): the tutor's policy evaluated on the recorded inputs. In a supervised
mission these are exactly the commands that drove the robot (the recorded ``decision`` outside RETRACT);
on the trace of an unsupervised mission they are the tutor's labels of the states the robot itself
visited (the DAgger form of apprenticeship). The RFDM-3 tutor's force threshold is the mission's
(``force_threshold``, default ``MissionConfig.tutor_gamma_threshold``, derived there from the force level
of a free turn and of a blocked valve, :func:`vjax.tutor.expert_force_threshold`): with the offline
sessions' 0.45 (:data:`vjax.tutor.FORCE_THRESHOLD`) the tutor aborted free turns, which read gamma
0.46-0.75 in the mission, and the RFDMs tuned on it inherited that.

What is not reproduced here: the human's reaction delay and motor noise (:class:`vjax.tutor.HumanTutor`);
this tutor reacts at once and without noise, so no reaction alignment (:mod:`vjax.apprenticeship`) is needed.

The tuned systems are stored as JSON (:func:`save_tuned_rfdms`) and read back, validated, by
:func:`load_tuned_rfdms`. The pair the missions decide with by default (``experiments/valve_mission.py``,
``persistent_autonomy.py``, ``benchmarks/mission.py``, notebook 05) is :data:`TUNED_FILE`, written into the package
by ``python -m experiments.mission_tuning --install`` and read by :func:`installed_rfdms`: the parameters come
from the tuning the experiment ran, not typed in.
"""

from __future__ import annotations

import functools
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vjax import validation
from vjax.fuzzy.rfdm import RFDM2_RULES, RFDM3_RULES, rfdm2_untuned, rfdm3_untuned
from vjax.fuzzy.tsk import RuleBase, TSKParams, _tsk_output, from_vector, make_params, to_vector, validate_params
from vjax.io import read_json, write_json
from vjax.mission.mission import MissionConfig
from vjax.tutor import human_policy_2, human_policy_3

FILE_FORMAT = "vjax.mission.layer3.rfdm_tuned"
FILE_VERSION = 1
MISSION_THRESHOLD = MissionConfig.tutor_gamma_threshold
"""The mission tutor's force threshold (:attr:`vjax.mission.mission.MissionConfig.tutor_gamma_threshold`'s default,
derived from the mission's physics there): the default of every ``force_threshold`` below. Pass the config's own
value for missions run with another one."""
TUNED_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "rfdm_tuned.json")
"""The installed layer-3 RFDMs (``experiments/mission_tuning.py --install``; package data)."""
SAFE_INPUT = 0.5  # replaces masked-out inputs (any finite value in [0, 1] would do: their weight is 0)


class FitInfo(NamedTuple):
    """How an Adam fit went (arrays; ``jit``-safe)."""

    objective: jax.Array        # (iterations,) the weighted mean objective at each iteration's start
    final_objective: jax.Array  # () at the returned parameters
    grad_norm: jax.Array        # () |dJ/dtheta| at the returned parameters
    samples: jax.Array          # () sum of the weights (the number of samples for 0/1 masks)


def tutor_targets(inputs2, inputs3, force_threshold: float = MISSION_THRESHOLD):
    """The tutor's commands for RFDM-2 inputs ``(..., 2)`` and RFDM-3 inputs ``(..., 3)`` (both in [0, 1]):
    ``(y2 (...), y3 (...))`` in [-1, 1] (:func:`vjax.tutor.human_policy_2` / ``_3``, the latter with the
    mission's ``force_threshold``, ``MissionConfig.tutor_gamma_threshold``)."""
    inputs2, inputs3 = jnp.asarray(inputs2), jnp.asarray(inputs3)
    return (human_policy_2(inputs2[..., 0], inputs2[..., 1]),
            human_policy_3(inputs3[..., 0], inputs3[..., 1], inputs3[..., 2], force_threshold))


def weighted_objective(params: TSKParams, rules: RuleBase, inputs, targets, weights):
    """Eq. 4 with per-sample weights, as a mean: ``1/2 sum_i w_i (f(u_i) - y_i)^2 / max(sum_i w_i, 1e-12)``.

    ``inputs (N, n)``, ``targets (N,)``, ``weights (N,)`` >= 0; entries with weight 0 must still be finite
    (see :func:`mission_samples`)."""
    residual = _tsk_output(params, rules, inputs) - targets
    return 0.5 * jnp.sum(weights * jnp.square(residual)) / jnp.maximum(jnp.sum(weights), 1e-12)


def weighted_rmse(params: TSKParams, rules: RuleBase, inputs, targets, weights):
    """``sqrt(sum w (f - y)^2 / sum w)``: the RMSE on the weighted samples (NaN for no samples)."""
    residual = _tsk_output(params, rules, inputs) - targets
    total = jnp.sum(weights)
    return jnp.where(total > 0, jnp.sqrt(jnp.sum(weights * jnp.square(residual)) / jnp.maximum(total, 1e-12)),
                     jnp.nan)


def _fit(rules, inputs, targets, weights, start, iterations, learning_rate, final_fraction):
    schedule = optax.cosine_decay_schedule(learning_rate, iterations, alpha=final_fraction)
    opt = optax.adam(schedule)
    theta = to_vector(start).astype(inputs.dtype)

    def objective(t):
        return weighted_objective(from_vector(t, rules), rules, inputs, targets, weights)

    def body(carry, _):
        theta, state = carry
        value, grad = jax.value_and_grad(objective)(theta)
        updates, state = opt.update(grad, state, theta)
        return (optax.apply_updates(theta, updates), state), value

    (theta, _), values = jax.lax.scan(body, (theta, opt.init(theta)), None, length=iterations)
    final, grad = jax.value_and_grad(objective)(theta)
    return from_vector(theta, rules), FitInfo(objective=values, final_objective=final,
                                              grad_norm=jnp.linalg.norm(grad), samples=jnp.sum(weights))


@functools.partial(jax.jit, static_argnums=(0, 5))
def _fit_jit(rules, inputs, targets, weights, start, iterations, learning_rate, final_fraction):
    return _fit(rules, inputs, targets, weights, start, iterations, learning_rate, final_fraction)


def fit_rfdm(rules: RuleBase, inputs, targets, start: TSKParams, iterations: int = 3000,
             learning_rate: float = 0.02, weights=None, final_fraction: float = 0.01):
    """Eq. 4 (weighted mean form, :func:`weighted_objective`) minimised by Adam from ``start``.

    Args:
      rules: the static rule base; ``start``: TSKParams of it (the untuned system, say).
      inputs: ``(N, n)`` in [0, 1]; ``targets``: ``(N,)`` the tutor's commands; ``weights``: ``(N,)`` >= 0
        (default all 1).
      iterations: Adam steps; ``learning_rate``: the initial step, decayed by a cosine schedule to
        ``final_fraction`` of it (a constant rate leaves Adam oscillating about the minimum at the size of
        its step; the decay lets it settle).
    Returns:
      ``(params, FitInfo)``. Jitted (one compilation per rule base, iteration count and sample count).
    Raises ValueError for inconsistent shapes, NaN/inf inputs, targets or weights (where concrete) or
    negative weights.
    """
    validation.check_instance("rules", rules, RuleBase)
    validate_params(start, rules, "start")
    n = validation.check_array("inputs", inputs, (None, rules.num_inputs))[0]
    validation.check_array("targets", targets, (n,))
    weights = jnp.ones(n, jnp.asarray(inputs).dtype) if weights is None else weights
    validation.check_array("weights", weights, (n,))
    validation.check_range("weights", weights, 0.0, None)
    iterations = validation.check_int("iterations", iterations, 1)
    validation.check_real("learning_rate", learning_rate, 0.0, None, lo_open=True)
    validation.check_real("final_fraction", final_fraction, 0.0, 1.0)
    x = jnp.asarray(inputs, jnp.float32)
    return _fit_jit(rules, x, jnp.asarray(targets, x.dtype), jnp.asarray(weights, x.dtype),
                    jax.tree.map(lambda a: jnp.asarray(a, x.dtype), start), iterations,
                    jnp.asarray(learning_rate, x.dtype), jnp.asarray(final_fraction, x.dtype))


TRACE_KEYS = ("inputs2", "inputs3", "near", "active")


def check_traces(traces) -> tuple[int, ...]:
    """Raise ``ValueError`` unless ``traces`` holds ``inputs2 (..., 2)``, ``inputs3 (..., 3)``, ``near (...)``
    and ``active (...)`` of one common leading shape (e.g. ``(N trials, T steps)``); returns that shape."""
    if not hasattr(traces, "keys"):
        raise ValueError(f"traces: expected the dict Outcome.trace of missions run with MissionConfig(record=True), "
                         f"got {type(traces).__name__}")
    missing = [k for k in TRACE_KEYS if k not in traces]
    if missing:
        raise ValueError(f"traces: missing {missing} (run the missions with MissionConfig(record=True))")
    lead = validation.shape_of("traces['near']", traces["near"])
    validation.check_shape("traces['active']", traces["active"], lead)
    validation.check_shape("traces['inputs2']", traces["inputs2"], (*lead, 2))
    validation.check_shape("traces['inputs3']", traces["inputs3"], (*lead, 3))
    return lead


def mission_samples(traces, force_threshold: float = MISSION_THRESHOLD):
    """The fitting samples of recorded missions (module docstring), flattened over trials and steps:
    ``dict(x2 (M, 2), w2 (M,), y2 (M,), x3 (M, 3), w3 (M,), y3 (M,))`` with ``M`` = trials x steps, the
    weights 1 for a sample of that RFDM and 0 otherwise, masked-out inputs replaced by ``SAFE_INPUT``,
    the targets the tutor's commands (:func:`tutor_targets` with ``force_threshold``, the supervised
    missions' ``MissionConfig.tutor_gamma_threshold``). Static shapes: usable under ``jit``."""
    check_traces(traces)
    active = jnp.asarray(traces["active"]).reshape(-1).astype(bool)
    near = jnp.asarray(traces["near"]).reshape(-1).astype(bool)
    x2 = jnp.asarray(traces["inputs2"], jnp.float32).reshape(-1, 2)
    x3 = jnp.asarray(traces["inputs3"], jnp.float32).reshape(-1, 3)
    m2 = active & ~near & jnp.all(jnp.isfinite(x2), axis=1)
    m3 = active & near & jnp.all(jnp.isfinite(x3), axis=1)
    x2 = jnp.where(m2[:, None], x2, SAFE_INPUT)
    x3 = jnp.where(m3[:, None], x3, SAFE_INPUT)
    y2, y3 = tutor_targets(x2, x3, force_threshold)
    return dict(x2=x2, w2=m2.astype(jnp.float32), y2=y2, x3=x3, w3=m3.astype(jnp.float32), y3=y3)


def decision_rmse(rfdm2: TSKParams, rfdm3: TSKParams, traces,
                  force_threshold: float = MISSION_THRESHOLD) -> tuple[float, float]:
    """``(rmse2, rmse3)``: each RFDM's output against the tutor's commands (``force_threshold`` as in
    :func:`mission_samples`) on the samples of recorded missions that it decides; NaN where there are none."""
    validate_params(rfdm2, RFDM2_RULES, "rfdm2")
    validate_params(rfdm3, RFDM3_RULES, "rfdm3")
    s = mission_samples(traces, force_threshold)
    return (float(weighted_rmse(rfdm2, RFDM2_RULES, s["x2"], s["y2"], s["w2"])),
            float(weighted_rmse(rfdm3, RFDM3_RULES, s["x3"], s["y3"], s["w3"])))


def tune_in_mission(traces, iterations: int = 3000, learning_rate: float = 0.02, min_samples: int = 10,
                    force_threshold: float = MISSION_THRESHOLD):
    """RFDM-2 and RFDM-3 tuned on the inputs recorded in supervised missions, from the untuned systems.

    ``traces``: the ``Outcome.trace`` of :func:`vjax.mission.mission.missions` run with
    ``MissionConfig(tutor=True, record=True)`` (its ``inputs2 (N, T, 2)``, ``inputs3 (N, T, 3)``, ``near
    (N, T)``, ``active (N, T)``). Returns ``(rfdm2, rfdm3, info)``, ``info`` a dict of plain numbers:
    ``samples2/3``, ``objective2/3`` (final weighted mean of eq. 4), ``start_objective2/3``, ``grad_norm2/3``,
    ``rmse2/3`` and ``untuned_rmse2/3`` (on the fitting samples), ``history2/3`` (the objective every
    ``iterations // 50`` steps). ``force_threshold``: the tutor's (the supervised missions'
    ``MissionConfig.tutor_gamma_threshold``; the targets are its commands). Raises ValueError for malformed
    traces, a non-finite ``force_threshold`` or fewer than ``min_samples`` samples for either RFDM (nothing
    to fit)."""
    check_traces(traces)
    validation.check_int("min_samples", min_samples, 1)
    validation.check_real("force_threshold", force_threshold)
    s = mission_samples(traces, force_threshold)
    info = {}
    tuned = []
    for tag, rules, start in (("2", RFDM2_RULES, rfdm2_untuned()), ("3", RFDM3_RULES, rfdm3_untuned())):
        x, y, w = s["x" + tag], s["y" + tag], s["w" + tag]
        count = int(np.asarray(w).sum())
        if count < min_samples:
            raise ValueError(f"traces: {count} RFDM-{tag} samples (active {'and' if tag == '3' else 'and not'} near), "
                             f"expected at least {min_samples}; the missions recorded too little to fit")
        params, fit = fit_rfdm(rules, x, y, start, iterations, learning_rate, weights=w)
        history = np.asarray(fit.objective)
        info.update({f"samples{tag}": count, f"objective{tag}": float(fit.final_objective),
                     f"start_objective{tag}": float(history[0]), f"grad_norm{tag}": float(fit.grad_norm),
                     f"rmse{tag}": float(weighted_rmse(params, rules, x, y, w)),
                     f"untuned_rmse{tag}": float(weighted_rmse(start, rules, x, y, w)),
                     f"history{tag}": history[:: max(1, iterations // 50)].tolist()})
        tuned.append(params)
    return tuned[0], tuned[1], info


# ------------------------------------------------------------------------------------------- the file


def _params_record(params: TSKParams, rules: RuleBase) -> dict:
    return {"num_sets": list(rules.num_sets), "num_rules": rules.num_rules, "table": list(rules.table),
            "centres": [np.asarray(c, float).tolist() for c in params.centres],
            "widths": [np.asarray(s, float).tolist() for s in params.widths],
            "outputs": np.asarray(params.outputs, float).tolist()}


def save_tuned_rfdms(path, rfdm2: TSKParams, rfdm3: TSKParams, info: dict | None = None) -> None:
    """Write the tuned RFDM-2 / RFDM-3 as JSON (atomically; :func:`load_tuned_rfdms` reads it back).

    ``info``: optional JSON-serialisable metadata (how they were tuned), stored under ``"info"``."""
    validate_params(rfdm2, RFDM2_RULES, "rfdm2")
    validate_params(rfdm3, RFDM3_RULES, "rfdm3")
    write_json(path, {"format": FILE_FORMAT, "version": FILE_VERSION,
                      "rfdm2": _params_record(rfdm2, RFDM2_RULES), "rfdm3": _params_record(rfdm3, RFDM3_RULES),
                      "info": info or {}})


def _numbers(where: str, value, length: int) -> np.ndarray:
    if not isinstance(value, list) or len(value) != length or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        shown = len(value) if isinstance(value, list) else type(value).__name__
        raise ValueError(f"{where}: expected a list of {length} numbers, got {shown}")
    array = np.asarray(value, float)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{where}: expected finite numbers, got {value}")
    return array


def _read_params(where: str, record, rules: RuleBase) -> TSKParams:
    if not isinstance(record, dict):
        raise ValueError(f"{where}: expected an object, got {type(record).__name__}")
    for key in ("centres", "widths", "outputs"):
        if key not in record:
            raise ValueError(f"{where}: missing '{key}'")
    if record.get("num_rules", rules.num_rules) != rules.num_rules or list(
            record.get("num_sets", rules.num_sets)) != list(rules.num_sets):
        raise ValueError(f"{where}: {record.get('num_rules')} rules over sets {record.get('num_sets')}, expected "
                         f"{rules.num_rules} rules over sets {list(rules.num_sets)} (vjax.fuzzy.rfdm)")
    if "table" in record and list(record["table"]) != list(rules.table):
        raise ValueError(f"{where}: its rule table is not vjax.fuzzy.rfdm's (tuned for another rule base)")
    parts = {}
    for key in ("centres", "widths"):
        value = record[key]
        if not isinstance(value, list) or len(value) != rules.num_inputs:
            shown = len(value) if isinstance(value, list) else type(value).__name__
            raise ValueError(f"{where}.{key}: expected {rules.num_inputs} lists (one per input), got {shown}")
        parts[key] = [_numbers(f"{where}.{key}[{i}]", v, n) for i, (v, n) in enumerate(zip(value, rules.num_sets))]
    for i, w in enumerate(parts["widths"]):
        if np.any(w <= 0):
            raise ValueError(f"{where}.widths[{i}]: expected widths > 0, got {w.tolist()}")
    outputs = _numbers(f"{where}.outputs", record["outputs"], rules.num_outputs)
    return make_params(parts["centres"], parts["widths"], outputs, rules, dtype=jnp.float32)


def load_tuned_rfdms(path) -> tuple[TSKParams, TSKParams]:
    """``(rfdm2, rfdm3)`` read from a file of :func:`save_tuned_rfdms`, validated against the rule bases of
    :mod:`vjax.fuzzy.rfdm` (float32).

    Raises ``ValueError`` naming the file and the entry for a file that is not this format's JSON, has
    the wrong number of rules, sets per input or output constants, another rule table, a non-finite
    number or a width <= 0; ``FileNotFoundError`` for a missing file."""
    data = read_json(path)
    name = os.fspath(path)
    if not isinstance(data, dict) or data.get("format") != FILE_FORMAT:
        raise ValueError(f"{name}: not a tuned-RFDM file (expected a JSON object with format {FILE_FORMAT!r})")
    if data.get("version") != FILE_VERSION:
        raise ValueError(f"{name}: version {data.get('version')!r}, expected {FILE_VERSION}")
    return (_read_params(f"{name}: rfdm2", data.get("rfdm2"), RFDM2_RULES),
            _read_params(f"{name}: rfdm3", data.get("rfdm3"), RFDM3_RULES))


def installed_rfdms(path=TUNED_FILE) -> tuple[TSKParams, TSKParams]:
    """``(rfdm2, rfdm3)`` tuned by layer 3 and installed at ``path`` (default :data:`TUNED_FILE`):
    :func:`load_tuned_rfdms`, with a ``ValueError`` that says how to make the file when it is missing."""
    try:
        return load_tuned_rfdms(path)
    except FileNotFoundError:
        raise ValueError(f"path: no tuned RFDMs at {os.fspath(path)!r}; tune and install them with "
                         "`python -m experiments.mission_tuning --install`") from None


def installed_info(path=TUNED_FILE) -> dict:
    """The ``info`` record of the installed tuned RFDMs (how they were tuned: seed, trials, iterations, RMSEs)."""
    installed_rfdms(path)  # validated (and a clear error when missing)
    info = read_json(path).get("info", {})
    return info if isinstance(info, dict) else {}
