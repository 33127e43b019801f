"""The Reactive Fuzzy Decision Maker (RFDM): the papers' two TSK rule bases and their starting points.

RFDM-2: Ahmadzadeh, Kormushev & Caldwell (ICRA 2013) §V, Table I. Inputs, both normalised to [0, 1]:
u1 = estimated relative movement between valve and end-effector (Small / Medium / Big) and
u2 = time delay since the last sensor update (Low / Medium / High). Outputs Forward / Stop / Backward
with initial constants +1, 0, -1. Table I, as a grid (rows: relative movement, columns: delay)::

                   delay Low   delay Medium   delay High
    movement Small  Forward     Forward        Stop
    movement Medium Stop        Stop           Backward
    movement Big    Backward    Backward       Backward

RFDM-3: Kormushev et al., "Robot Learning for Persistent Autonomy" §3.7 (eq. 3-5, Fig. 7-8). Inputs in
[0, 1]: u1 = gripper-valve distance (Near / Medium / Far, normalised by a maximum distance),
u2 = relative movement in the x-y plane (Zero / Small / Medium / Big), u3 = force/torque level
gamma = (|F| + beta |T|) / F_max, beta = 10, F_max = 30 N, clipped to [0, 1] (eq. 3) (Low / Medium /
High). 3 x 4 x 3 = 36 rules, 7 output constants in [-1, 1]. The chapter does not list its rules; the
table below is designed here from the behaviour it describes: far from the valve keep approaching
despite disturbances; near the valve react to smaller oscillations and wait or retract; a rising
force retracts. Output constants: FF = fast forward (+1), F = forward (+2/3), SF = slow forward
(+1/3), S = stop (0), SB = slow backward (-1/3), B = backward (-2/3), FB = fast backward (-1)::

    force Low        move Zero  move Small  move Medium  move Big
      distance Far      FF         FF          F            SF
      distance Medium   FF         F           S            SB
      distance Near     SF         S           B            FB
    force Medium
      distance Far      S          S           SB           B
      distance Medium   SB         SB          B            FB
      distance Near     SB         B           FB           FB
    force High          FB everywhere (12 rules)

(In the grid the input order is distance, movement, force and the distance sets are ordered Near,
Medium, Far, so the table is stored row-major over (distance, movement, force).)

Untuned starting points: sets equally spaced over [0, 1] (centres 0, 1/2, 1 for three sets, 0, 1/3,
2/3, 1 for four) with widths chosen so neighbouring memberships cross at 0.5:
sigma = (spacing / 2) / sqrt(ln 2). This is the "normal, consistent and complete" design of Wang
(1999) that both papers start from.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from vjax.fuzzy.tsk import RuleBase, TSKParams, make_params
from vjax.numerics import safe_norm
from vjax.validation import check_array, check_instance, check_real, shape_of

FORWARD, STOP, BACKWARD = 0, 1, 2

RFDM2_RULES = RuleBase(
    num_sets=(3, 3),
    table=(
        FORWARD, FORWARD, STOP,          # movement Small: delay Low, Medium, High
        STOP, STOP, BACKWARD,            # movement Medium
        BACKWARD, BACKWARD, BACKWARD,    # movement Big
    ),
    num_outputs=3,
    input_names=("relative_movement", "sensor_delay"),
    set_names=(("Small", "Medium", "Big"), ("Low", "Medium", "High")),
    output_names=("Forward", "Stop", "Backward"),
)

_FF, _F, _SF, _S, _SB, _B, _FB = range(7)
RFDM3_OUTPUT_CONSTANTS = (1.0, 2.0 / 3.0, 1.0 / 3.0, 0.0, -1.0 / 3.0, -2.0 / 3.0, -1.0)


def _rfdm3_table() -> tuple[int, ...]:
    low = {  # distance -> movement Zero, Small, Medium, Big
        "Near": (_SF, _S, _B, _FB),
        "Medium": (_FF, _F, _S, _SB),
        "Far": (_FF, _FF, _F, _SF),
    }
    medium = {
        "Near": (_SB, _B, _FB, _FB),
        "Medium": (_SB, _SB, _B, _FB),
        "Far": (_S, _S, _SB, _B),
    }
    table = np.zeros((3, 4, 3), dtype=int)
    for d, name in enumerate(("Near", "Medium", "Far")):
        table[d, :, 0] = low[name]
        table[d, :, 1] = medium[name]
        table[d, :, 2] = _FB
    return tuple(int(k) for k in table.ravel())


RFDM3_RULES = RuleBase(
    num_sets=(3, 4, 3),
    table=_rfdm3_table(),
    num_outputs=7,
    input_names=("distance", "relative_movement", "force_torque"),
    set_names=(("Near", "Medium", "Far"), ("Zero", "Small", "Medium", "Big"), ("Low", "Medium", "High")),
    output_names=("FastForward", "Forward", "SlowForward", "Stop", "SlowBackward", "Backward", "FastBackward"),
)

FORCE_TORQUE_BETA = 10.0  # [m^-1] levels torques against forces (chapter §3.7, eq. 3)
FORCE_MAX_N = 30.0  # [N] maximum force threshold F_max (chapter §3.7)


def force_torque_level(force_n, torque_nm, beta: float = FORCE_TORQUE_BETA, force_max_n: float = FORCE_MAX_N,
                       bending_weight: float = 1.0):
    """gamma = (|F| + beta |T|) / F_max clipped to [0, 1] (chapter §3.7, eq. 3).

    Args:
      force_n: ``(..., 3)`` force on the end-effector [N].
      torque_nm: ``(..., 3)`` torque [N m]; with ``bending_weight`` != 1, in a frame whose first axis is the
        valve's (the gripper's approach) axis.
      bending_weight: [-] in [0, 1], the weight of the torque's two components about the other axes (the
        bending moments at the wrist) in |T|: |T| = sqrt(T_1^2 + w^2 (T_2^2 + T_3^2)). 1 (default) is the
        chapter's |T|; 0 keeps only the torque about the valve axis (the one a valve resists with; see
        :class:`vjax.mission.mission.MissionConfig`'s ``gamma_bending_weight``).
    Returns:
      ``(...,)`` gamma in [0, 1].
    Raises ValueError/TypeError for a last axis other than 3, NaN/inf (where concrete), ``beta < 0``,
    ``force_max_n <= 0`` or ``bending_weight`` outside [0, 1].
    """
    check_array("force_n", force_n, (..., 3), what="a force vector (Fx, Fy, Fz) [N]")
    check_array("torque_nm", torque_nm, (..., 3), what="a torque vector (Tx, Ty, Tz) [N m]")
    check_real("beta", beta, 0.0, None)
    check_real("force_max_n", force_max_n, 0.0, None, lo_open=True)
    check_real("bending_weight", bending_weight, 0.0, 1.0)
    gamma = force_torque_level_raw(jnp.asarray(force_n), jnp.asarray(torque_nm), beta, force_max_n, bending_weight)
    return jnp.clip(gamma, 0.0, 1.0)


def force_torque_level_raw(force_n, torque_nm, beta, force_max_n, bending_weight=1.0):
    """:func:`force_torque_level` before the clip to [0, 1] and without its checks (traced ``beta``,
    ``force_max_n``, ``bending_weight`` pass: the mission's config numbers), differentiable at 0."""
    w = jnp.asarray(bending_weight, jnp.result_type(torque_nm))  # the readings' dtype (float32 stays float32)
    weights = jnp.stack([jnp.ones_like(w), w, w])
    return (safe_norm(force_n) + beta * safe_norm(torque_nm * weights)) / force_max_n


def uniform_partition(num_sets: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres equally spaced on [0, 1] and widths at which neighbours cross at membership 0.5."""
    centres = np.linspace(0.0, 1.0, num_sets)
    spacing = 1.0 / max(num_sets - 1, 1)
    widths = np.full(num_sets, (spacing / 2.0) / math.sqrt(math.log(2.0)))
    return centres, widths


def untuned_params(rules: RuleBase, outputs=None, dtype=None) -> TSKParams:
    """The untuned starting system: uniform partitions of [0, 1] and the nominal output constants
    (``outputs``: optional ``(num_outputs,)``; validated by :func:`make_params`)."""
    check_instance("rules", rules, RuleBase)
    parts = [uniform_partition(n) for n in rules.num_sets]
    if outputs is None:
        if rules.num_outputs == 3:
            outputs = (1.0, 0.0, -1.0)
        elif rules.num_outputs == 7:
            outputs = RFDM3_OUTPUT_CONSTANTS
        else:
            outputs = np.linspace(1.0, -1.0, rules.num_outputs)
    return make_params([c for c, _ in parts], [s for _, s in parts], outputs, rules, dtype=dtype)


def rfdm2_untuned(dtype=None) -> TSKParams:
    """Untuned RFDM-2 (2013 paper §V): centres (0, .5, 1), widths 0.30, outputs (+1, 0, -1)."""
    return untuned_params(RFDM2_RULES, dtype=dtype)


def rfdm3_untuned(dtype=None) -> TSKParams:
    """Untuned RFDM-3 (chapter §3.7): uniform partitions, outputs (1, 2/3, ..., -1)."""
    return untuned_params(RFDM3_RULES, dtype=dtype)


def rfdm2_hidden_reference(dtype=None) -> TSKParams:
    """The hidden reference tutor for RFDM-2: a TSK with the same rules but other parameters.

    Chosen by hand to look like a cautious expert (a narrower 'Small movement' set, a 'Big' set that
    starts early, a delay that only matters when long, a softer Backward). Used by the TSK tutor so
    that parameter recovery can be measured exactly.
    """
    return make_params(
        centres=[(0.08, 0.42, 0.85), (0.12, 0.55, 0.92)],
        widths=[(0.22, 0.18, 0.30), (0.35, 0.22, 0.18)],
        outputs=(0.92, 0.04, -0.81),
        rules=RFDM2_RULES,
        dtype=dtype,
    )


def rfdm3_hidden_reference(dtype=None) -> TSKParams:
    """Hidden reference tutor for RFDM-3 (same 36 rules, perturbed partitions and outputs)."""
    return make_params(
        centres=[(0.05, 0.45, 0.9), (0.02, 0.3, 0.62, 0.95), (0.1, 0.5, 0.88)],
        widths=[(0.28, 0.25, 0.32), (0.12, 0.16, 0.15, 0.2), (0.3, 0.2, 0.22)],
        outputs=(0.95, 0.7, 0.3, 0.02, -0.3, -0.7, -0.97),
        rules=RFDM3_RULES,
        dtype=dtype,
    )


def rfdm_inputs_3(distance_m, relative_movement, gamma, max_distance_m: float = 1.0):
    """Stack the RFDM-3 inputs ``(..., 3)``: distance normalised by ``max_distance_m`` and clipped.

    ``distance_m``, ``relative_movement``, ``gamma``: arrays of one common shape ``(...)`` (finite, where
    concrete); ``max_distance_m`` > 0."""
    check_real("max_distance_m", max_distance_m, 0.0, None, lo_open=True)
    shapes = {name: shape_of(name, value) for name, value in
              (("distance_m", distance_m), ("relative_movement", relative_movement), ("gamma", gamma))}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"rfdm_inputs_3: distance_m, relative_movement and gamma must have one common shape, "
                         f"got {shapes}")
    for name, value in (("distance_m", distance_m), ("relative_movement", relative_movement), ("gamma", gamma)):
        check_array(name, value, (...,))
    d = jnp.clip(jnp.asarray(distance_m) / max_distance_m, 0.0, 1.0)
    return jnp.stack([d, jnp.asarray(relative_movement), jnp.asarray(gamma)], axis=-1)
