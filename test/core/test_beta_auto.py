"""beta: auto (``estimate_beta``): the exact dJ/dbeta through the soft Bellman fixed point,
and a joint fit that recovers a person's rationality with its own uncertainty."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.estimators import IRLDProblem, SufficientStats, make_estimator
from irld_ros.core.estimators.objective import EDObjective
from irld_ros.core.metrics import dynamics_error
from irld_ros.core.planning import BACKUPS
from irld_ros.core.scenarios import PersonModel


@pytest.mark.parametrize("backup", BACKUPS)
@pytest.mark.parametrize("beta", [0.7, 2.0, 8.0])
def test_dj_dbeta_matches_central_differences(backup, beta):
    scenario = PersonModel(map="designed", demos=8).scenario(3)
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(backup=backup, vi_tol=1e-12))
    stats = SufficientStats.from_transitions(scenario.tile_map, scenario.simulation.transitions)
    theta = np.random.default_rng(1).normal(size=(scenario.tile_map.n_tile_types, 5, 5))
    objective = EDObjective(problem, stats)
    exact = objective(theta, beta=beta).grad_beta
    h = 1e-5 * beta
    numeric = (objective(theta, beta=beta + h, need_grad=False).value - objective(theta, beta=beta - h, need_grad=False).value) / (2 * h)
    assert exact == pytest.approx(numeric, rel=1e-6, abs=1e-6)


def test_the_configured_beta_is_the_one_an_evaluation_without_beta_uses(problem, designed):
    _, _, data = designed
    stats = SufficientStats.from_transitions(problem.tile_map, data)
    theta = np.random.default_rng(0).normal(size=(problem.tile_map.n_tile_types, 5, 5))
    objective = EDObjective(problem, stats)
    assert objective(theta).value == pytest.approx(objective(theta, beta=problem.config.beta).value, rel=1e-9)
    assert objective(theta).value != objective(theta, beta=2 * problem.config.beta).value


@pytest.mark.parametrize("true_beta", [2.0, 10.0])
def test_estimate_beta_recovers_a_misspecified_person_on_the_designed_map(true_beta):
    scenario = PersonModel(map="designed", demos=50, beta=true_beta).scenario(1)
    data = scenario.simulation.transitions
    observed = SufficientStats.from_transitions(scenario.tile_map, data).observed
    fixed = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(beta=5.0, estimate_beta=False)), data)
    auto = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(beta=5.0, estimate_beta=True)), data)
    assert auto.beta == pytest.approx(true_beta, rel=0.3)
    assert np.isfinite(auto.beta_std) and 0 < auto.beta_std < auto.beta
    assert abs(auto.beta - true_beta) < 3 * auto.beta_std
    assert (
        dynamics_error(auto.probs, scenario.true_probs, observed)["observed"]
        < dynamics_error(fixed.probs, scenario.true_probs, observed)["observed"]
    )
    assert np.isnan(fixed.beta_std) and fixed.beta == 5.0
    d = auto.to_dict()
    assert d["beta"] == auto.beta and d["beta_std"] == auto.beta_std
    # the induced policy is the one under the estimated beta and gamma
    np.testing.assert_allclose(
        auto.pi, IRLDProblem.create(scenario.tile_map, EstimatorConfig(beta=auto.beta, gamma=auto.gamma)).solve(auto.probs).pi, atol=1e-6
    )


def test_a_warm_started_auto_fit_starts_from_the_previous_beta():
    scenario = PersonModel(map="designed", demos=30, beta=2.0).scenario(2)
    data = scenario.simulation.transitions
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(estimate_beta=True))
    first = make_estimator("ed").fit(problem, data)
    again = make_estimator("ed").fit(problem, data, warm_start=first)
    assert again.beta == pytest.approx(first.beta, rel=0.02)
    assert again.iterations <= first.iterations


def test_beta_is_estimated_by_default_and_only_ed_estimates_it():
    assert EstimatorConfig().estimate_beta
    scenario = PersonModel(map="designed", demos=20, beta=2.0).scenario(0)
    data = scenario.simulation.transitions
    given = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(estimate_beta=False)), data)
    assert given.beta == 5.0 and np.isnan(given.beta_std)
    estimated = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig()), data)
    assert estimated.beta != 5.0 and np.isfinite(estimated.beta_std)
    mle = make_estimator("mle").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(method="mle", estimate_beta=True)), data)
    assert mle.beta == 5.0 and np.isnan(mle.beta_std)


def test_a_cold_fit_on_little_data_escapes_the_nearly_random_person_optimum():
    # random map, seed 0, its first 10 episodes: every joint start slid to beta ~0.8, J 6.5 nats
    # below the optimum at beta ~18 that fitting theta at the configured beta first reaches
    from irld_ros.core.demos import Transitions

    scenario = PersonModel(map="random").scenario(0)
    data = scenario.simulation.transitions
    keep = data.episode < np.unique(data.episode)[10]
    first = Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep], data.weight[keep])
    est = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig()), first)
    values = est.extra["start_values"]
    assert len(values) == 4 and int(np.argmax(values)) == 3  # the three starts, then the restart, which wins
    assert values[3] > max(values[:3]) + 5.0
    assert est.beta > 5.0


def test_a_person_who_is_nearly_random_keeps_the_low_beta():
    scenario = PersonModel(map="designed", demos=50, beta=0.5).scenario(2)
    est = make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig()), scenario.simulation.transitions)
    assert len(est.extra["start_values"]) == 4  # the restart at the configured beta was tried and lost
    assert est.beta == pytest.approx(0.5, rel=0.3)


@pytest.mark.parametrize("backup", BACKUPS)
@pytest.mark.parametrize("gamma", [0.8, 0.93])
def test_dj_dgamma_matches_central_differences(backup, gamma):
    scenario = PersonModel(map="designed", demos=8).scenario(3)
    problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(backup=backup, vi_tol=1e-12))
    stats = SufficientStats.from_transitions(scenario.tile_map, scenario.simulation.transitions)
    theta = np.random.default_rng(1).normal(size=(scenario.tile_map.n_tile_types, 5, 5))
    objective = EDObjective(problem, stats)
    exact = objective(theta, gamma=gamma, beta=3.0).grad_gamma
    h = 1e-5
    plus = objective(theta, gamma=gamma + h, beta=3.0, need_grad=False).value
    minus = objective(theta, gamma=gamma - h, beta=3.0, need_grad=False).value
    assert exact == pytest.approx((plus - minus) / (2 * h), rel=1e-5, abs=1e-5)
    assert objective(theta).value == pytest.approx(objective(theta, gamma=problem.config.gamma).value, rel=1e-12)


def test_estimate_gamma_recovers_a_far_sighted_person_and_drops_the_claim_a_held_gamma_makes():
    from irld_ros.experiments.calibration import calibration_scenario

    # a person planning at gamma 0.95 fitted at the default 0.9: the held gamma explains
    # the person's long detours by a false "down" on mud (TV 0.45, claimed)
    scenario = calibration_scenario(5005, demos=200, length=15)
    assert scenario.gamma == 0.95
    data = scenario.simulation.transitions
    fits = {
        held: make_estimator("ed").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(estimate_gamma=not held)), data)
        for held in (True, False)
    }
    false = {
        held: np.asarray(f.action_identifiable) & (0.5 * np.abs(f.probs - scenario.true_probs).sum(axis=-1) > 0.2)
        for held, f in fits.items()
    }
    free = fits[False]
    assert false[True].any() and not false[False].any()
    assert fits[True].gamma == 0.9 and np.isnan(fits[True].gamma_std)
    assert np.isfinite(free.gamma_std) and abs(free.gamma - 0.95) < 3 * free.gamma_std
    assert free.log_likelihood["total"] > fits[True].log_likelihood["total"] + 10.0
    d = free.to_dict()
    assert d["gamma"] == free.gamma and d["gamma_std"] == free.gamma_std
    # the induced policy is the one at the estimated beta and gamma
    np.testing.assert_allclose(
        free.pi, IRLDProblem.create(scenario.tile_map, free.fitted_config(EstimatorConfig())).solve(free.probs).pi, atol=1e-6
    )
