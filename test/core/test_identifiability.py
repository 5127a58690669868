"""The one identifiability rule, and every estimator's flag coming from it."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.config import METHODS, EstimatorConfig
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import Estimate, IRLDProblem, make_estimator
from irld_ros.core.estimators import base as estimators_base
from irld_ros.core.estimators.uncertainty import (
    MAX_PROB_STD,
    Identifiability,
    Uncertainty,
    ambiguous_pairs,
    identifiability,
    laplace_uncertainty,
    softmax_jacobians,
)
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


def test_an_action_is_identifiable_when_its_share_is_at_least_the_threshold():
    share = np.array([[0.2, 0.5, 0.9, 1.0, 0.0]])
    assert identifiability(share, 0.5).actions.tolist() == [[False, True, True, True, False]]
    assert identifiability(share, 0.0).actions.all()
    assert identifiability(share, 1.0).actions.tolist() == [[False, False, False, True, False]]


def test_a_tile_type_is_identifiable_when_its_four_moves_are_whatever_stay_says():
    share = np.array(
        [
            [0.9, 0.9, 0.9, 0.9, 0.0],  # every move informed, stay not: identifiable
            [0.9, 0.9, 0.9, 0.1, 0.9],  # "left" never informed: not identifiable
            [0.0, 0.0, 0.0, 0.0, 1.0],
        ]
    )
    flags = identifiability(share, 0.5)
    assert flags.tile_types.tolist() == [True, False, False]
    assert flags.actions[1].tolist() == [True, True, True, False, True]


def test_a_nan_share_is_never_identifiable_whatever_the_threshold():
    share = np.array([[np.nan] * 5, [1.0] * 5])
    for threshold in (0.0, 0.5, 1.0):
        flags = identifiability(share, threshold)
        assert flags.tile_types.tolist() == [False, True]
        assert not flags.actions[0].any()
    missing = Uncertainty.not_computed((3, 5, 5))
    assert missing.prob_std.shape == (3, 5, 5) and missing.information_share.shape == (3,)
    assert missing.per_action_share().shape == (3, 5)
    assert not identifiability(missing.per_action_share(), 0.0).actions.any()


def test_a_std_limit_below_one_also_requires_the_limited_outcome_stds_within_it():
    share = np.ones((1, 5))
    std = np.full((1, 5, 5), 0.05)
    std[0, 1, 3] = 0.2  # right: an unintended outcome too uncertain
    std[0, 2, 0] = np.nan  # down: an unintended outcome not computed
    std[0, 3, 3] = 0.2  # left: its intended outcome too uncertain
    assert identifiability(share, 0.5, prob_std=std, std_limit=0.1, outcomes="all").actions.tolist() == [[True, False, False, False, True]]
    assert identifiability(share, 0.5, prob_std=std, std_limit=0.1).actions.tolist() == [[True, True, True, False, True]]
    std[0, 0, 0] = np.nan  # up: its intended outcome not computed
    assert identifiability(share, 0.5, prob_std=std, std_limit=0.1).actions.tolist() == [[False, True, True, False, True]]
    assert identifiability(share, 0.5, prob_std=std, std_limit=1.0).actions.all()


def test_a_tile_type_share_alone_is_given_to_each_of_its_actions():
    u = Uncertainty(np.zeros((2, 5, 5)), np.array([0.2, 0.8]))
    np.testing.assert_array_equal(u.per_action_share(), np.repeat([[0.2], [0.8]], 5, axis=1))


def land_up_pinned_hessian(probs: np.ndarray, prior_strength: float) -> np.ndarray:
    """A Laplace information whose only data term pins (land, up) down (1e6 x its softmax
    curvature), plus a Dirichlet prior of ``prior_strength`` on every (tile type, action)."""
    K = probs.shape[0]
    Jp = softmax_jacobians(probs)
    H = np.zeros((K * 25, K * 25))
    H[:5, :5] = 1e6 * Jp[0, 0]
    for k in range(K):
        for a in range(5):
            i = (k * 5 + a) * 5
            H[i : i + 5, i : i + 5] += prior_strength * Jp[k, a]
    return H


def test_an_action_the_data_never_inform_has_share_zero_and_the_others_keep_theirs(problem):
    """Laplace on a Hessian whose only information is on (land, up): that action's share
    is near 1, every other (tile type, action) has share 0."""
    probs = problem.prior.mean
    H = land_up_pinned_hessian(probs, problem.prior.strength)  # the data: (land, up) pinned down
    u = laplace_uncertainty(H, probs, problem.prior)
    assert u.action_share[0, 0] > 0.99
    np.testing.assert_allclose(u.action_share.reshape(-1)[1:], 0.0, atol=1e-6)
    flags = identifiability(u.action_share, 0.5)
    assert flags.actions.sum() == 1 and not flags.tile_types.any()


def test_no_probability_is_reported_with_a_std_above_one_half(problem):
    """Prior strength 0.01 alone on every logit: the linearised std of the prior-mean
    probabilities is about sqrt(p (1 - p) / 0.01), up to 5, which no probability in [0, 1]
    can have; the pinned (land, up) keeps its small std."""
    probs = problem.prior.mean
    H = land_up_pinned_hessian(probs, 0.01)
    u = laplace_uncertainty(H, probs, problem.prior.__class__(mean=probs, strength=0.01))
    assert u.prob_std.max() == MAX_PROB_STD
    assert u.prob_std[0, 0].max() < 1e-2
    assert (u.prob_std[1] == MAX_PROB_STD).any()


@pytest.mark.parametrize("name", ESTIMATORS)
def test_every_estimator_takes_its_flags_from_the_one_rule(name, designed, monkeypatch):
    tile_map, _, data = designed
    calls = []
    actions = np.zeros((2, 5), dtype=bool)
    actions[1, 2] = True
    flags = Identifiability(actions, np.array([False, True]))  # what no estimator would report on its own

    def rule(share, threshold, **limits):
        calls.append((np.array(share, copy=True), threshold))
        return flags

    monkeypatch.setattr(estimators_base, "identifiability", rule)
    est = fit(name, tile_map, data, identifiable_share=0.3)
    assert calls  # ED applies the rule again after its count bound widens a pair (Estimate.widened)
    np.testing.assert_array_equal(calls[-1][0], est.action_information_share)
    assert {threshold for _, threshold in calls} == {0.3}
    assert est.identifiable.tolist() == [False, True]
    assert est.action_identifiable.tolist() == actions.tolist()
    d = est.to_dict()
    assert d["action_identifiable"]["pit"]["down"] is True and d["action_identifiable"]["pit"]["up"] is False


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


def test_a_pair_that_an_as_likely_optimum_puts_elsewhere_is_ambiguous():
    best = np.full((2, 5, 5), 0.2)
    near = best.copy()
    near[1, 0, 0] += 0.25  # (1, up): intended outcome 0.25 away, more than 2 x 0.1
    near[1, 2, 3] += 0.25  # (1, down): a non-intended outcome moves
    near[0, 1, 1] += 0.15  # (0, right): within 2 x 0.1
    np.testing.assert_array_equal(np.argwhere(ambiguous_pairs(best, [near], 0.1)), [[1, 0]])
    np.testing.assert_array_equal(np.argwhere(ambiguous_pairs(best, [near], 0.1, "all")), [[1, 0], [1, 2]])
    assert not ambiguous_pairs(best, [], 0.1).any()
    share = np.ones((2, 5))
    flags = identifiability(share, 0.5, prob_std=np.zeros((2, 5, 5)), std_limit=0.1, ambiguous=ambiguous_pairs(best, [near], 0.1))
    assert not flags.actions[1, 0] and flags.actions.sum() == 9 and flags.tile_types.tolist() == [True, False]


def test_an_avoided_pit_that_as_likely_optima_disagree_on_is_not_published_early():
    # random map, seed 3, after 7 episodes: the best start puts the never-entered pit at
    # P(intended) 0.99 with a Laplace std of 0.07; the "random" and "blocked" starts end
    # 0.7 nats lower at 0.21 and 0.16 -- the data cannot tell, so the capability map must not say "passable"
    from irld_ros.core.demos import Transitions
    from irld_ros.core.scenarios import PersonModel
    from irld_ros.node.capability import tile_capability

    scenario = PersonModel(map="random").scenario(3)
    data = scenario.simulation.transitions
    episodes = np.unique(data.episode)
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig())
    warm = None
    for n in range(1, 8):  # the node's warm path; the alternative starts run at 1, 2 and 4 episodes
        keep = data.episode <= episodes[n - 1]
        sub = Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep], data.weight[keep])
        warm = make_estimator("ed").fit(problem, sub, warm_start=warm)
        cold = make_estimator("ed").fit(problem, sub)
    for est in (warm, cold):
        pit = scenario.tile_map.tile_names.index("pit")
        assert np.asarray(est.extra["ambiguous_pairs"])[pit, :4].all()
        assert not est.action_identifiable[pit, :4].any()
        assert tile_capability(est, scenario.tile_map.n_tile_types)[pit] == -1
