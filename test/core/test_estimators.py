"""MLE / ED / SERD through the one interface, against ground truth."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import Transitions, simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.estimators import IRLDProblem, SufficientStats, make_estimator
from irld_ros.core.estimators.ed import keep_prior_where_uninformed
from irld_ros.core.maps.grid_yaml import parse_map
from irld_ros.core.maps.thesis import designed_map, random_tile_map, unreachable_map
from irld_ros.core.metrics import dynamics_error, policy_kl, prior_shift, q_error, tv_distance
from irld_ros.core.scenarios import PersonModel


@pytest.fixture(scope="module")
def fits(designed):
    tile_map, probs, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    return {m: make_estimator(m).fit(problem, data) for m in ("mle", "ed", "serd")}


def test_mle_returns_the_prior_for_unvisited_tile_types(designed, fits):
    tile_map, probs, data = designed
    mle = fits["mle"]
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    np.testing.assert_allclose(mle.probs[1], problem.prior.mean[1], atol=1e-6)
    observed = SufficientStats.from_transitions(tile_map, data).observed
    assert dynamics_error(mle.probs, probs, observed)["unobserved"] >= 0.5
    assert not mle.identifiable[1] and mle.identifiable[0]


def test_mle_is_the_closed_form_count_estimate(designed):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig(prior_strength=2.0))
    est = make_estimator("mle").fit(problem, data)
    land = data.a[tile_map.tile_of_state[data.s] == 0]
    succ = tile_map.tile_of_state  # noqa: F841 - documents that all states are land here
    a = 0
    sel = (tile_map.tile_of_state[data.s] == 0) & (data.a == a)
    from irld_ros.core.gridworld import successors

    outcome = np.argmax(successors(tile_map)[data.s[sel]] == data.s_next[sel, None], axis=1)
    counts = np.bincount(outcome, minlength=5) + 2.0 * problem.prior.mean[0, a]
    np.testing.assert_allclose(est.probs[0, a], counts / counts.sum(), atol=1e-6)
    assert land.size > 0


def test_ed_learns_the_unobserved_pits(designed, fits):
    tile_map, probs, data = designed
    observed = SufficientStats.from_transitions(tile_map, data).observed
    ed = fits["ed"]
    err = dynamics_error(ed.probs, probs, observed)
    assert err["unobserved"] <= 0.10
    assert err["observed"] <= 0.05
    assert ed.identifiable.all()
    # ED is closer to the truth than the MLE in Q and policy
    truth = IRLDProblem.create(tile_map, EstimatorConfig()).solve(probs)
    assert q_error(ed.Q, truth.Q) < q_error(fits["mle"].Q, truth.Q)
    assert policy_kl(truth.pi, ed.pi) < policy_kl(truth.pi, fits["mle"].pi)


def test_estimate_carries_everything_callers_need(fits):
    ed = fits["ed"]
    assert set(ed.log_likelihood) >= {"action", "transition", "prior", "total"}
    assert ed.log_likelihood["total"] == pytest.approx(
        ed.log_likelihood["action"] + ed.log_likelihood["transition"] + ed.log_likelihood["prior"]
    )
    assert ed.probs.shape == ed.prob_std.shape == (2, 5, 5)
    assert np.all(np.isfinite(ed.prob_std)) and np.all(ed.prob_std >= 0)
    assert ed.iterations > 0 and ed.wall_time_s > 0
    d = ed.to_dict()
    assert d["identifiable"] == {"land": True, "pit": True}


def test_serd_explains_avoidance_by_lowering_the_centre_reward(designed, fits):
    tile_map, probs, _ = designed
    serd = fits["serd"]
    R = serd.reward.reshape(tile_map.shape)
    corners = np.mean([R[0, 0], R[0, 6], R[6, 0], R[6, 6]])
    assert R[3, 3] < corners
    at_truth = IRLDProblem.create(tile_map, EstimatorConfig())  # the person's beta and gamma (ED's Q is at its own estimates)
    truth = at_truth.solve(probs)
    assert q_error(serd.Q, truth.Q) > q_error(at_truth.solve(fits["ed"].probs).Q, truth.Q)
    # the same statistical stopping rule as ED (whitened gradient), reached well within max_iter
    assert serd.converged and serd.iterations < EstimatorConfig().max_iter


def test_ed_warm_start_reaches_the_same_estimate_faster(designed, fits):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    again = make_estimator("ed").fit(problem, data, warm_start=fits["ed"])
    assert again.iterations < fits["ed"].iterations
    assert np.max(tv_distance(again.probs, fits["ed"].probs)) < 0.02


def test_ed_warm_start_carries_the_adjoint_and_its_solves_start_from_it():
    """A warm fit's adjoint solves start at the last fit's nu (``extra["adjoint_nu"]``): the
    same estimate in fewer Krylov iterations than the same warm fit started from 0 (a map
    above planning.DENSE_MAX_STATES, where the systems are solved by BiCGSTAB)."""
    tile_map = random_tile_map(np.random.default_rng(3), shape=(16, 16), n_goals=3, n_starts=10, wrap=False)
    sim = simulate_demos(tile_map, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=40, length=20, rng=np.random.default_rng(4))
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    d = sim.transitions
    early = d.episode < 39
    first = make_estimator("ed").fit(problem, Transitions(d.s[early], d.a[early], d.s_next[early], d.episode[early]))
    assert first.extra["adjoint_nu"].shape == (tile_map.n_states,)
    bare = copy.copy(first)
    bare.extra = {k: v for k, v in first.extra.items() if k != "adjoint_nu"}
    carried = make_estimator("ed").fit(problem, d, warm_start=first)
    fresh = make_estimator("ed").fit(problem, d, warm_start=bare)
    assert 0 < carried.extra["krylov_iterations"] < fresh.extra["krylov_iterations"]
    assert carried.iterations == fresh.iterations
    np.testing.assert_allclose(carried.probs, fresh.probs, rtol=0, atol=1e-7)


def test_ed_leaves_unreachable_dynamics_at_the_prior():
    tile_map = unreachable_map()
    probs = true_dynamics(tile_map)
    sim = simulate_demos(
        tile_map, probs, beta=5.0, gamma=0.9, n_demos=30, length=15, rng=np.random.default_rng(0), reject_tile_types=("pit",)
    )
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    ed = make_estimator("ed").fit(problem, sim.transitions)
    observed = SufficientStats.from_transitions(tile_map, sim.transitions).observed
    assert prior_shift(ed.probs, problem.prior.mean, observed)["unobserved"] <= 0.02
    assert not ed.identifiable[1] and not ed.action_identifiable[1].any()
    assert ed.action_identifiable[0, [0, 2, 3, 4]].all()  # land's rarely pressed "right" is the one move with std > identifiable_std


def test_ed_keeps_the_prior_where_the_data_are_silent_even_when_an_alternative_start_wins():
    # unreachable map, the thesis table's seed 5: the "random outcomes" start wins by 0.07 nats of
    # stopping noise elsewhere, and without the rule the pit kept 0.07 TV of that start (gamma given:
    # with it estimated the prior-mean start wins on this seed)
    scenario = PersonModel(map="unreachable", slip=0.2, beta=5.0, gamma=0.9, backup="lse", demos=50, length=15).scenario(5)
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(estimate_gamma=False))
    ed = make_estimator("ed").fit(problem, scenario.simulation.transitions)
    observed = SufficientStats.from_transitions(scenario.tile_map, scenario.simulation.transitions).observed
    assert int(np.argmax(ed.extra["start_values"])) != 0
    assert ed.extra["prior_kept"] == ["pit"]
    assert prior_shift(ed.probs, problem.prior.mean, observed)["unobserved"] < 1e-6


def test_an_avoided_pit_keeps_its_fit_and_is_not_set_back_to_the_prior(fits):
    assert fits["ed"].extra["prior_kept"] == []
    assert fits["ed"].probs[1, :4, 4].min() > 0.9  # the designed map's pits stay traps


def test_keep_prior_where_uninformed_resets_only_what_the_value_ignores():
    prior = np.zeros((2, 5, 5))
    theta = np.ones((2, 5, 5))
    theta[:, :, 0] = 3.0

    def value(t):  # tile type 0 is informed (its fit is the optimum), tile type 1 only through a flat prior
        return -float(np.sum((t[0] - theta[0]) ** 2)) - 1e-3 * float(np.sum((t[1] - t[1].mean(axis=-1, keepdims=True)) ** 2))

    reset, kept = keep_prior_where_uninformed(value, theta, prior, np.array([True, True]))
    assert kept == [1]
    np.testing.assert_array_equal(reset[0], theta[0])
    np.testing.assert_array_equal(reset[1], prior[1])
    assert keep_prior_where_uninformed(value, theta, prior, np.array([True, False]))[1] == []


def test_walls_merge_outcomes_into_one_transition_probability():
    # a 1 x 3 corridor with walls: "up" from any cell can only stay, so T(s|s, up) = p(up) + p(down) + p(stay)
    tile_map = parse_map({"tiles": ["LLL"], "legend": {"L": "land"}, "rewards": [[0, 0, 1]], "starts": [[0, 0]], "wrap": False})
    data = Transitions(s=[0, 0, 1], a=[0, 1, 1], s_next=[0, 1, 2], episode=[0, 0, 0])
    problem = IRLDProblem.create(tile_map, EstimatorConfig(prior_strength=1.0))
    stats = SufficientStats.from_transitions(tile_map, data)
    row = (stats.group_k == 0) & (stats.group_a == 0)
    # from cell 0 up, down (walls) and left (the edge) all stay: three outcomes explain s -> s
    np.testing.assert_array_equal(stats.group_mask[row][0], [True, False, True, True, True])
    est = make_estimator("mle").fit(problem, data)
    assert np.isfinite(est.log_likelihood["transition"])


@pytest.mark.parametrize("backup", ["boltzmann", "mellowmax"])
def test_ed_learns_the_pits_with_every_backup(backup):
    # the person and the estimator share the backup; Boltzmann (2.3) fits start from the LSE optimum
    tile_map = designed_map()
    probs = true_dynamics(tile_map)
    sim = simulate_demos(
        tile_map, probs, beta=5.0, gamma=0.9, backup=backup, n_demos=50, length=15, rng=np.random.default_rng(0), reject_tile_types=("pit",)
    )
    est = make_estimator("ed").fit(IRLDProblem.create(tile_map, EstimatorConfig(backup=backup)), sim.transitions)
    observed = SufficientStats.from_transitions(tile_map, sim.transitions).observed
    err = dynamics_error(est.probs, probs, observed)
    assert err["observed"] <= 0.05 and err["unobserved"] <= 0.10, err
    assert est.converged


def test_ed_multi_start_escapes_an_optimum_the_prior_start_stalls_in():
    """Random map 100, cross-validation fold 2, prior strength 0.3: from the nominal prior mean
    L-BFGS stops about 12 nats of J below the optimum reached from uniform pit outcomes."""
    from irld_ros.core.estimators.selection import episode_folds, with_weights
    from irld_ros.core.scenarios import PersonModel

    scenario = PersonModel(map="random").scenario(100)
    data = scenario.simulation.transitions
    train = with_weights(data, episode_folds(data.episode, 5, np.random.default_rng(100)) != 2)
    fixed = {
        "prior_strength": 0.3,
        "estimate_beta": False,
        "estimate_gamma": False,
        "pooling_strength": 0.0,
    }  # J at the given beta and gamma, unpooled
    single = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(**fixed, multi_start=False)), train)
    multi = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(**fixed)), train)
    assert len(single.extra["start_values"]) == 1 and len(multi.extra["start_values"]) == 3
    assert multi.log_likelihood["total"] > single.log_likelihood["total"] + 5.0
    assert multi.log_likelihood["total"] == pytest.approx(max(multi.extra["start_values"]))
    pit = scenario.tile_map.tile_names.index("pit")
    assert tv_distance(multi.probs, scenario.true_probs)[pit].mean() < tv_distance(single.probs, scenario.true_probs)[pit].mean()


def test_ed_warm_fits_re_explore_only_when_the_data_doubled(designed, fits):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    assert len(fits["ed"].extra["start_values"]) == 3  # the pits are unobserved: prior mean, random, blocked
    assert len(make_estimator("ed").fit(problem, data, warm_start=fits["ed"]).extra["start_values"]) == 1
    half = data.episode < 25
    first = make_estimator("ed").fit(problem, Transitions(data.s[half], data.a[half], data.s_next[half], data.episode[half]))
    assert 2 * first.extra["explored_at_transitions"] == len(data)
    again = make_estimator("ed").fit(problem, data, warm_start=first)
    assert len(again.extra["start_values"]) == 3 and again.extra["explored_at_transitions"] == len(data)
    seen = Transitions(s=[16], a=[4], s_next=[16], episode=[999])  # 16 = (2, 2): a pit of the ring
    assert tile_map.tile_of_state[16] == 1
    assert len(make_estimator("ed").fit(problem, Transitions.concatenate([data, seen])).extra["start_values"]) == 1
