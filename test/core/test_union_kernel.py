"""The ED objective's kernel layout: the transposed system matrix and the conversions to state order."""

from __future__ import annotations

import numpy as np

from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import outcome_probs, true_dynamics
from irld_ros.core.estimators.base import IRLDProblem
from irld_ros.core.estimators.latent import make_objective, sufficient_stats
from irld_ros.core.maps.grid_yaml import parse_map
from irld_ros.core.planning import BellmanKernel, StateLayout
from irld_ros.core.tasks import successor_table, task_union_map


def _walled_union():
    """14 x 16 (224 cells, above the dense-solve size) without wrap: a move off the grid
    stays in its cell, so rows of the system matrix repeat a column; three tasks."""
    rows = ["LLLLLLLLLMMMMMMM"] * 14
    tile_map = parse_map(
        {
            "tiles": rows,
            "legend": {"L": "land", "M": "mud"},
            "goals": [{"cell": [7, 2], "reward": 10}],
            "starts": [[r, 0] for r in range(14)],
            "wrap": False,
            "dynamics": {"land": {"slip": 0.2}, "mud": {"slip": 0.6}},
        },
        source="walled",
    )
    rewards = np.zeros((3, *tile_map.shape))
    rewards[0, 7, 2] = rewards[1, 0, 12] = rewards[2, 13, 8] = 10.0
    return tile_map, task_union_map(tile_map, rewards)


def test_the_transposed_system_matrix_is_the_transpose_and_multiplies_bit_for_bit():
    tile_map, union = _walled_union()
    layout = StateLayout.from_groups(union.tile_of_state, successor_table(union), union.n_tile_types)
    kernel = BellmanKernel(layout, true_dynamics(tile_map), union.reward_of_state, 0.9)
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.ones(5), size=layout.n_states).T
    A = kernel.system_matrix(w)
    A_t = kernel.system_matrix_transpose(w)
    assert np.array_equal(A_t.toarray(), A.toarray().T)
    assert any(np.unique(row).size < 6 for row in layout.csr_indices.reshape(-1, 6))  # rows that repeat a column
    for _ in range(3):
        x = rng.normal(size=layout.n_states)
        assert np.array_equal(A_t @ x, A.T @ x)  # the same products added in the same order


def test_an_evaluation_converts_to_state_order_on_first_use():
    tile_map, union = _walled_union()
    sim = simulate_demos(
        tile_map,
        true_dynamics(tile_map),
        beta=5.0,
        gamma=0.9,
        n_demos=9,
        length=12,
        rng=np.random.default_rng(1),
        task_rewards=union.task_rewards,
    )
    problem = IRLDProblem.create(union)
    objective = make_objective(problem, sufficient_stats(union, sim.transitions))
    theta = np.random.default_rng(2).normal(size=(tile_map.n_tile_types, 5, 5))
    out = objective(theta)
    vi = problem.solve(outcome_probs(theta))
    np.testing.assert_allclose(out.vi.Q, vi.Q, atol=1e-8)
    np.testing.assert_allclose(out.vi.pi, vi.pi, atol=1e-8)
    np.testing.assert_array_equal(out.vi.V, out.kernel.to_states(out.solution.V))
    assert out.adjoint is not None
    np.testing.assert_array_equal(out.adjoint.nu, out.kernel.to_states(out.kernel_adjoint.nu))
    np.testing.assert_array_equal(out.adjoint.grad_R, out.grad_R)
    np.testing.assert_array_equal(objective.Q, out.vi.Q)
    moved = theta.copy()
    moved[0, 0, 1] += 1.0
    probe = objective(moved, update_warm_start=False)  # a probe leaves the warm start and Q alone
    assert not np.allclose(probe.vi.Q, out.vi.Q)
    np.testing.assert_array_equal(objective.Q, out.vi.Q)
