"""Layer 3 of the mission (vjax.mission.layer3): the weighted, jit-safe fit recovers a known TSK from its
samples whatever the masked-out samples hold; tune_in_mission uses exactly the samples of each RFDM; the
tuned-RFDM file round-trips and malformed files are refused; the mission tutor's force threshold is derived
from the mission's physics. No MJX mission is compiled here."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.apprenticeship import comparison_grid, surface_rmse
from vjax.fuzzy import rfdm
from vjax.fuzzy.tsk import to_vector, tsk_output
from vjax.mission import layer3
from vjax.mission.mission import MissionConfig
from vjax.tutor import FORCE_SCALE, expert_force_threshold, human_policy_2, human_policy_3, turn_gammas

THRESHOLD = MissionConfig().tutor_gamma_threshold  # the mission tutor's force threshold (the layer-3 default)


def _synthetic_trace(key, trials=2, steps=150):
    """Inputs uniform in [0, 1]; ``near`` and ``active`` random masks; inactive steps hold NaN inputs (a
    diverged trial, say), which no fit may see."""
    k = jax.random.split(key, 4)
    inputs2 = jax.random.uniform(k[0], (trials, steps, 2))
    inputs3 = jax.random.uniform(k[1], (trials, steps, 3))
    near = jax.random.uniform(k[2], (trials, steps)) < 0.5
    active = jax.random.uniform(k[3], (trials, steps)) < 0.8
    inputs2 = jnp.where(active[..., None], inputs2, jnp.nan)
    inputs3 = jnp.where(active[..., None], inputs3, jnp.nan)
    return {"inputs2": inputs2, "inputs3": inputs3, "near": near, "active": active}


def test_weighted_fit_recovers_a_known_tsk_and_ignores_masked_samples():
    rules, truth, start = rfdm.RFDM2_RULES, rfdm.rfdm2_hidden_reference(), rfdm.rfdm2_untuned()
    x = jax.random.uniform(jax.random.PRNGKey(3), (900, 2))
    y = tsk_output(truth, rules, x)
    # a third of the samples are garbage with weight 0: wrong targets, NaN inputs replaced as mission_samples does
    w = (jnp.arange(900) % 3 != 0).astype(jnp.float32)
    y_bad = jnp.where(w > 0, y, -y + 5.0)
    params, info = layer3.fit_rfdm(rules, x, y_bad, start, iterations=2000, learning_rate=0.05, weights=w)
    grid = comparison_grid(rules)
    assert float(surface_rmse(start, truth, rules, grid)) > 0.1  # the start is far from the truth
    assert float(surface_rmse(params, truth, rules, grid)) < 2e-3
    assert float(info.final_objective) < 1e-5
    assert float(info.samples) == float(w.sum())
    assert float(info.objective[-1]) <= float(info.objective[0]) * 1e-3
    # the same fit with only the weighted samples, no masked ones: the same parameters
    keep = np.asarray(w) > 0
    alone, _ = layer3.fit_rfdm(rules, x[keep], y[keep], start, iterations=2000, learning_rate=0.05)
    np.testing.assert_allclose(np.asarray(to_vector(alone)), np.asarray(to_vector(params)), atol=2e-4)


def test_mission_samples_masks_and_targets_are_jit_safe():
    trace = _synthetic_trace(jax.random.PRNGKey(0))
    eager = layer3.mission_samples(trace)
    jitted = jax.jit(layer3.mission_samples)(trace)
    for k in eager:  # the same samples and weights; the targets to float32 rounding (XLA fuses them otherwise)
        np.testing.assert_allclose(np.asarray(eager[k]), np.asarray(jitted[k]), rtol=0, atol=1e-6)
    active, near = np.asarray(trace["active"]).ravel(), np.asarray(trace["near"]).ravel()
    np.testing.assert_array_equal(np.asarray(eager["w2"]) > 0, active & ~near)
    np.testing.assert_array_equal(np.asarray(eager["w3"]) > 0, active & near)
    for k in ("x2", "x3", "y2", "y3"):
        assert np.isfinite(np.asarray(eager[k])).all(), k
    x2 = np.asarray(trace["inputs2"]).reshape(-1, 2)[active & ~near]
    x3 = np.asarray(trace["inputs3"]).reshape(-1, 3)[active & near]
    np.testing.assert_allclose(np.asarray(eager["y2"])[active & ~near], np.asarray(human_policy_2(x2[:, 0], x2[:, 1])), atol=1e-6)
    np.testing.assert_allclose(np.asarray(eager["y3"])[active & near],
                               np.asarray(human_policy_3(x3[:, 0], x3[:, 1], x3[:, 2], THRESHOLD)), atol=1e-6)


@pytest.fixture(scope="module")
def tuned_on_synthetic():
    trace = _synthetic_trace(jax.random.PRNGKey(1))
    return trace, layer3.tune_in_mission(trace, iterations=600, learning_rate=0.05)


def test_tune_in_mission_fits_each_rfdm_on_its_own_samples(tuned_on_synthetic):
    trace, (r2, r3, info) = tuned_on_synthetic
    active, near = np.asarray(trace["active"]), np.asarray(trace["near"])
    assert info["samples2"] == int((active & ~near).sum())
    assert info["samples3"] == int((active & near).sum())
    for tag in ("2", "3"):
        assert np.isfinite(info[f"objective{tag}"])
        assert info[f"rmse{tag}"] < 0.6 * info[f"untuned_rmse{tag}"], (tag, info[f"rmse{tag}"], info[f"untuned_rmse{tag}"])
    # the RMSE reported is the RMSE of the returned systems to the tutor on those samples (computed here directly)
    x2 = np.asarray(trace["inputs2"])[active & ~near]
    x3 = np.asarray(trace["inputs3"])[active & near]
    rmse2 = math.sqrt(np.mean((np.asarray(tsk_output(r2, rfdm.RFDM2_RULES, x2)) - np.asarray(human_policy_2(x2[:, 0], x2[:, 1]))) ** 2))
    rmse3 = math.sqrt(np.mean((np.asarray(tsk_output(r3, rfdm.RFDM3_RULES, x3))
                               - np.asarray(human_policy_3(x3[:, 0], x3[:, 1], x3[:, 2], THRESHOLD))) ** 2))
    assert info["rmse2"] == pytest.approx(rmse2, rel=1e-4)
    assert info["rmse3"] == pytest.approx(rmse3, rel=1e-4)
    assert layer3.decision_rmse(r2, r3, trace) == pytest.approx((rmse2, rmse3), rel=1e-4)


def test_tune_in_mission_does_not_see_inactive_steps(tuned_on_synthetic):
    trace, (r2, r3, _) = tuned_on_synthetic
    other = dict(trace)
    active = trace["active"][..., None]
    other["inputs2"] = jnp.where(active, trace["inputs2"], 0.0)  # inactive steps: other (finite) inputs
    other["inputs3"] = jnp.where(active, trace["inputs3"], 1.0)
    s2, s3, _ = layer3.tune_in_mission(other, iterations=600, learning_rate=0.05)
    np.testing.assert_allclose(np.asarray(to_vector(s2)), np.asarray(to_vector(r2)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(to_vector(s3)), np.asarray(to_vector(r3)), atol=1e-6)


def test_tune_in_mission_refuses_bad_traces():
    trace = _synthetic_trace(jax.random.PRNGKey(2), steps=20)
    with pytest.raises(ValueError, match="missing"):
        layer3.tune_in_mission({k: v for k, v in trace.items() if k != "near"})
    with pytest.raises(ValueError, match="inputs3"):
        layer3.tune_in_mission(dict(trace, inputs3=trace["inputs3"][..., :2]))
    with pytest.raises(ValueError, match="RFDM-3 samples"):
        layer3.tune_in_mission(dict(trace, near=jnp.zeros_like(trace["near"])))


def test_mission_threshold_is_the_default_of_layer3_and_its_targets_follow_it():
    assert layer3.MISSION_THRESHOLD == THRESHOLD
    trace = _synthetic_trace(jax.random.PRNGKey(4), steps=40)
    mission, offline = layer3.mission_samples(trace), layer3.mission_samples(trace, 0.45)
    w3 = np.asarray(mission["w3"]) > 0
    x3 = np.asarray(mission["x3"])[w3]
    np.testing.assert_allclose(np.asarray(offline["y3"])[w3], np.asarray(human_policy_3(x3[:, 0], x3[:, 1], x3[:, 2])),
                               atol=1e-6)
    np.testing.assert_array_equal(np.asarray(offline["y2"]), np.asarray(mission["y2"]))  # RFDM-2's tutor: no force
    # the offline threshold (0.45) retracts harder: on every sample with some force its command is lower
    assert np.all(np.asarray(offline["y3"])[w3] <= np.asarray(mission["y3"])[w3] + 1e-6)
    assert np.mean(np.asarray(offline["y3"])[w3] < np.asarray(mission["y3"])[w3] - 0.1) > 0.3
    with pytest.raises(ValueError, match="force_threshold"):
        layer3.tune_in_mission(trace, iterations=1, force_threshold=float("nan"))


def test_mission_tutor_threshold_is_derived_from_the_mission_physics():
    """The default is computed from the config (free turn at the top of the friction range with the world's
    valve damping, blocked valve at the grasp torque's saturation), and the tutor's calm command crosses the
    abort threshold midway between the two: above it for every free friction, below it for a blocked valve."""
    from vjax.mission import plant

    c = MissionConfig()
    damping = np.asarray(plant.make_world(c.timestep, c.substeps).default_params().valve_damping_nms)
    assert np.all(damping == damping[0])  # the mission's valves share one damping (the world's default)
    lo, hi = c.friction_range_nm
    free, blocked = turn_gammas(c.desired_force_n, c.beta, c.force_max_n, hi, float(damping[0]), c.roll_rate,
                                c.grasp_torque_max_nm)
    assert free == pytest.approx((8.0 + 10.0 * (1.0 + 1.0 * 0.6)) / 30.0)  # chapter eq. 3 with the defaults
    assert blocked == 1.0  # (8 + 10 x 3) / 30 > 1, read clipped
    assert THRESHOLD == pytest.approx(expert_force_threshold(free, blocked, c.abort_threshold), abs=1e-12)

    def calm_command(gamma):  # the tutor with intent +1 (human_policy_3's force term alone)
        return 1.0 - 2.0 * jax.nn.sigmoid((gamma - THRESHOLD) / FORCE_SCALE)

    # the retract point (calm command = abort threshold) lies between the free-turn and the blocked gamma
    retract = THRESHOLD + FORCE_SCALE * math.log((1 - c.abort_threshold) / (1 + c.abort_threshold))
    assert free < retract < blocked
    assert retract == pytest.approx(0.5 * (free + blocked), abs=1e-12)
    assert float(calm_command(retract)) == pytest.approx(c.abort_threshold, abs=1e-6)
    frictions = np.linspace(lo, hi, 9)
    free_all = [turn_gammas(c.desired_force_n, c.beta, c.force_max_n, f, float(damping[0]), c.roll_rate,
                            c.grasp_torque_max_nm)[0] for f in frictions]
    assert all(float(calm_command(g)) > c.abort_threshold for g in free_all)
    assert float(calm_command(blocked)) < c.abort_threshold
    # the policy itself (distance 0, no movement) agrees: no abort on a free turn, abort on a blocked valve
    r = np.asarray(human_policy_3(jnp.zeros(2), jnp.zeros(2), jnp.array([free, blocked]), THRESHOLD))
    assert r[0] > c.abort_threshold > r[1]
    # with the offline sessions' threshold the same tutor would abort the free turn
    assert float(human_policy_3(0.0, 0.0, free)) < c.abort_threshold


def test_mission_config_validates_the_tutor_threshold():
    from vjax.mission import mission as M

    with pytest.raises(ValueError, match="tutor_gamma_threshold"):
        MissionConfig(tutor_gamma_threshold=float("nan"))
    with pytest.raises(TypeError, match="tutor_gamma_threshold"):
        MissionConfig(tutor_gamma_threshold="0.7")
    static, numbers = M.split_config(MissionConfig(tutor_gamma_threshold=0.6))  # traced: one program for all
    assert static.tutor_gamma_threshold == THRESHOLD
    assert numbers["tutor_gamma_threshold"].dtype == jnp.float32
    assert float(numbers["tutor_gamma_threshold"]) == pytest.approx(0.6)


# ------------------------------------------------------------------------------------------- the file


def test_tuned_file_round_trip(tmp_path):
    path = tmp_path / "rfdm_tuned.json"
    a2, a3 = rfdm.rfdm2_hidden_reference(), rfdm.rfdm3_hidden_reference()
    layer3.save_tuned_rfdms(path, a2, a3, info={"trials": 3})
    b2, b3 = layer3.load_tuned_rfdms(path)
    for a, b in ((a2, b2), (a3, b3)):
        np.testing.assert_allclose(np.asarray(to_vector(b)), np.asarray(to_vector(a)), rtol=1e-6)
        assert b.outputs.dtype == jnp.float32
    assert json.loads(path.read_text())["info"] == {"trials": 3}


def _write(path, data):
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("change, match", [
    (lambda d: d.update(format="something else"), "not a tuned-RFDM file"),
    (lambda d: d.update(version=99), "version"),
    (lambda d: d.pop("rfdm3"), "rfdm3: expected an object"),
    (lambda d: d["rfdm2"].pop("widths"), "missing 'widths'"),
    (lambda d: d["rfdm3"].update(num_rules=27, num_sets=[3, 3, 3]), "27 rules"),
    (lambda d: d["rfdm3"]["centres"].__setitem__(1, [0.0, 0.5, 1.0]), r"centres\[1\]: expected a list of 4"),
    (lambda d: d["rfdm2"].update(outputs=[1.0, 0.0]), "outputs: expected a list of 3"),
    (lambda d: d["rfdm2"]["centres"][0].__setitem__(1, float("nan")), "finite"),
    (lambda d: d["rfdm3"]["widths"][2].__setitem__(0, -0.1), "widths > 0"),
    (lambda d: d["rfdm2"].update(table=list(reversed(d["rfdm2"]["table"]))), "rule table"),
    (lambda d: d["rfdm2"]["outputs"].__setitem__(0, "1.0"), "numbers"),
])
def test_malformed_tuned_files_are_refused(tmp_path, change, match):
    good = tmp_path / "good.json"
    layer3.save_tuned_rfdms(good, rfdm.rfdm2_untuned(), rfdm.rfdm3_untuned())
    data = json.loads(good.read_text())
    change(data)
    with pytest.raises(ValueError, match=match):
        layer3.load_tuned_rfdms(_write(tmp_path / "bad.json", data))


def test_not_json_is_refused(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{ not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        layer3.load_tuned_rfdms(path)


# ------------------------------------------------------------------------------------- the installed pair


def test_the_installed_rfdms_are_layer_3s_tuning_of_the_tutor():
    """The missions' default deciders (vjax/mission/rfdm_tuned.json, written by experiments/mission_tuning.py
    --install) load, say where they came from, and answer like the mission's tutor where the missions take them:
    a calm and a fast panel in the approach (RFDM-2), a free turn (gamma 0.3) and a blocked valve (gamma 1) in
    contact (RFDM-3). The untuned RFDM-3 retracts from the free turn the tutor goes on with."""
    tuned2, tuned3 = layer3.installed_rfdms()
    info = layer3.installed_info()
    assert info["source"] == "experiments/mission_tuning.py" and info["trials"] >= 64
    assert info["rmse2"] < info["untuned_rmse2"] and info["rmse3"] < info["untuned_rmse3"]
    x2 = np.array([[0.05, 0.2], [0.9, 0.2]], np.float32)  # (relative movement, delay): calm, fast
    x3 = np.array([[0.1, 0.05, 0.3], [0.1, 0.05, 1.0]], np.float32)  # (distance, movement, gamma): free, blocked
    y2, _ = layer3.tutor_targets(x2, np.zeros((2, 3), np.float32))
    _, y3 = layer3.tutor_targets(np.zeros((2, 2), np.float32), x3)
    r2 = np.asarray(tsk_output(tuned2, rfdm.RFDM2_RULES, x2))
    r3 = np.asarray(tsk_output(tuned3, rfdm.RFDM3_RULES, x3))
    np.testing.assert_allclose(r2, np.asarray(y2), atol=0.1)
    np.testing.assert_allclose(r3, np.asarray(y3), atol=0.1)
    assert r2[0] > 0.8 and r2[1] < -0.8 and r3[0] > 0.8 and r3[1] < -0.8  # advance / retract
    untuned_free = float(tsk_output(rfdm.rfdm3_untuned(), rfdm.RFDM3_RULES, x3[:1])[0])
    assert untuned_free < 0.0 < float(y3[0])


def test_a_missing_installed_file_says_how_to_make_it(tmp_path):
    with pytest.raises(ValueError, match="mission_tuning --install"):
        layer3.installed_rfdms(tmp_path / "none.json")
    with pytest.raises(ValueError, match="mission_tuning --install"):
        layer3.installed_info(tmp_path / "none.json")
