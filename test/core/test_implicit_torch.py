"""The Laplace step's forward sensitivities on the torch path (batched BiCGSTAB) against numpy's, on CPU tensors."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from irld_ros.core import implicit, implicit_torch  # noqa: E402
from irld_ros.core.config import EstimatorConfig  # noqa: E402
from irld_ros.core.demos import simulate_demos  # noqa: E402
from irld_ros.core.dynamics import logits_from_probs, state_outcome_probs, true_dynamics  # noqa: E402
from irld_ros.core.estimators import IRLDProblem, SufficientStats  # noqa: E402
from irld_ros.core.estimators.ed import EDEstimator, direct_counts  # noqa: E402
from irld_ros.core.estimators.laplace import adjoint_neg_hessian, krylov_solver  # noqa: E402
from irld_ros.core.estimators.objective import EDObjective  # noqa: E402
from irld_ros.core.estimators.uncertainty import MAX_PROB_STD, count_floor, laplace_uncertainty  # noqa: E402
from irld_ros.core.gridworld import successors  # noqa: E402
from irld_ros.core.implicit import KRYLOV_RTOL, forward_value_sensitivities  # noqa: E402
from irld_ros.core.maps.thesis import random_tile_map  # noqa: E402
from irld_ros.core.planning import BACKUPS, BellmanKernel, solve_kernel  # noqa: E402

DEVICES = ["torch-cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="torch sees no CUDA device"))]


def _rel(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-300))


def _map(n: int, seed: int, *, wrap: bool = True):  # type: ignore[no-untyped-def]
    m = random_tile_map(np.random.default_rng(seed), shape=(n, n), n_goals=2, n_starts=16, wrap=wrap)
    sim = simulate_demos(m, true_dynamics(m), beta=5.0, gamma=0.9, n_demos=20, length=20, rng=np.random.default_rng(seed + 1))
    return m, sim.transitions


def _count_batched_solves(monkeypatch) -> list[int]:  # type: ignore[no-untyped-def]
    """Spy on :func:`~irld_ros.core.implicit_torch.batched_bicgstab`: the list grows by one per call."""
    calls: list[int] = []
    batched = implicit_torch.batched_bicgstab

    def spy(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(1)
        return batched(*args, **kwargs)

    monkeypatch.setattr(implicit_torch, "batched_bicgstab", spy)
    return calls


def _fixed_point(n: int, backup: str, *, wrap: bool):  # type: ignore[no-untyped-def]
    m = random_tile_map(np.random.default_rng(0), shape=(n, n), n_goals=3, n_starts=8, wrap=wrap)
    kernel = BellmanKernel.from_model(m.reward_of_state, state_outcome_probs(true_dynamics(m), m.tile_of_state), successors(m), 0.9)
    sol = solve_kernel(kernel, beta=5.0, backup=backup, tol=1e-11, max_iter=100_000)
    return kernel, sol


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backup", BACKUPS)
@pytest.mark.parametrize("wrap", [True, False], ids=["wrapped", "walled"])
def test_batched_krylov_sensitivities_equal_the_per_column_ones(backup: str, wrap: bool, device: str) -> None:
    kernel, sol = _fixed_point(18, backup, wrap=wrap)  # 324 states: above the dense size
    args = {"Q": sol.Q, "V": sol.V, "pi": sol.pi, "beta": 5.0, "backup": backup, "method": "krylov"}
    ref = forward_value_sensitivities(kernel, **args)
    out = forward_value_sensitivities(kernel, **args, column_solver=krylov_solver(device))
    assert np.array_equal(out.D, ref.D)
    assert _rel(out.dV, ref.dV) <= KRYLOV_RTOL  # both within the Krylov tolerance of the solution
    x = np.random.default_rng(2).normal(size=(sol.V.size, 3))
    M = kernel.system_matrix(kernel.weights(sol.Q, sol.V, sol.pi, 5.0, backup))
    for solve, A in ((out.solve, M), (out.solve_t, M.T.tocsr())):
        y = solve(x)
        assert y.shape == x.shape
        assert np.linalg.norm(A @ y - x, axis=0).max() <= 2 * KRYLOV_RTOL * np.linalg.norm(x, axis=0).max()
        assert solve(x[:, 0]).shape == (sol.V.size,)


@pytest.mark.parametrize("device", DEVICES)
def test_torch_sensitivities_give_the_numpy_hessian_on_the_krylov_branch(monkeypatch, device: str) -> None:
    monkeypatch.setattr(implicit, "LU_MAX_STATES", 100)  # 256 states: method "auto" takes the Krylov branch
    calls = _count_batched_solves(monkeypatch)
    m, data = _map(16, 3)
    stats = SufficientStats.from_transitions(m, data)
    theta = logits_from_probs(0.9 * true_dynamics(m) + 0.02)
    H = {dev: adjoint_neg_hessian(EDObjective(IRLDProblem.create(m, EstimatorConfig(device=dev)), stats), theta) for dev in ("cpu", device)}
    lu = adjoint_neg_hessian(EDObjective(IRLDProblem.create(m, EstimatorConfig()), stats), theta, method="lu")
    assert _rel(H["cpu"], lu) > 0  # the numpy reference really took the Krylov branch, the torch one batched solves
    assert len(calls) == 2  # the sensitivities (one block) and the adjoint nu
    assert _rel(H[device], H["cpu"]) <= KRYLOV_RTOL


@pytest.mark.parametrize("device", DEVICES)
def test_a_torch_fit_reports_the_numpy_uncertainty(monkeypatch, device: str) -> None:
    monkeypatch.setattr(implicit, "LU_MAX_STATES", 100)  # 576 states on the Krylov branch
    calls = _count_batched_solves(monkeypatch)
    m, data = _map(24, 3)
    given = {"estimate_beta": False, "estimate_gamma": False}  # the Laplace step at the given beta and gamma, not the marginal one
    fits = {dev: EDEstimator().fit(IRLDProblem.create(m, EstimatorConfig(device=dev, **given)), data) for dev in ("cpu", device)}
    ref, out = fits["cpu"], fits[device]
    assert calls
    # at the torch fit's own estimate, its Laplace step is numpy's
    objective = EDObjective(IRLDProblem.create(m, EstimatorConfig(**given)), SufficientStats.from_transitions(m, data))
    H = adjoint_neg_hessian(objective, out.theta)
    assert _rel(out.extra["neg_hessian"], H) <= 1e-8
    u = laplace_uncertainty(H, out.probs, objective.problem.prior)
    factor = count_floor(out.probs, u.prob_std, direct_counts(objective.problem, objective.stats))  # the fit's bound by its counts
    assert np.allclose(out.prob_std, np.minimum(u.prob_std * np.sqrt(factor)[:, :, None], MAX_PROB_STD), rtol=1e-6, atol=1e-12)
    # against the numpy fit: L-BFGS stops ~1e-7 apart in the probabilities, which moves a std by ~1e-5 of itself
    assert np.abs(out.probs - ref.probs).max() <= 1e-6
    assert np.allclose(out.prob_std, ref.prob_std, rtol=1e-5, atol=1e-9)
    assert np.array_equal(out.identifiable, ref.identifiable)
    assert np.array_equal(out.action_identifiable, ref.action_identifiable)


def test_batched_bicgstab_flags_unfinished_columns_and_leaves_zero_ones_at_zero() -> None:
    kernel, sol = _fixed_point(18, "lse", wrap=True)
    M = kernel.system_matrix(kernel.weights(sol.Q, sol.V, sol.pi, 5.0, "lse"))
    A = implicit_torch.csr_tensor(M, torch.device("cpu"))
    B = np.random.default_rng(4).normal(size=(M.shape[0], 4))
    B[:, 1] = 0.0
    X, failed, iterations = implicit_torch.batched_bicgstab(A, torch.as_tensor(B), rtol=1e-10, max_iter=2)
    assert iterations == 2
    assert failed.tolist() == [True, False, True, True]
    assert np.all(X[:, 1].numpy() == 0)
    X, failed, _ = implicit_torch.batched_bicgstab(A, torch.as_tensor(B), rtol=1e-10)
    assert not failed.any()
    assert np.linalg.norm(M @ X.numpy() - B, axis=0).max() <= 1e-10 * np.linalg.norm(B, axis=0).max()


def test_columns_the_batch_leaves_unfinished_are_finished_by_the_numpy_solver(monkeypatch) -> None:
    kernel, sol = _fixed_point(18, "lse", wrap=False)
    M = kernel.system_matrix(kernel.weights(sol.Q, sol.V, sol.pi, 5.0, "lse"))
    batched = implicit_torch.batched_bicgstab
    monkeypatch.setattr(implicit_torch, "batched_bicgstab", lambda A, B, *, rtol: batched(A, B, rtol=rtol, max_iter=3))
    monkeypatch.setattr(implicit_torch, "BATCH_MAX_ENTRIES", 2 * M.shape[0])  # blocks of two columns
    B = np.random.default_rng(6).normal(size=(M.shape[0], 5))
    X = implicit_torch.torch_krylov("torch-cpu", 1e-10)(M, B)
    assert np.linalg.norm(M @ X - B, axis=0).max() <= 1e-10 * np.linalg.norm(B, axis=0).max()
