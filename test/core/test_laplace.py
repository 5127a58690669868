"""The Laplace step's observed information by second-order adjoints."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import logits_from_probs, true_dynamics
from irld_ros.core.estimators import IRLDProblem, SufficientStats
from irld_ros.core.estimators.laplace import adjoint_neg_hessian
from irld_ros.core.estimators.objective import PROBE_ADJOINT_RTOL, PROBE_MAX_BACKUPS, PROBE_VI_TOL, EDObjective
from irld_ros.core.estimators.uncertainty import finite_difference_hessian
from irld_ros.core.implicit import KRYLOV_RTOL
from irld_ros.core.maps.thesis import random_tile_map
from irld_ros.core.planning import BACKUPS
from irld_ros.core.scenarios import PersonModel


def _objective(backup: str, name: str = "random") -> tuple[EDObjective, np.ndarray]:
    sc = PersonModel(map=name, backup=backup, demos=20).scenario(1)
    problem = IRLDProblem.create(sc.tile_map, EstimatorConfig(backup=backup))
    stats = SufficientStats.from_transitions(sc.tile_map, sc.simulation.transitions)
    return EDObjective(problem, stats), logits_from_probs(0.9 * sc.true_probs + 0.02)


@pytest.mark.parametrize("backup", BACKUPS)
def test_adjoint_hessian_equals_central_differences_of_the_exact_gradient(backup: str) -> None:
    objective, theta = _objective(backup)
    H = adjoint_neg_hessian(objective, theta)

    def grad(x: np.ndarray) -> np.ndarray:
        return objective(
            x.reshape(theta.shape),
            vi_tol=PROBE_VI_TOL,
            adjoint_rtol=PROBE_ADJOINT_RTOL,
            vi_max_iter=PROBE_MAX_BACKUPS,
            update_warm_start=False,
        ).grad_theta.reshape(-1)

    reference = -finite_difference_hessian(grad, theta.reshape(-1), step=1e-4)
    assert np.abs(H - reference).max() <= 1e-6 * np.abs(reference).max()
    # the finite-difference route of the objective agrees to its O(step) error
    assert np.abs(H - objective.neg_hessian(theta)).max() <= 1e-4 * np.abs(reference).max()


@pytest.mark.parametrize("backup", BACKUPS)
def test_the_hessian_by_blocks_of_states_does_not_depend_on_the_block(backup: str, monkeypatch) -> None:
    from irld_ros.core.estimators import laplace

    objective, theta = _objective(backup)
    whole = adjoint_neg_hessian(objective, theta)
    monkeypatch.setattr(laplace, "STATE_BLOCK", 7)  # blocks that end inside every tile type's states
    blocked = adjoint_neg_hessian(objective, theta)
    assert np.abs(whole).max() > 0
    assert np.abs(whole - blocked).max() <= 1e-10 * np.abs(whole).max()


@pytest.mark.parametrize("backup", BACKUPS)
def test_the_log_beta_row_equals_central_differences_in_log_beta(backup: str) -> None:
    from irld_ros.core.estimators.ed import marginal_neg_hessian
    from irld_ros.core.estimators.nuisance import BETA_PRIOR_LOG_STD, Nuisance

    objective, theta = _objective(backup)
    objective.beta = 3.7
    joint = adjoint_neg_hessian(objective, theta, log_beta=True)
    P = theta.size
    assert joint.shape == (P + 1, P + 1)
    assert np.abs(joint[:P, :P] - adjoint_neg_hessian(objective, theta)).max() <= 1e-10 * np.abs(joint).max()
    u_only = Nuisance(float(np.log(objective.problem.config.beta)), None)
    _, _, (C, N) = marginal_neg_hessian(objective, theta, u_only, np.array([np.log(objective.beta)]))  # central differences in u
    h, h_uu = C[:, 0], N[0, 0]
    assert np.abs(joint[:P, P] - h).max() <= 1e-6 * np.abs(h).max()
    assert abs(joint[P, P] + 1.0 / BETA_PRIOR_LOG_STD**2 - h_uu) <= 1e-6 * abs(h_uu)


def test_a_joint_fit_takes_the_log_beta_row_from_the_hessian_recompute(monkeypatch) -> None:
    from irld_ros.core.estimators import ed
    from irld_ros.core.estimators.nuisance import Nuisance

    objective, _ = _objective("lse")
    calls: list[int] = []
    differenced = ed.marginal_neg_hessian

    def spy(objective, theta, nuisance, tail, H_tt=None, coupling=None):  # type: ignore[no-untyped-def]
        calls.append(coupling is None)
        return differenced(objective, theta, nuisance, tail, H_tt, coupling)

    monkeypatch.setattr(ed, "marginal_neg_hessian", spy)
    sc = PersonModel(map="random", demos=20).scenario(1)
    est = ed.EDEstimator().fit(IRLDProblem.create(sc.tile_map, EstimatorConfig()), sc.simulation.transitions)
    assert calls == [False]  # given the u row, not differenced
    objective.beta, objective.gamma = est.beta, est.gamma
    u_only = Nuisance(float(np.log(EstimatorConfig().beta)), None)
    C, N = differenced(objective, est.theta, u_only, np.array([np.log(est.beta)]))[2]
    assert np.abs(est.extra["beta_coupling"] - C[:, 0]).max() <= 1e-5 * np.abs(C[:, 0]).max()
    assert abs(est.extra["beta_curvature"] - N[0, 0]) <= 1e-5 * abs(N[0, 0])


def test_krylov_and_lu_sensitivities_give_the_same_hessian() -> None:
    m = random_tile_map(np.random.default_rng(3), shape=(16, 16), n_goals=2, n_starts=16)  # 256 states: sparse solvers
    probs = true_dynamics(m)
    sim = simulate_demos(m, probs, beta=5.0, gamma=0.9, n_demos=20, length=20, rng=np.random.default_rng(4))
    objective = EDObjective(IRLDProblem.create(m, EstimatorConfig()), SufficientStats.from_transitions(m, sim.transitions))
    theta = logits_from_probs(0.9 * probs + 0.02)
    lu = adjoint_neg_hessian(objective, theta, method="lu")
    krylov = adjoint_neg_hessian(objective, theta, method="krylov")
    assert np.abs(lu - krylov).max() <= KRYLOV_RTOL * np.abs(lu).max()


def test_krylov_worker_threads_change_nothing(monkeypatch) -> None:
    from irld_ros.core import implicit

    m = random_tile_map(np.random.default_rng(5), shape=(16, 16), n_goals=2, n_starts=16)
    probs = true_dynamics(m)
    sim = simulate_demos(m, probs, beta=5.0, gamma=0.9, n_demos=10, length=20, rng=np.random.default_rng(6))
    theta = logits_from_probs(0.9 * probs + 0.02)

    def hessian(threads: int) -> np.ndarray:
        monkeypatch.setattr(implicit, "KRYLOV_THREADS", threads)
        objective = EDObjective(IRLDProblem.create(m, EstimatorConfig()), SufficientStats.from_transitions(m, sim.transitions))
        return adjoint_neg_hessian(objective, theta, method="krylov")

    one, three = hessian(1), hessian(3)
    assert np.abs(one).max() > 0
    assert np.array_equal(one, three)


def test_online_updates_reuse_the_action_information_until_the_data_grow() -> None:
    from irld_ros.core.demos import Transitions
    from irld_ros.core.estimators.ed import EDEstimator
    from irld_ros.core.estimators.laplace import LAG_GROWTH

    sc = PersonModel(map="designed", demos=40).scenario(0)
    problem = IRLDProblem.create(sc.tile_map, EstimatorConfig())
    data = sc.simulation.transitions

    def first(n_episodes: int) -> Transitions:
        keep = data.episode < n_episodes
        return Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep], data.weight[keep])

    cold = EDEstimator().fit(problem, first(30))
    assert cold.extra["laplace_refreshed"]
    small = EDEstimator().fit(problem, first(31), warm_start=cold)
    assert not small.extra["laplace_refreshed"]
    assert small.extra["action_information_transitions"] == cold.extra["action_information_transitions"]
    big = EDEstimator().fit(problem, first(int(30 * LAG_GROWTH) + 2), warm_start=small)
    assert big.extra["laplace_refreshed"]
    # the lagged information differs from a recompute only in the action likelihood's lag
    full = EDEstimator().fit(problem, first(31))
    assert np.array_equal(small.action_identifiable, full.action_identifiable)


def test_the_closed_form_hessian_by_blocks_equals_every_column_differenced() -> None:
    from irld_ros.core.estimators.laplace import CLOSED_FORM_STEP, closed_form_gradient, closed_form_hessian
    from irld_ros.core.estimators.pooling import pooling_log_prior
    from irld_ros.experiments.calibration import calibration_scenario

    sc = calibration_scenario(3001, demos=30, length=15)  # 3 tile types, pooling on by default
    objective = EDObjective(
        IRLDProblem.create(sc.tile_map, EstimatorConfig()), SufficientStats.from_transitions(sc.tile_map, sc.simulation.transitions)
    )
    theta = np.random.default_rng(0).normal(size=(sc.tile_map.n_tile_types, 5, 5))
    strength = objective.problem.config.pooling_strength
    assert strength > 0

    def gradient(t: np.ndarray) -> np.ndarray:  # every closed-form term, the pooling prior's too
        return closed_form_gradient(objective, t) + pooling_log_prior(t, strength)[1]

    x = theta.reshape(-1)
    full = np.empty((x.size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = CLOSED_FORM_STEP
        plus = gradient((x + e).reshape(theta.shape))
        minus = gradient((x - e).reshape(theta.shape))
        full[:, j] = ((plus - minus) / (2 * CLOSED_FORM_STEP)).reshape(-1)
    assert np.abs(full).max() > 1.0
    # the pooling prior's block is exact where its differences carry rounding
    assert np.abs(closed_form_hessian(objective, theta) - full).max() <= 1e-7 * np.abs(full).max()
