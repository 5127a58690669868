"""Goals known only as candidates: each episode's task marginalised over the map's tasks."""

from __future__ import annotations

import numpy as np
import pytest
from objective_checks import assert_gradient_matches_central_differences
from scipy.special import logsumexp

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import UNOBSERVED_ACTION, Transitions
from irld_ros.core.errors import DemonstrationError
from irld_ros.core.estimators.base import IRLDProblem
from irld_ros.core.estimators.candidates import CandidateEDObjective, CandidateStats, goal_posterior
from irld_ros.core.estimators.latent import make_objective, sufficient_stats
from irld_ros.core.estimators.methods import make_estimator
from irld_ros.core.scenarios import PersonModel
from irld_ros.core.tasks import UNKNOWN_TASK, parse_goals

GOALS = parse_goals("3,3;0,3;3,0")


@pytest.fixture(scope="module")
def scenario():
    return PersonModel(map="designed", demos=30, length=10).scenario(0, GOALS)  # 10 per goal: the error bound held for seeds 0-9


def _hide(data: Transitions, every: int = 1) -> Transitions:
    task = data.task.copy()
    task[np.isin(data.episode, np.unique(data.episode)[::every])] = UNKNOWN_TASK
    return Transitions(data.s, data.a, data.s_next, data.episode, data.weight, task)


@pytest.mark.parametrize("backup", ["lse", "boltzmann"])
def test_the_gradient_of_the_task_marginal_is_exact(scenario, backup):
    union = scenario.tile_map
    problem = IRLDProblem.create(union, EstimatorConfig(backup=backup, vi_tol=1e-12))
    objective = make_objective(problem, sufficient_stats(union, _hide(scenario.simulation.transitions, 2)))
    assert isinstance(objective, CandidateEDObjective)
    theta = np.random.default_rng(1).normal(size=(union.n_tile_types, 5, 5))
    out = objective(theta)
    assert out.value == pytest.approx(objective(theta, need_grad=False, update_warm_start=False).value, rel=1e-12)
    assert_gradient_matches_central_differences(objective, theta, out)


def test_the_marginal_is_the_log_mean_over_candidates_of_the_known_task_likelihoods(scenario):
    union, data = scenario.tile_map, scenario.simulation.transitions
    episode = data.episode == 0
    one = Transitions(data.s[episode], data.a[episode], data.s_next[episode], data.episode[episode], data.weight[episode])
    theta = np.random.default_rng(2).normal(size=(union.n_tile_types, 5, 5))
    problem = IRLDProblem.create(union, EstimatorConfig(vi_tol=1e-12))
    known = []
    for g in range(3):
        part = Transitions(one.s, one.a, one.s_next, one.episode, one.weight, np.full(len(one), g))
        known.append(make_objective(problem, sufficient_stats(union, part))(theta, need_grad=False).value)
    hidden = Transitions(one.s, one.a, one.s_next, one.episode, one.weight, np.full(len(one), UNKNOWN_TASK))
    marginal = make_objective(problem, sufficient_stats(union, hidden))(theta, need_grad=False).value
    assert marginal == pytest.approx(logsumexp(known) - np.log(3), rel=1e-12)


def test_the_posterior_finds_the_true_goal_and_the_fit_matches_the_known_goal_fit(scenario):
    union, data = scenario.tile_map, scenario.simulation.transitions
    hidden = _hide(data)
    known_fit = make_estimator("ed").fit(IRLDProblem.create(union), data)
    hidden_fit = make_estimator("ed").fit(IRLDProblem.create(union), hidden)
    ids, W = goal_posterior(union, hidden, hidden_fit)
    truth = np.array([data.task[data.episode == e][0] for e in ids])
    assert np.allclose(W.sum(axis=1), 1.0)
    assert np.mean(W[np.arange(ids.size), truth] >= 0.9) >= 0.9
    pit = union.tile_names.index("pit")
    err = [np.abs(f.probs[pit] - scenario.true_probs[pit]).sum(axis=1).mean() / 2 for f in (known_fit, hidden_fit)]
    assert err[1] <= 1.5 * err[0] + 0.01


def test_unknown_tasks_that_cannot_be_marginalised_are_one_clear_error(scenario):
    union, data = scenario.tile_map, scenario.simulation.transitions
    hidden = _hide(data)
    with pytest.raises(DemonstrationError, match="the task is unknown .-1. but the map has no candidate tasks"):
        CandidateStats.from_transitions(union.base(), hidden)
    a = hidden.a.copy()
    a[3] = UNOBSERVED_ACTION
    with pytest.raises(DemonstrationError, match="transition 3: the task is unknown, so the action must be observed"):
        sufficient_stats(union, Transitions(hidden.s, a, hidden.s_next, hidden.episode, hidden.weight, hidden.task))
    task = data.task.copy()
    task[0] = UNKNOWN_TASK
    with pytest.raises(DemonstrationError, match="episode 0: the task is unknown in some of its steps only"):
        sufficient_stats(union, Transitions(data.s, data.a, data.s_next, data.episode, data.weight, task))


def test_each_episode_is_marginalised_over_its_own_candidate_set(scenario):
    from dataclasses import replace

    from irld_ros.core.tasks import candidate_task

    union = replace(scenario.tile_map, candidate_sets=((0, 1), (1, 2)))
    data = scenario.simulation.transitions
    episode = data.episode == 0
    one = Transitions(data.s[episode], data.a[episode], data.s_next[episode], data.episode[episode], data.weight[episode])
    theta = np.random.default_rng(3).normal(size=(union.n_tile_types, 5, 5))
    problem = IRLDProblem.create(union, EstimatorConfig(vi_tol=1e-12))
    known = [
        make_objective(
            problem, sufficient_stats(union, Transitions(one.s, one.a, one.s_next, one.episode, one.weight, np.full(len(one), g)))
        )(theta, need_grad=False).value
        for g in range(3)
    ]
    for k, members in enumerate(union.candidate_sets):
        hidden = Transitions(one.s, one.a, one.s_next, one.episode, one.weight, np.full(len(one), candidate_task(k)))
        value = make_objective(problem, sufficient_stats(union, hidden))(theta, need_grad=False).value
        assert value == pytest.approx(logsumexp([known[g] for g in members]) - np.log(2), rel=1e-12)
    # two episodes of the two sets: the exact gradient, and no posterior outside an episode's set
    task = np.where(data.episode == 0, candidate_task(0), np.where(data.episode == 1, candidate_task(1), data.task))
    mixed = Transitions(data.s, data.a, data.s_next, data.episode, data.weight, task)
    objective = make_objective(problem, sufficient_stats(union, mixed))
    out = objective(theta)
    assert_gradient_matches_central_differences(objective, theta, out)
    estimate = make_estimator("ed").fit(problem, mixed)
    ids, W = goal_posterior(union, mixed, estimate)
    assert ids.tolist() == [0, 1] and W[0, 2] == 0.0 and W[1, 0] == 0.0
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    with pytest.raises(DemonstrationError, match="name no one candidate set"):
        sufficient_stats(union, Transitions(one.s, one.a, one.s_next, one.episode, one.weight, np.full(len(one), candidate_task(2))))
