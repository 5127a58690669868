"""True dynamics, the prior and soft value iteration (eq. 2.1-2.5, 2.8)."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.dynamics import make_prior, outcome_probs, slip_table, stuck_table, table_from_spec, true_dynamics
from irld_ros.core.errors import MapError, ParameterError
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.grid_yaml import parse_map
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.planning import BACKUPS, bellman_backup, policy, soft_value, soft_value_iteration


def test_slip_table_matches_the_thesis():
    t = slip_table(0.2)
    np.testing.assert_allclose(t.sum(axis=1), 1.0)
    # up: intended 0.8, right and left 0.1 each, never down
    np.testing.assert_allclose(t[0], [0.8, 0.1, 0.0, 0.1, 0.0])
    np.testing.assert_allclose(t[1], [0.1, 0.8, 0.1, 0.0, 0.0])
    np.testing.assert_allclose(t[4], [0, 0, 0, 0, 1.0])  # stay never slips
    np.testing.assert_allclose(stuck_table()[:, 4], 1.0)


def test_table_spec_is_validated():
    with pytest.raises(MapError, match="each table row must sum to 1"):
        table_from_spec({"table": [[0.5, 0, 0, 0, 0]] * 5}, "mud")
    with pytest.raises(MapError, match="slip must be a probability in \\[0, 1\\], got 1.5"):
        table_from_spec({"slip": 1.5}, "land")
    table = np.eye(5)[[2, 3, 0, 1, 4]]  # every move is reversed
    np.testing.assert_array_equal(table_from_spec({"table": table.tolist()}, "ice"), table)


def test_true_dynamics_of_a_map_with_a_table_tile():
    m = parse_map(
        {
            "tiles": ["LM"],
            "legend": {"L": "land", "M": "mud"},
            "rewards": [[1, 0]],
            "dynamics": {"mud": {"table": (np.full((5, 5), 0.2)).tolist()}},
        }
    )
    p = true_dynamics(m, slip=0.1)
    np.testing.assert_allclose(p[0], slip_table(0.1))
    np.testing.assert_allclose(p[1], 0.2)
    with pytest.raises(MapError, match="true dynamics of tile type 'mud' are unknown"):
        true_dynamics(parse_map({"tiles": ["LM"], "legend": {"L": "land", "M": "mud"}, "rewards": [[1, 0]]}))


def test_prior_gradient_is_its_derivative():
    prior = make_prior(2, kind="nominal", strength=3.0, slip=0.2)
    theta = np.random.default_rng(0).normal(size=(2, 5, 5))
    g = prior.grad_logits(outcome_probs(theta))
    e = np.zeros_like(theta)
    e[1, 2, 3] = 1e-6
    fd = (prior.log_prob(outcome_probs(theta + e)) - prior.log_prob(outcome_probs(theta - e))) / 2e-6
    assert fd == pytest.approx(g[1, 2, 3], rel=1e-6)
    with pytest.raises(ParameterError, match="prior strength must be a non-negative number of pseudo-counts, got -1"):
        make_prior(2, kind="nominal", strength=-1, slip=0.2)


def test_backups_are_the_thesis_formulas():
    Q = np.array([[1.0, 2.0, 0.5, 0.0, 1.5]])
    beta = 2.0
    lse = np.log(np.exp(beta * Q).sum()) / beta
    assert soft_value(Q, beta, "lse")[0] == pytest.approx(lse)
    assert soft_value(Q, beta, "mellowmax")[0] == pytest.approx(lse - np.log(5) / beta)
    pi = np.exp(beta * Q) / np.exp(beta * Q).sum()
    assert soft_value(Q, beta, "boltzmann")[0] == pytest.approx(float(pi[0] @ Q[0]))
    np.testing.assert_allclose(policy(Q, beta), pi)
    # ordering of the thesis: mellowmax <= max <= lse
    assert soft_value(Q, beta, "mellowmax")[0] <= Q.max() <= soft_value(Q, beta, "lse")[0]


@pytest.mark.parametrize("backup", BACKUPS)
def test_soft_value_iteration_reaches_a_fixed_point(backup):
    m = designed_map()
    P = true_dynamics(m)[m.tile_of_state]
    succ = successors(m)
    vi = soft_value_iteration(m.reward_of_state, P, succ, beta=5.0, gamma=0.9, backup=backup, tol=1e-10)
    assert vi.converged
    Q_next = bellman_backup(soft_value(vi.Q, 5.0, backup), m.reward_of_state, P, succ, 0.9)
    assert np.max(np.abs(Q_next - vi.Q)) < 1e-9
    np.testing.assert_allclose(vi.pi.sum(axis=1), 1.0)


def test_closed_form_of_a_single_absorbing_state():
    # a state whose every action stays: Q = r + gamma V and V = Q + log(5)/beta (lse), so V = (r + log(5)/beta) / (1 - gamma)
    m = parse_map({"tiles": ["P", "L"], "legend": {"P": "pit", "L": "land"}, "rewards": [[1.0], [0.0]], "wrap": False})
    P = np.broadcast_to(np.eye(5)[[4] * 5], (2, 5, 5)).copy()
    vi = soft_value_iteration(m.reward_of_state, P, successors(m), beta=2.0, gamma=0.5, backup="lse", tol=1e-12)
    V = (1.0 + np.log(5) / 2.0) / (1 - 0.5)
    assert vi.V[0] == pytest.approx(V, rel=1e-9)


def test_warm_start_needs_fewer_backups():
    m = designed_map()
    P = true_dynamics(m)[m.tile_of_state]
    succ = successors(m)
    cold = soft_value_iteration(m.reward_of_state, P, succ, beta=5.0, gamma=0.9)
    warm = soft_value_iteration(m.reward_of_state, P, succ, beta=5.0, gamma=0.9, Q0=cold.Q)
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.Q, cold.Q, atol=1e-9)


@pytest.mark.parametrize(
    ("beta", "gamma", "message"),
    [(0.0, 0.9, "beta"), (-1.0, 0.9, "beta"), (5.0, 1.0, "gamma"), (5.0, 0.0, "gamma"), (float("nan"), 0.9, "beta")],
)
def test_invalid_beta_gamma(beta, gamma, message):
    m = designed_map()
    with pytest.raises(ParameterError, match=message):
        soft_value_iteration(m.reward_of_state, true_dynamics(m)[m.tile_of_state], successors(m), beta=beta, gamma=gamma)


def test_unknown_backup():
    m = designed_map()
    with pytest.raises(ParameterError, match="backup must be one of boltzmann, lse, mellowmax, got 'max'"):
        soft_value_iteration(m.reward_of_state, true_dynamics(m)[m.tile_of_state], successors(m), beta=1.0, gamma=0.9, backup="max")


def test_a_nearly_random_far_sighted_person_converges_at_the_resolvable_tolerance():
    """beta 3e-4 at gamma 0.99 gives values near 5e5, whose backups float64 resolves to ~1e-10: a
    fixed tol of 1e-10 through the bound gamma / (1 - gamma) was never met (100000 backups)."""
    from irld_ros.core.planning import BellmanKernel, resolvable_tolerance, solve_kernel

    tile_map = designed_map()
    R = np.asarray(tile_map.rewards, dtype=np.float64).reshape(-1)
    kernel = BellmanKernel.from_model(R, true_dynamics(tile_map)[tile_map.tile_of_state], successors(tile_map), 0.99)
    sol = solve_kernel(kernel, beta=3e-4, backup="lse", tol=1e-10, max_iter=100_000)
    assert sol.converged and sol.backups < 100
    assert np.max(np.abs(sol.V)) > 1e5
    assert resolvable_tolerance(1e-10, 20.0, 0.9) == 1e-10  # ordinary values keep the configured tolerance
