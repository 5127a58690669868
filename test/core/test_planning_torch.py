"""The torch path of the ED objective (device torch-cpu / cuda) against the numpy path, on CPU tensors."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from irld_ros.core.config import EstimatorConfig  # noqa: E402
from irld_ros.core.demos import simulate_demos  # noqa: E402
from irld_ros.core.dynamics import logits_from_probs, state_outcome_probs, true_dynamics  # noqa: E402
from irld_ros.core.errors import ParameterError  # noqa: E402
from irld_ros.core.estimators import IRLDProblem, SufficientStats  # noqa: E402
from irld_ros.core.estimators.ed import EDEstimator  # noqa: E402
from irld_ros.core.estimators.objective import EDObjective  # noqa: E402
from irld_ros.core.gridworld import successors  # noqa: E402
from irld_ros.core.implicit import adjoint_in_layout  # noqa: E402
from irld_ros.core.maps.thesis import random_tile_map  # noqa: E402
from irld_ros.core.planning import BACKUPS, BellmanKernel, solve_kernel  # noqa: E402
from irld_ros.core.planning_torch import TorchPlanner, torch_device  # noqa: E402


def _rel(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-300))


def _problem(n: int, *, wrap: bool = True, device: str = "cpu", seed: int = 3):  # type: ignore[no-untyped-def]
    m = random_tile_map(np.random.default_rng(seed), shape=(n, n), n_goals=2, n_starts=16, wrap=wrap)
    sim = simulate_demos(m, true_dynamics(m), beta=5.0, gamma=0.9, n_demos=20, length=20, rng=np.random.default_rng(seed + 1))
    return m, sim.transitions, IRLDProblem.create(m, EstimatorConfig(device=device))


DEVICES = ["torch-cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="torch sees no CUDA device"))]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backup", BACKUPS)
@pytest.mark.parametrize(
    ("n", "wrap"),
    [(10, True), (18, False)],
    ids=["100 cells dense", "324 cells walled Krylov"],
)
def test_torch_fixed_point_and_adjoint_equal_the_numpy_ones(backup: str, n: int, wrap: bool, device: str) -> None:
    m = random_tile_map(np.random.default_rng(0), shape=(n, n), n_goals=3, n_starts=8, wrap=wrap)
    P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
    kernel = BellmanKernel.from_model(m.reward_of_state, P, successors(m), 0.9)
    planner = TorchPlanner(kernel.layout, device)
    options = {"beta": 5.0, "backup": backup, "tol": 1e-10, "max_iter": 100_000}
    ref, out = solve_kernel(kernel, **options), planner.solve_kernel(kernel, **options)
    assert out.converged and ref.converged
    for name in ("Q", "V", "pi"):
        assert _rel(getattr(out, name), getattr(ref, name)) <= 1e-9, name
    g_Q = np.random.default_rng(1).normal(size=ref.Q.shape)
    adj_ref = adjoint_in_layout(kernel, Q=ref.Q, V=ref.V, pi=ref.pi, g_Q=g_Q, beta=5.0, backup=backup)
    adj = planner.adjoint_in_layout(kernel, Q=out.Q, V=out.V, pi=out.pi, g_Q=g_Q, beta=5.0, backup=backup)
    for name in ("grad_p", "grad_R", "lam", "nu"):
        assert _rel(getattr(adj, name), getattr(adj_ref, name)) <= 1e-9, name
    assert (adj.iterations > 0) == (adj_ref.iterations > 0)  # Krylov above the dense size, as numpy


def test_torch_fixed_point_iteration_takes_the_numpy_steps() -> None:
    m = random_tile_map(np.random.default_rng(2), shape=(16, 16), n_goals=2, n_starts=8)
    kernel = BellmanKernel.from_model(m.reward_of_state, state_outcome_probs(true_dynamics(m), m.tile_of_state), successors(m), 0.9)
    options = {"beta": 5.0, "backup": "lse", "tol": 1e-8, "max_iter": 10_000, "solver": "fixed_point"}
    ref, out = solve_kernel(kernel, **options), TorchPlanner(kernel.layout, "torch-cpu").solve_kernel(kernel, **options)
    assert out.backups == ref.backups and out.newton_steps == 0
    assert _rel(out.V, ref.V) <= 1e-12


def test_torch_objective_gradient_equals_central_differences() -> None:
    m, data, problem = _problem(16, device="torch-cpu")
    objective = EDObjective(problem, SufficientStats.from_transitions(m, data))
    assert objective.torch is not None
    theta = logits_from_probs(0.8 * true_dynamics(m) + 0.04)
    grad = objective(theta).grad_theta.reshape(-1)
    h, x0 = 1e-5, theta.reshape(-1)
    fd = np.empty_like(x0)
    for j in range(x0.size):
        e = np.zeros_like(x0)
        e[j] = h
        up = objective((x0 + e).reshape(theta.shape), need_grad=False, update_warm_start=False, vi_tol=1e-12).value
        down = objective((x0 - e).reshape(theta.shape), need_grad=False, update_warm_start=False, vi_tol=1e-12).value
        fd[j] = (up - down) / (2 * h)
    assert np.abs(grad - fd).max() <= 1e-6 * np.abs(fd).max()


def test_torch_fit_gives_the_numpy_estimate() -> None:
    m, data, _ = _problem(24)
    # gamma held: free, the two runs' L-BFGS paths (rounding apart) stop ~2e-6 apart in the probabilities
    ref = EDEstimator().fit(IRLDProblem.create(m, EstimatorConfig(estimate_gamma=False)), data)
    est = EDEstimator().fit(IRLDProblem.create(m, EstimatorConfig(device="torch-cpu", estimate_gamma=False)), data)
    assert np.abs(est.probs - ref.probs).max() <= 1e-6
    assert est.prob_std is not None and ref.prob_std is not None
    assert np.allclose(est.prob_std, ref.prob_std, rtol=1e-5, atol=1e-9, equal_nan=True)
    assert np.array_equal(est.identifiable, ref.identifiable)


def test_cuda_without_a_gpu_is_one_sentence() -> None:
    if torch.cuda.is_available():
        pytest.skip("torch sees a CUDA device")
    m, data, problem = _problem(8, device="cuda")
    with pytest.raises(ParameterError, match="device 'cuda' was requested but torch sees no CUDA device; use device 'cpu'"):
        EDObjective(problem, SufficientStats.from_transitions(m, data))


def test_bad_devices_are_refused_in_one_sentence() -> None:
    with pytest.raises(ParameterError, match="device must be one of cpu, torch-cpu, cuda, got 'gpu'"):
        EstimatorConfig(device="gpu").validate()
    with pytest.raises(ParameterError, match="runs on device torch-cpu or cuda, got 'cpu'"):
        torch_device("cpu")
    kernel = BellmanKernel.from_model(np.zeros(4), np.full((4, 5, 5), 0.2), np.zeros((4, 5), dtype=np.int64), 0.9)
    with pytest.raises(ParameterError, match="the torch path solves without a preconditioner"):
        TorchPlanner(kernel.layout, "torch-cpu").solve_kernel(kernel, beta=5.0, backup="lse", tol=1e-8, max_iter=10, precond=lambda x: x)
