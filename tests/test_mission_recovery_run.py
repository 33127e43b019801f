"""experiments.mission_recovery's main path on a tiny run, with the MJX mission program replaced by a cheap
deterministic stand-in (the missions themselves are tested in test_mission.py and test_valve_mission_run.py;
compiling two more mission programs would cost CI minutes): the CMA-ES search's bookkeeping (best candidate,
history, the replay check), the on-board model search (real, one generation), the evaluation's rows, policy.npz,
``--install`` and a second call that computes nothing."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from experiments import mission_recovery as mr
from experiments.common import success_rate
from vjax.auv.params import cola2_params
from vjax.mission import mission as M
from vjax.mission import recovery as R

POP, TRIALS, GENERATIONS, EVAL = 3, 2, 2, 4


class FakeLowered:
    def compile(self):
        return "compiled"


def fake_outcome(config, recovery_weights, n):
    """Trial i's closest distance 0.04 i + 0.01 |w| (|w| the mean absolute weight of its policy), a success where
    it is below 0.05 + 0.03 recovery (the mode): depends on the candidate, the trial and the traced mode."""
    w = np.broadcast_to(np.asarray(recovery_weights, np.float64), (n, 2, R.NUM_FEATURES))
    closest = 0.04 * np.arange(n) + 0.01 * np.abs(w).mean(axis=(1, 2))
    success = closest < 0.05 + 0.03 * float(config.recovery)
    cause = np.where(success, 0, M.CAUSES.index("timeout"))
    return M.Outcome(success=success, cause=cause, valves_turned=success.astype(int),
                     valves_blocked=np.zeros(n, int), blocked_correct=np.ones(n, bool), time_s=np.full(n, 30.0),
                     retries=np.zeros(n, int), closest_m=closest)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mission_recovery")
    install = out / "installed_policy.npz"
    calls = []

    def lower(keys, config, *args, **kwargs):
        return FakeLowered(), None

    def call(compiled, keys, config, model, rfdm2, rfdm3, conditions, weights):
        assert compiled == "compiled"
        calls.append((len(keys), int(config.recovery), np.asarray(weights)))
        return fake_outcome(config, weights, len(keys))

    argv = ["--population", str(POP), "--trials", str(TRIALS), "--generations", str(GENERATIONS),
            "--eval-trials", str(EVAL), "--onboard-generations", "1", "--install", "--out", str(out)]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(M, "lower_missions", lower)
        mp.setattr(M, "call_compiled", call)
        mp.setattr(R, "POLICY_FILE", str(install))
        assert mr.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    return argv, out, install, summary, calls


def test_search_keeps_the_best_candidate_it_evaluated(run):
    _, out, _, summary, calls = run
    search = summary["search"]
    assert [c[:2] for c in calls[:GENERATIONS]] == [(POP * TRIALS, 1)] * GENERATIONS  # one call per generation
    configuration = np.asarray(cola2_params().configuration, float)
    costs = []
    for g in range(GENERATIONS):
        part = json.loads((out / "parts" / f"generation_{g}.json").read_text())["result"]
        population = np.asarray(part["population"], np.float32)
        weights = np.stack([np.asarray(R.structured_weights(jnp.asarray(th), configuration)) for th in population])
        np.testing.assert_allclose(calls[g][2], np.repeat(weights, TRIALS, axis=0), rtol=1e-6, atol=1e-7)
        outcome = fake_outcome(M.MissionConfig(recovery=1), np.repeat(weights, TRIALS, axis=0), POP * TRIALS)
        cost = mr.trial_cost(outcome.success, outcome.closest_m).reshape(POP, TRIALS).mean(1)
        np.testing.assert_allclose(part["cost"], cost, rtol=1e-6)
        assert search["history"][g]["best"] == pytest.approx(cost.min())
        assert search["history"][g]["mean"] == pytest.approx(cost.mean())
        costs.append((cost.min(), g, population[int(np.argmin(cost))]))
    best_cost, best_g, best_theta = min(costs, key=lambda c: (c[0], c[1]))
    assert search["best"]["cost"] == pytest.approx(best_cost) and search["best"]["generation"] == best_g
    np.testing.assert_allclose(search["best"]["theta"], best_theta, rtol=1e-6)
    assert (out / "learning_curve.png").stat().st_size > 0


def test_evaluation_rows_policy_file_and_install(run):
    _, out, install, summary, calls = run
    evaluation = calls[GENERATIONS:]
    assert [c[:2] for c in evaluation] == [(EVAL, 0), (EVAL, 2), (EVAL, 3), (EVAL, 1), (EVAL, 1)]  # mr.POLICIES
    theta = np.asarray(summary["search"]["best"]["theta"], np.float32)
    w_world = np.asarray(R.structured_weights(jnp.asarray(theta), np.asarray(cola2_params().configuration, float)))
    for (n, mode, w), name in zip(evaluation, mr.POLICIES):
        row = summary["evaluation"][name]
        expected = fake_outcome(M.MissionConfig(recovery=mode), w, n)
        assert {k: row[k] for k in ("success_rate", "n", "successes")} == {
            k: success_rate(expected.success)[k] for k in ("success_rate", "n", "successes")}
        assert row["success"] == expected.success.tolist()
    for name in mr.POLICIES[:4]:  # the in-world policy (and the baselines' unused weights) are the best theta's
        np.testing.assert_allclose(evaluation[mr.POLICIES.index(name)][2], w_world, rtol=1e-6)
    assert summary["onboard"]["generations"] == 1 and np.isfinite(summary["onboard"]["cost"])
    onboard = np.asarray(json.loads((out / "parts" / "onboard.json").read_text())["result"]["weights"])
    np.testing.assert_allclose(evaluation[4][2], onboard, rtol=1e-6)  # the on-board search's own policy
    for path in (out / "policy.npz", install):
        with np.load(path) as f:
            np.testing.assert_allclose(f["weights"], w_world, rtol=1e-6)
            np.testing.assert_allclose(f["theta"], theta)
            assert int(f["population"]) == POP and int(f["trials"]) == TRIALS


def test_second_call_reads_every_part_back(run, monkeypatch, tmp_path):
    argv, out, _, first, _ = run

    def computed_again(*args, **kwargs):
        raise AssertionError("a finished part was computed again")

    monkeypatch.setattr(M, "lower_missions", computed_again)
    monkeypatch.setattr(M, "call_compiled", computed_again)
    monkeypatch.setattr(R, "train", computed_again)
    monkeypatch.setattr(R, "POLICY_FILE", str(tmp_path / "again.npz"))
    assert mr.main(argv) == 0
    second = json.loads((out / "summary.json").read_text())
    assert second["evaluation"] == first["evaluation"] and second["search"]["best"] == first["search"]["best"]
