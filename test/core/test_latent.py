"""Pose-only transitions (irld_ros.core.estimators.latent): the intended action marginalised,
P(s'|s) = sum_a pi(a|s) T(s'|s,a), with its exact gradient through the soft Bellman fixed point."""

from __future__ import annotations

import numpy as np
import pytest
from objective_checks import assert_gradient_matches_central_differences

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import UNOBSERVED_ACTION, Transitions
from irld_ros.core.errors import DemonstrationError
from irld_ros.core.estimators.base import IRLDProblem, SufficientStats
from irld_ros.core.estimators.latent import LatentEDObjective, LatentStats, sufficient_stats
from irld_ros.core.estimators.methods import make_estimator
from irld_ros.core.metrics import tile_tv
from irld_ros.core.scenarios import PersonModel


def _hide(data: Transitions, every: int = 1) -> Transitions:
    a = data.a.copy()
    a[::every] = UNOBSERVED_ACTION
    return Transitions(data.s, a, data.s_next, data.episode, data.weight)


@pytest.fixture(scope="module")
def scenario():
    return PersonModel(map="designed", demos=20, length=10).scenario(0)


@pytest.mark.parametrize("backup", ["lse", "boltzmann"])
def test_the_gradient_of_the_marginal_likelihood_is_exact(scenario, backup):
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(backup=backup, vi_tol=1e-12))
    objective = LatentEDObjective(problem, LatentStats.from_transitions(scenario.tile_map, _hide(scenario.simulation.transitions, 2)))
    theta = np.random.default_rng(1).normal(size=(scenario.tile_map.n_tile_types, 5, 5))
    out = objective(theta)
    assert_gradient_matches_central_differences(objective, theta, out)


def test_the_marginal_is_the_sum_over_actions_of_the_observed_likelihoods(scenario):
    """With one transition, P(s'|s) = sum_a exp(log pi(a|s) + log T(s'|s,a))."""
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig())
    d = scenario.simulation.transitions
    one = Transitions(d.s[:1], [UNOBSERVED_ACTION], d.s_next[:1], [0])
    theta = np.random.default_rng(2).normal(size=(scenario.tile_map.n_tile_types, 5, 5))
    marginal = LatentEDObjective(problem, LatentStats.from_transitions(scenario.tile_map, one))(theta, need_grad=False).terms
    joint = []
    for a in range(5):
        stats = SufficientStats.from_transitions(scenario.tile_map, Transitions(d.s[:1], [a], d.s_next[:1], [0]))
        terms = LatentEDObjective(problem, LatentStats.from_transitions(scenario.tile_map, Transitions(d.s[:1], [a], d.s_next[:1], [0])))(
            theta, need_grad=False
        ).terms
        assert stats.n_transitions == 1
        joint.append(terms["action"] + terms["transition"])
    assert marginal["action"] == 0.0
    assert marginal["transition"] == pytest.approx(float(np.logaddexp.reduce(joint)), rel=1e-9)


def test_a_pose_only_fit_finds_the_pit(scenario):
    person = PersonModel(map="designed", demos=50)
    sc = person.scenario(0)
    problem = IRLDProblem.create(sc.tile_map, EstimatorConfig(beta=person.beta, gamma=person.gamma, backup=person.backup))
    estimate = make_estimator("ed").fit(problem, _hide(sc.simulation.transitions))
    error = dict(zip(sc.tile_map.tile_names, tile_tv(estimate.probs, sc.true_probs)))
    assert error["pit"] <= 0.10 and error["land"] <= 0.10


def test_only_ed_takes_unobserved_actions(scenario):
    data = _hide(scenario.simulation.transitions, 3)
    assert isinstance(sufficient_stats(scenario.tile_map, data), LatentStats)
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(method="mle"))
    with pytest.raises(DemonstrationError, match=r"transition 0: the action is not observed \(-1\); only the ed method"):
        make_estimator("mle").fit(problem, data)


def test_the_laplace_step_uses_the_marginal_likelihoods_information(scenario):
    """The fit's observed information is -d2J/dtheta2 of the marginal, not of the observed-action terms alone."""
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(estimate_beta=False, estimate_gamma=False))
    data = _hide(scenario.simulation.transitions, 2)
    estimate = make_estimator("ed").fit(problem, data)
    objective = LatentEDObjective(problem, LatentStats.from_transitions(scenario.tile_map, data))
    H = objective.neg_hessian(estimate.theta)
    assert np.allclose(estimate.extra["neg_hessian"], H, atol=1e-3 * np.abs(H).max())
