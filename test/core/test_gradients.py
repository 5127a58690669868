"""The exact ED / SERD gradient (adjoint through the fixed point) vs finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.estimators import IRLDProblem, SufficientStats
from irld_ros.core.estimators.objective import EDObjective
from irld_ros.core.planning import BACKUPS


def central_difference(f, x, h=1e-6):
    g = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[idx] = h
        g[idx] = (f(x + e) - f(x - e)) / (2 * h)
    return g


@pytest.mark.parametrize("backup", BACKUPS)
def test_dynamics_gradient_matches_finite_differences(designed, backup):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig(backup=backup, vi_tol=1e-13, prior_strength=2.0))
    objective = EDObjective(problem, SufficientStats.from_transitions(tile_map, data))
    theta = np.random.default_rng(1).normal(scale=0.7, size=(2, 5, 5))
    exact = objective(theta).grad_theta
    fd = central_difference(lambda t: objective(t, need_grad=False).value, theta)
    rel = np.max(np.abs(fd - exact)) / np.max(np.abs(exact))
    assert rel <= 1e-5, f"{backup}: relative error {rel:.2e}"


@pytest.mark.parametrize("backup", BACKUPS)
def test_reward_gradient_matches_finite_differences(designed, backup):
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig(backup=backup, vi_tol=1e-13))
    objective = EDObjective(problem, SufficientStats.from_transitions(tile_map, data))
    theta = np.random.default_rng(2).normal(scale=0.5, size=(2, 5, 5))
    R = np.random.default_rng(3).normal(size=tile_map.n_states)
    exact = objective(theta, R).grad_R
    fd = central_difference(lambda r: objective(theta, r, need_grad=False).value, R)
    rel = np.max(np.abs(fd - exact)) / np.max(np.abs(exact))
    assert rel <= 1e-5, f"{backup}: relative error {rel:.2e}"


def test_gradient_is_not_trivially_zero_in_unobserved_tile_types(designed):
    # the pit is never visited, yet the action likelihood depends on its dynamics (IRLD's premise)
    tile_map, _, data = designed
    problem = IRLDProblem.create(tile_map, EstimatorConfig(prior_strength=0.0))
    stats = SufficientStats.from_transitions(tile_map, data)
    assert not stats.observed[tile_map.tile_names.index("pit")]
    from irld_ros.core.dynamics import logits_from_probs

    g = EDObjective(problem, stats)(logits_from_probs(problem.prior.mean)).grad_theta
    assert np.max(np.abs(g[1])) > 1.0


def test_tile_level_adjoint_refuses_per_state_dynamics(designed):
    import numpy as np

    from irld_ros.core.dynamics import true_dynamics
    from irld_ros.core.implicit import implicit_gradient

    tile_map, _, _ = designed
    P = true_dynamics(tile_map)[tile_map.tile_of_state].copy()
    P[0, 0] = [0.2] * 5  # one state differs from the rest of its tile type
    S = tile_map.n_states
    with pytest.raises(ValueError, match="one outcome table per tile type"):
        implicit_gradient(
            Q=np.zeros((S, 5)),
            V=np.zeros(S),
            P=P,
            succ=IRLDProblem.create(tile_map).succ,
            tile_of_state=tile_map.tile_of_state,
            n_tile_types=2,
            g_Q=np.zeros((S, 5)),
            beta=5.0,
            gamma=0.9,
            backup="lse",
        )
