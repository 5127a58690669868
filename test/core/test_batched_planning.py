"""Several tasks in one solve, and the torch backup, against the numpy one-task solver."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.dynamics import state_outcome_probs, true_dynamics
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.thesis import random_tile_map
from irld_ros.core.planning import BACKUPS, BellmanKernel, soft_value_iteration, soft_value_iteration_tasks


def _model(n: int = 12, seed: int = 0):  # type: ignore[no-untyped-def]
    m = random_tile_map(np.random.default_rng(seed), shape=(n, n), n_goals=2, n_starts=8)
    return m, state_outcome_probs(true_dynamics(m), m.tile_of_state), successors(m)


@pytest.mark.parametrize("backup", BACKUPS)
def test_tasks_in_one_solve_equal_separate_solves(backup: str) -> None:
    m, P, succ = _model(15)
    rng = np.random.default_rng(1)
    R = np.stack([m.reward_of_state, *(np.where(rng.random(m.n_states) < 0.05, 1.0, 0.0) for _ in range(3))])
    batch = soft_value_iteration_tasks(R, P, succ, beta=5.0, gamma=0.9, backup=backup, tol=1e-10)
    assert len(batch) == len(R)
    for t, res in enumerate(batch):
        one = soft_value_iteration(R[t], P, succ, beta=5.0, gamma=0.9, backup=backup, tol=1e-10)
        assert res.converged and one.converged
        np.testing.assert_allclose(res.Q, one.Q, atol=1e-8)
        np.testing.assert_allclose(res.pi, one.pi, atol=1e-8)


def test_torch_backup_matches_numpy() -> None:
    pytest.importorskip("torch")
    from irld_ros.core.planning_torch import TorchBellmanKernel

    m, P, succ = _model(10)
    kernel = BellmanKernel.from_model(m.reward_of_state, P, succ, 0.9)
    tk = TorchBellmanKernel(kernel, device="cpu")
    V = np.random.default_rng(2).normal(size=(3, m.n_states))
    Q_t = tk.q_values(V).numpy()
    for t in range(3):
        Q = kernel.q_values(V[t])
        np.testing.assert_allclose(Q_t[t], Q, rtol=1e-13, atol=1e-13)
        for backup in BACKUPS:
            V_np, pi_np = kernel.soft(Q, 5.0, backup)
            V_t, pi_t = tk.soft(Q_t[t], 5.0, backup)
            np.testing.assert_allclose(V_t.numpy(), V_np, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(pi_t.numpy(), pi_np, rtol=1e-12, atol=1e-12)
