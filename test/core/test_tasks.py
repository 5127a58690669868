"""Per-episode tasks: the likelihood of episodes toward different goals on one map."""

from __future__ import annotations

import numpy as np
import pytest
from objective_checks import assert_gradient_matches_central_differences

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import UNOBSERVED_ACTION, Transitions, simulate_demos
from irld_ros.core.dynamics import outcome_probs, true_dynamics
from irld_ros.core.errors import DemonstrationError, MapError
from irld_ros.core.estimators.base import IRLDProblem, SufficientStats
from irld_ros.core.estimators.latent import make_objective, sufficient_stats
from irld_ros.core.estimators.methods import make_estimator
from irld_ros.core.estimators.pooling import pooling_log_prior
from irld_ros.core.maps.grid_yaml import parse_map
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.tasks import goal_task_rewards, split_tasks, task_union_map

GOALS = [(3, 3, 10.0), (0, 3, 10.0), (3, 0, 10.0)]


@pytest.fixture(scope="module")
def designed():
    tile_map = designed_map()
    probs = true_dynamics(tile_map)
    rewards = goal_task_rewards(tile_map, GOALS)
    sim = simulate_demos(
        tile_map,
        probs,
        beta=5.0,
        gamma=0.9,
        n_demos=18,
        length=10,
        rng=np.random.default_rng(3),
        task_rewards=rewards,
        reject_tile_types=("pit",),
    )
    return tile_map, probs, rewards, sim


def test_simulated_episodes_carry_their_task_and_follow_its_policy(designed):
    tile_map, _, rewards, sim = designed
    data = sim.transitions
    assert set(np.unique(data.task)) == {0, 1, 2}
    for ep in np.unique(data.episode):
        assert np.unique(data.task[data.episode == ep]).size == 1
    assert sim.pi.shape == (3 * tile_map.n_states, 5)
    union = task_union_map(tile_map, rewards)
    truth = IRLDProblem.create(union).solve(designed[1])
    assert np.allclose(split_tasks(union, truth.pi), sim.pi.reshape(3, tile_map.n_states, 5), atol=1e-8)


def test_a_one_task_union_fits_exactly_like_the_map():
    tile_map = designed_map()
    sim = simulate_demos(tile_map, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=10, length=10, rng=np.random.default_rng(0))
    plain = make_estimator("ed").fit(IRLDProblem.create(tile_map), sim.transitions)
    union = make_estimator("ed").fit(IRLDProblem.create(task_union_map(tile_map, tile_map.reward_of_state[None])), sim.transitions)
    assert np.array_equal(plain.theta, union.theta)
    assert np.array_equal(plain.prob_std, union.prob_std)
    assert plain.log_likelihood == union.log_likelihood


def test_copies_of_one_reward_map_give_its_episodes_and_its_likelihood():
    tile_map = designed_map()
    probs = true_dynamics(tile_map)
    kw = dict(beta=5.0, gamma=0.9, n_demos=20, length=10, reject_tile_types=("pit",))
    one = simulate_demos(tile_map, probs, rng=np.random.default_rng(4), **kw).transitions
    copies = np.repeat(tile_map.reward_of_state[None], 3, axis=0)
    three = simulate_demos(tile_map, probs, rng=np.random.default_rng(4), task_rewards=copies, **kw).transitions
    for k in ("s", "a", "s_next", "episode"):  # the task draws do not move the episodes' draws
        np.testing.assert_array_equal(getattr(three, k), getattr(one, k))
    assert set(np.unique(three.task)) == {0, 1, 2}
    union = task_union_map(tile_map, copies)
    theta = np.random.default_rng(2).normal(size=(tile_map.n_tile_types, 5, 5))
    J_one = make_objective(IRLDProblem.create(tile_map), sufficient_stats(tile_map, one))(theta)
    J_three = make_objective(IRLDProblem.create(union), sufficient_stats(union, three))(theta)
    assert J_three.value == pytest.approx(J_one.value, rel=1e-12)
    np.testing.assert_allclose(J_three.grad_theta, J_one.grad_theta, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("hidden", [False, True])
def test_the_gradient_with_three_tasks_is_exact(designed, hidden):
    tile_map, _, rewards, sim = designed
    data = sim.transitions
    if hidden:
        a = data.a.copy()
        a[::3] = UNOBSERVED_ACTION
        data = Transitions(data.s, a, data.s_next, data.episode, data.weight, data.task)
    union = task_union_map(tile_map, rewards)
    problem = IRLDProblem.create(union, EstimatorConfig(vi_tol=1e-12))
    objective = make_objective(problem, sufficient_stats(union, data))
    theta = np.random.default_rng(1).normal(size=(tile_map.n_tile_types, 5, 5))
    out = objective(theta)
    assert_gradient_matches_central_differences(objective, theta, out)


def test_the_likelihood_sums_each_tasks_episodes_under_its_own_policy(designed):
    tile_map, _, rewards, sim = designed
    data = sim.transitions
    union = task_union_map(tile_map, rewards)
    theta = np.random.default_rng(2).normal(size=(tile_map.n_tile_types, 5, 5))
    config = EstimatorConfig(vi_tol=1e-12)
    joint = make_objective(IRLDProblem.create(union, config), sufficient_stats(union, data))(theta)
    action = transition = 0.0
    grad = np.zeros_like(theta)
    for t in range(3):
        keep = data.task == t
        part = Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep], data.weight[keep])
        single = task_union_map(tile_map, rewards[t][None])
        out = make_objective(IRLDProblem.create(single, config), sufficient_stats(single, part))(theta)
        action += out.terms["action"]
        transition += out.terms["transition"]
        grad += out.grad_theta
    assert joint.terms["action"] == pytest.approx(action, rel=1e-10)
    assert joint.terms["transition"] == pytest.approx(transition, rel=1e-12)
    # the prior is counted once: each single-task gradient holds it
    g_prior = (
        IRLDProblem.create(tile_map, config).prior.grad_logits(outcome_probs(theta)) + pooling_log_prior(theta, config.pooling_strength)[1]
    )
    assert np.allclose(joint.grad_theta, grad - 2 * g_prior, atol=1e-6)


