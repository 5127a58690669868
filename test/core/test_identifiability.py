"""The one identifiability rule, and every estimator's flag coming from it."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import Estimate, IRLDProblem, make_estimator
from irld_ros.core.estimators import base as estimators_base
from irld_ros.core.estimators.base import METHODS
from irld_ros.core.estimators.uncertainty import Uncertainty, identifiable_tile_types
from irld_ros.experiments import neural_thesis
from irld_ros.experiments.neural_thesis import ThesisEstimator, algorithm_settings

ESTIMATORS = (*METHODS, "neural-A.0")
"""Every estimator that returns an Estimate: the product's methods and a thesis algorithm."""


def fit(name: str, tile_map, data, **config) -> Estimate:
    """One short fit of ``name`` on the designed map."""
    if name.startswith("neural-"):
        settings = algorithm_settings(name.removeprefix("neural-"), steps=8, mle_steps=8, bellman_steps=8, log_every=4)
        return ThesisEstimator(name.removeprefix("neural-"), settings).fit(IRLDProblem.create(tile_map, EstimatorConfig(**config)), data)
    max_iter = 20 if name == "neural" else EstimatorConfig().max_iter
    problem = IRLDProblem.create(tile_map, EstimatorConfig(method=name, max_iter=max_iter, **config))
    return make_estimator(name).fit(problem, data)


def test_identifiable_is_a_share_at_least_the_threshold():
    share = np.array([0.2, 0.5, 0.9])
    assert identifiable_tile_types(share, 0.5).tolist() == [False, True, True]
    assert identifiable_tile_types(share, 0.0).tolist() == [True, True, True]
    assert identifiable_tile_types(share, 1.0).tolist() == [False, False, False]


def test_a_nan_share_is_never_identifiable_whatever_the_threshold():
    share = np.array([np.nan, 1.0])
    for threshold in (0.0, 0.5, 1.0):
        assert identifiable_tile_types(share, threshold).tolist() == [False, True]
    missing = Uncertainty.not_computed((3, 5, 5))
    assert missing.prob_std.shape == (3, 5, 5) and missing.information_share.shape == (3,)
    assert not identifiable_tile_types(missing.information_share, 0.0).any()


@pytest.mark.parametrize("name", ESTIMATORS)
def test_every_estimator_takes_its_flag_from_the_one_rule(name, designed, monkeypatch):
    tile_map, _, data = designed
    calls = []
    flag = np.array([False, True])  # what no estimator would report on its own for (land, pit)

    def rule(share, threshold):
        calls.append((np.array(share, copy=True), threshold))
        return flag

    monkeypatch.setattr(estimators_base, "identifiable_tile_types", rule)
    est = fit(name, tile_map, data, identifiable_share=0.3)
    assert len(calls) == 1
    np.testing.assert_array_equal(calls[0][0], est.information_share)
    assert calls[0][1] == 0.3
    assert est.identifiable.tolist() == flag.tolist()


@pytest.mark.parametrize("name", ESTIMATORS)
def test_nan_shares_are_not_identifiable_for_every_estimator(name, designed, monkeypatch):
    tile_map, _, data = designed
    # Tabular and bilevel: no uncertainty computed.  The thesis algorithms' share comes
    # from the transition counts; make it NaN to put them in the same position.
    monkeypatch.setattr(
        neural_thesis, "transition_information_share", lambda problem, groups: np.full(problem.tile_map.n_tile_types, np.nan)
    )
    est = fit(name, tile_map, data, uncertainty="none", identifiable_share=0.0)
    assert np.isnan(est.information_share).all()
    assert not est.identifiable.any()
    assert est.to_dict()["identifiable"] == {"land": False, "pit": False}


def test_an_estimate_needs_theta_or_probs(problem):
    S = problem.tile_map.n_states
    with pytest.raises(ParameterError, match="an estimate needs theta or probs"):
        Estimate.from_fit(
            "mle",
            problem,
            reward=problem.R,
            Q=np.zeros((S, 5)),
            V=np.zeros(S),
            pi=np.full((S, 5), 0.2),
            log_likelihood={},
            iterations=0,
            converged=True,
            t0=0.0,
        )


def test_from_fit_derives_probs_from_theta_and_theta_from_probs(problem):
    S, K = problem.tile_map.n_states, problem.tile_map.n_tile_types
    common = dict(
        reward=problem.R,
        Q=np.zeros((S, 5)),
        V=np.zeros(S),
        pi=np.full((S, 5), 0.2),
        log_likelihood={},
        iterations=0,
        converged=True,
        t0=0.0,
    )
    theta = np.random.default_rng(0).normal(size=(K, 5, 5))
    a = Estimate.from_fit("mle", problem, theta=theta, **common)
    b = Estimate.from_fit("mle", problem, probs=a.probs, **common)
    np.testing.assert_allclose(a.probs.sum(axis=-1), 1.0)
    np.testing.assert_allclose(b.probs, a.probs)
    np.testing.assert_allclose(b.theta, theta - theta.mean(axis=-1, keepdims=True), atol=1e-12)
    assert np.isnan(a.prob_std).all() and not a.identifiable.any()
