"""Choosing the prior strength by cross-validation (core/estimators/selection.py, experiments/prior.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import Transitions
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.core.estimators.selection import episode_folds, held_out_log_likelihood, score_prior_strengths, with_weights


def test_folds_keep_episodes_whole_and_balanced(designed):
    data = designed[2]
    folds = episode_folds(data.episode, 5, np.random.default_rng(3))
    for e in np.unique(data.episode):
        assert np.unique(folds[data.episode == e]).size == 1
    per_fold = [np.unique(data.episode[folds == k]).size for k in range(5)]
    assert max(per_fold) - min(per_fold) <= 1 and sum(per_fold) == data.n_episodes


@pytest.mark.parametrize(
    "n_folds, episodes, message",
    [(1, 10, "at least 2 folds"), (5, 3, "needs at least 5 episodes, the data have 3")],
)
def test_folds_refuse_bad_settings(n_folds, episodes, message):
    with pytest.raises(ParameterError, match=message):
        episode_folds(np.arange(episodes), n_folds, np.random.default_rng(0))


def test_zero_weight_rows_are_the_same_as_leaving_them_out(designed):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    keep = data.episode % 3 != 0
    subset = Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep])
    a = make_estimator("ed").fit(problem, with_weights(data, keep))
    b = make_estimator("ed").fit(problem, subset)
    np.testing.assert_allclose(a.probs, b.probs, atol=1e-6)


def test_held_out_likelihood_punishes_a_prior_that_overrides_the_data(designed):
    """A prior of 1000 pseudo-counts toward uniform outcomes cannot predict held-out moves."""
    tile_map, _, data = designed
    folds = episode_folds(data.episode, 5, np.random.default_rng(0))
    good = held_out_log_likelihood(IRLDProblem.create(tile_map, EstimatorConfig(prior_strength=0.3)), data, folds)
    bad = held_out_log_likelihood(IRLDProblem.create(tile_map, EstimatorConfig(prior_kind="uniform", prior_strength=1000.0)), data, folds)
    assert good > bad + 50.0


def test_scores_use_the_same_folds_for_every_strength(designed):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    first = score_prior_strengths(problem, data, [0.3, 0.3], n_folds=3, seed=1)
    assert first.held_out_log_likelihood[0] == pytest.approx(first.held_out_log_likelihood[1], abs=1e-9)
    assert first.best == 0.3
    with pytest.raises(ParameterError, match="at least one prior strength"):
        score_prior_strengths(problem, data, [], n_folds=3)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "irld_ros", "prior-study", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_prior_study_writes_the_table_json_and_figure(tmp_path):
    out = tmp_path / "study"
    proc = run_cli(
        "--map", "designed", "--demos", "20", "--seeds", "2", "--strengths", "0.1,1,30", "--folds", "3", "--out", str(out), "--quiet"
    )
    assert proc.returncode == 0, proc.stderr
    assert "chosen by held-out log-likelihood" in proc.stdout
    results = json.loads((out / "results.json").read_text())
    summary = results["summary"]
    assert summary["strengths"] == [0.1, 1.0, 30.0]
    assert len(results["runs"]) == 2 and results["runs"][0]["seed"] == 100
    pooled = summary["pooled_held_out_log_likelihood"]
    assert summary["chosen_strength"] == summary["strengths"][int(np.argmax(pooled))]
    assert sum(summary["wins"]) == 2
    # the pit ring is unobserved on both seeds: at most one flag per seed and strength, false claims among them
    assert all(0 <= f <= 2 for f in summary["unobserved_flagged_identifiable"])
    assert all(0 <= w <= f for w, f in zip(summary["false_identifiable_claims"], summary["unobserved_flagged_identifiable"]))
    assert "false" in proc.stdout
    assert (out / "prior_strength.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--strengths", "0.1,abc"], "prior strength 'abc' is not a number"),
        (["--strengths", "-1"], "prior_strength must be >= 0, got -1.0"),
        (["--folds", "1"], "folds must be an integer >= 2"),
        (["--seeds", "0"], "seeds must be an integer >= 1"),
    ],
)
def test_prior_study_rejects_bad_flags_in_one_sentence(tmp_path, flags, message):
    proc = run_cli("--map", "designed", "--out", str(tmp_path / "x"), "--quiet", *flags)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists()
