"""The fast paths of issue 6 agree with the plain references they replace.

Newton soft VI vs plain value iteration, the tile-grouped backup vs the per-state one,
the sparse adjoint vs Herman et al.'s dense forward mode and unrolled autograd, the
forward sensitivities and the cheap observed-information Hessian vs finite differences,
and the warm-started (Hessian-whitened) ED update vs a cold fit.  No timings here: the
benchmark is ``benchmarks/bench_core.py``.  (float32 is not used anywhere in the core,
so there is no float32 accuracy test.)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from irld_ros.core.blas import single_threaded_blas
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import Transitions, simulate_demos
from irld_ros.core.dynamics import outcome_probs, state_outcome_probs, true_dynamics
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import IRLDProblem, SufficientStats
from irld_ros.core.estimators.ed import EDEstimator
from irld_ros.core.estimators.objective import EDObjective
from irld_ros.core.estimators.uncertainty import finite_difference_hessian, laplace_uncertainty
from irld_ros.core.gridworld import successors
from irld_ros.core.implicit import forward_value_sensitivities, implicit_gradient
from irld_ros.core.maps.thesis import designed_map, random_tile_map
from irld_ros.core.metrics import tv_distance
from irld_ros.core.planning import (
    BACKUPS,
    BellmanKernel,
    StateLayout,
    bellman_backup,
    group_outcome_tables,
    soft_value,
    soft_value_iteration,
    solve_kernel,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from reference_gradients import dense_forward_gradient, forward_lu_gradient, unrolled_gradient  # noqa: E402


@pytest.fixture(scope="module")
def random16():
    """A random clustered 16 x 16 map (walls), its true dynamics and 40 episodes."""
    m = random_tile_map(np.random.default_rng(3), shape=(16, 16), n_goals=3, n_starts=10, wrap=False)
    probs = true_dynamics(m)
    sim = simulate_demos(m, probs, beta=5.0, gamma=0.9, n_demos=40, length=20, rng=np.random.default_rng(4))
    return m, probs, sim.transitions


@pytest.mark.parametrize("backup", BACKUPS)
@pytest.mark.parametrize("which", ["designed", "random16"])
def test_newton_and_plain_value_iteration_reach_the_same_fixed_point(backup, which, random16):
    m = designed_map() if which == "designed" else random16[0]
    P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
    succ, R = successors(m), m.reward_of_state
    plain = soft_value_iteration(R, P, succ, beta=5.0, gamma=0.9, backup=backup, tol=1e-12, solver="fixed_point")
    newton = soft_value_iteration(R, P, succ, beta=5.0, gamma=0.9, backup=backup, tol=1e-12, solver="newton")
    assert plain.converged and newton.converged
    assert newton.newton_steps > 0 and newton.iterations < plain.iterations
    np.testing.assert_allclose(newton.Q, plain.Q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(newton.pi, plain.pi, rtol=0, atol=1e-10)
    # the returned triple is consistent: V = soft(Q), and Q is a fixed point of eq. 2.8
    np.testing.assert_allclose(newton.V, soft_value(newton.Q, 5.0, backup), rtol=0, atol=1e-12)
    np.testing.assert_allclose(bellman_backup(newton.V, R, P, succ, 0.9), newton.Q, rtol=0, atol=1e-10)


def test_grouped_backup_equals_the_per_state_backup_even_without_tile_structure():
    rng = np.random.default_rng(0)
    m = designed_map()
    S = m.n_states
    P = rng.dirichlet(np.ones(5), size=(S, 5))  # every state its own table: G = S groups
    tables, group = group_outcome_tables(P)
    assert tables.shape[0] == S and np.array_equal(tables[group], P)
    succ, R = successors(m), rng.normal(size=S)
    kernel = BellmanKernel.from_model(R, P, succ, 0.9)
    V = rng.normal(size=S)
    Q = kernel.to_states(kernel.q_values(kernel.from_states(V)))
    np.testing.assert_allclose(Q, bellman_backup(V, R, P, succ, 0.9), rtol=0, atol=1e-13)


def test_tile_grouping_finds_the_tile_types():
    m = random_tile_map(np.random.default_rng(1), shape=(12, 12))
    P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
    tables, group = group_outcome_tables(P)
    assert tables.shape[0] == 2
    assert len(set(zip(group, m.tile_of_state))) == 2  # one group per tile type


def test_unknown_solver_is_rejected():
    m = designed_map()
    with pytest.raises(ParameterError, match="solver must be one of auto, newton, fixed_point, got 'lu'"):
        soft_value_iteration(m.reward_of_state, true_dynamics(m)[m.tile_of_state], successors(m), beta=1.0, gamma=0.9, solver="lu")


@pytest.mark.parametrize("backup", BACKUPS)
def test_sparse_adjoint_matches_dense_forward_and_unrolled_gradients(designed, backup):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig(backup=backup, vi_tol=1e-12, pooling_strength=0.0))
    stats = SufficientStats.from_transitions(tile_map, data)
    theta = np.random.default_rng(1).normal(scale=0.7, size=(2, 5, 5))
    ours = EDObjective(problem, stats)(theta)
    scale = np.max(np.abs(ours.grad_theta))
    for value, grad in (
        dense_forward_gradient(problem, stats, theta)[:2],
        unrolled_gradient(problem, stats, theta)[:2],
        forward_lu_gradient(problem, stats, theta),
    ):
        assert value == pytest.approx(ours.value, rel=1e-12)
        assert np.max(np.abs(grad - ours.grad_theta)) / scale < 1e-9


def test_sparse_adjoint_matches_dense_forward_on_a_walled_random_map(random16):
    m, _, data = random16
    problem = IRLDProblem.create(m, EstimatorConfig(vi_tol=1e-12, pooling_strength=0.0))
    stats = SufficientStats.from_transitions(m, data)
    theta = np.random.default_rng(2).normal(scale=0.5, size=(2, 5, 5))
    ours = EDObjective(problem, stats)(theta).grad_theta
    dense = dense_forward_gradient(problem, stats, theta)[1]
    assert np.max(np.abs(dense - ours)) / np.max(np.abs(ours)) < 1e-9


def test_implicit_gradient_in_state_order_matches_the_objective(designed):
    # the public implicit_gradient (state order, other callers) and the layout path agree
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig(vi_tol=1e-12, pooling_strength=0.0))
    stats = SufficientStats.from_transitions(tile_map, data)
    theta = np.random.default_rng(5).normal(scale=0.5, size=(2, 5, 5))
    out = EDObjective(problem, stats)(theta)
    N = stats.action_counts
    g_Q = 5.0 * (N - N.sum(axis=1, keepdims=True) * out.vi.pi)
    probs = outcome_probs(theta)
    adj = implicit_gradient(
        Q=out.vi.Q,
        V=out.vi.V,
        P=probs[problem.tile],
        succ=problem.succ,
        tile_of_state=problem.tile,
        n_tile_types=2,
        g_Q=g_Q,
        beta=5.0,
        gamma=0.9,
        backup="lse",
    )
    assert out.adjoint is not None
    np.testing.assert_allclose(adj.grad_p, out.adjoint.grad_p, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(adj.lam, out.adjoint.lam, rtol=1e-9, atol=1e-9)


def test_forward_value_sensitivities_match_finite_differences():
    m = designed_map()
    layout = StateLayout.from_groups(m.tile_of_state, successors(m), 2)
    theta = np.random.default_rng(0).normal(size=(2, 5, 5))

    def solve(th):
        kernel = BellmanKernel(layout, outcome_probs(th), m.reward_of_state, 0.9)
        return kernel, solve_kernel(kernel, beta=5.0, backup="lse", tol=1e-13, max_iter=1000)

    kernel, sol = solve(theta)
    fwd = forward_value_sensitivities(kernel, Q=sol.Q, V=sol.V, pi=sol.pi, beta=5.0, backup="lse")
    h = 1e-6
    for j in (0, 7, 24, 31, 49):
        e = np.zeros(50)
        e[j] = h
        fd = (solve(theta + e.reshape(2, 5, 5))[1].V - solve(theta - e.reshape(2, 5, 5))[1].V) / (2 * h)
        np.testing.assert_allclose(fwd.dV[:, j], fd, rtol=0, atol=1e-7 * max(1.0, np.max(np.abs(fd))))


@pytest.mark.parametrize("backup", ["lse", "boltzmann"])
def test_fast_observed_information_matches_central_differences(designed, backup):
    tile_map, _, data = designed
    problem = IRLDProblem.create(
        tile_map, EstimatorConfig(backup=backup, uncertainty="none", estimate_gamma=False)
    )  # theta fitted at the objective's gamma
    stats = SufficientStats.from_transitions(tile_map, data)
    theta = EDEstimator().fit(problem, data).theta
    objective = EDObjective(problem, stats)
    central = -finite_difference_hessian(lambda x: objective(x.reshape(theta.shape)).grad_theta.reshape(-1), theta.reshape(-1))
    fast = EDObjective(problem, stats).neg_hessian(theta)
    assert np.max(np.abs(fast - central)) / np.max(np.abs(central)) < 1e-4
    probs = outcome_probs(theta)
    std_c, share_c, _ = laplace_uncertainty(central, probs, problem.prior)
    std_f, share_f, _ = laplace_uncertainty(fast, probs, problem.prior)
    np.testing.assert_allclose(share_f, share_c, atol=1e-4)
    # Boltzmann's fixed point is less smooth in theta: both Hessians carry ~1e-5 errors
    np.testing.assert_allclose(std_f, std_c, rtol=1e-3 if backup == "lse" else 1e-2, atol=1e-6)


def test_designed_map_estimate_stays_accurate(designed):
    # issue 6: the speed-ups must not cost accuracy (unobserved pit dynamics ~0.04 TV)
    tile_map, probs, data = designed
    est = EDEstimator().fit(IRLDProblem.create(tile_map, EstimatorConfig()), data)
    tv = tv_distance(est.probs, probs).mean(axis=1)
    assert tv[0] < 0.03 and tv[1] < 0.06
    assert list(est.identifiable) == [True, True] and est.information_share[1] > 0.9
    assert "neg_hessian" in est.extra


def test_warm_started_update_reaches_the_cold_optimum(designed):
    tile_map, probs, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    part = 3 * len(data) // 5  # less than half as much new data: no re-exploration (ed.REEXPLORE_GROWTH)
    first = Transitions(data.s[:part], data.a[:part], data.s_next[:part], data.episode[:part])
    warm_from = EDEstimator().fit(problem, first)
    warm = EDEstimator().fit(problem, data, warm_start=warm_from)
    cold = EDEstimator().fit(problem, data)
    assert warm.iterations < cold.iterations
    assert_same_optimum(warm, cold)


def assert_same_optimum(a, b):
    """L-BFGS stops on a gradient tolerance, so where J is flat (the weak prior on a rarely
    relevant pit action) two runs differ along the flat direction: they must agree to well
    within the estimate's own posterior width, and in J (to 0.1 nats: with beta and gamma free
    two stopping points on the designed map differ by up to about 0.05, against the 2 nats of a
    95 % likelihood-ratio interval)."""
    tv = tv_distance(a.probs, b.probs)
    assert np.all(tv <= np.maximum(5e-3, 0.5 * b.prob_std.max(axis=-1))), tv
    assert np.max(tv) < 0.02
    assert a.log_likelihood["total"] == pytest.approx(b.log_likelihood["total"], abs=0.1)


def test_single_threaded_blas_is_reentrant_and_restores():
    from irld_ros.core import blas

    with single_threaded_blas():
        libs = blas._libs or []
        inside = [get() for _, get in libs]
        with single_threaded_blas():
            pass
        assert [get() for _, get in libs] == inside
        assert all(n == 1 for n in inside)
    assert [get() for _, get in libs] == blas._saved[: len(libs)]


def test_warm_start_from_another_method_ignores_its_hessian(designed):
    # an MLE estimate's Laplace Hessian knows nothing of the action likelihood: ED must not whiten with it
    from irld_ros.core.estimators.mle import MLEEstimator

    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    mle = MLEEstimator().fit(problem, data)
    assert "neg_hessian" in mle.extra
    warm = EDEstimator().fit(problem, data, warm_start=mle)
    cold = EDEstimator().fit(problem, data)
    assert_same_optimum(warm, cold)