def _two_goal_map():
    """5 x 12 without wrap: starts and goal A on the left (land), goal B at (2, 9) in
    the mud that fills columns 7-11."""
    rows = ["LLLLLLLMMMMM"] * 5
    return parse_map(
        {
            "tiles": rows,
            "legend": {"L": "land", "M": "mud"},
            "goals": [{"cell": [2, 1], "reward": 10}],
            "starts": [[r, c] for r in range(5) for c in range(3)],
            "wrap": False,
            "dynamics": {"land": {"slip": 0.2}, "mud": {"slip": 0.6}},
        },
        source="two goals",
    )


def test_a_goal_that_identifies_a_tile_type_lets_the_pooled_fit_identify_its_actions():
    tile_map = _two_goal_map()
    probs = true_dynamics(tile_map)
    rewards = np.zeros((2, 5, 12))
    rewards[0, 2, 1] = rewards[1, 2, 9] = 10.0
    mud = tile_map.tile_names.index("mud")
    rng = np.random.default_rng(5)
    kw = dict(beta=5.0, gamma=0.9, n_demos=60, length=16)  # 30 episodes per goal: the error bound holds for every seed 0-19
    left = simulate_demos(tile_map, probs, rng=rng, task_rewards=rewards[:1], **kw).transitions
    both = simulate_demos(tile_map, probs, rng=rng, task_rewards=rewards, **kw).transitions
    union = task_union_map(tile_map, rewards)
    fit_left = make_estimator("ed").fit(IRLDProblem.create(task_union_map(tile_map, rewards[:1])), left)
    fit_both = make_estimator("ed").fit(IRLDProblem.create(union), both)
    assert not SufficientStats.from_transitions(task_union_map(tile_map, rewards[:1]), left).observed[mud]
    assert not fit_left.action_identifiable[mud].any()
    # goal B's route takes mud's "right" and "down" 30-140 times; a move taken under 10 times
    # is bounded by its counts (uncertainty.count_floor), whatever the choices say
    assert fit_both.action_identifiable[mud][[1, 2]].all()
    tv = np.abs(fit_both.probs[mud] - probs[mud]).sum(axis=1) / 2
    assert tv.max() < 0.25 and (tv[fit_both.action_identifiable[mud]] < 0.2).all()  # total variation per action


def test_a_task_the_map_does_not_have_is_one_clear_error(designed):
    tile_map, _, rewards, sim = designed
    d = sim.transitions
    data = Transitions(d.s, d.a, d.s_next, d.episode, d.weight, np.where(d.episode == d.episode[0], 2, 0))  # the first episode's task is 2
    with pytest.raises(DemonstrationError, match="transition 0: task 2 is out of range; the map has one task"):
        SufficientStats.from_transitions(tile_map, data)
    with pytest.raises(DemonstrationError, match=r"transition 0: task 2 is out of range; the map has 2 tasks \(0..1\)"):
        SufficientStats.from_transitions(task_union_map(tile_map, rewards[:2]), data)
    with pytest.raises(MapError, match="outside the 7 x 7 map"):
        goal_task_rewards(tile_map, [(7, 0, 1.0)])
    with pytest.raises(MapError, match="task reward maps must be"):
        task_union_map(tile_map, np.zeros((2, 5)))
