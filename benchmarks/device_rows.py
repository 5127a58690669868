"""The device rows of ``bench_core.py --device DEVICE``: the ED objective's torch path against numpy.

At each size, on one map and in one process, alternately: soft value iteration to 1e-10
(lse, Newton) through :func:`irld_ros.core.planning.solve_kernel` (numpy) and
:class:`irld_ros.core.planning_torch.TorchPlanner` (torch on DEVICE); one exact ED value
+ gradient, cold; a full ED fit (``EDEstimator().fit``, 100 episodes per 4096 cells,
``uncertainty: none``: the Laplace step has rows of its own); and, where the map is on
the Krylov branch of the Laplace step (more than ``LU_MAX_STATES`` states: 512^2 and up),
its forward sensitivities (:func:`irld_ros.core.implicit.forward_value_sensitivities`,
per-column BiCGSTAB on ``KRYLOV_THREADS`` threads against one batched BiCGSTAB in torch
on as many threads) and the whole observed information
(:func:`irld_ros.core.estimators.laplace.adjoint_neg_hessian`, fixed point included),
each the fastest of ``repeats``.  A fit's probabilities agree only to where L-BFGS stops,
which moves with the numpy path's own ``vi_tol`` too.  Every row names what produced it:
``device`` is the GPU's name (``torch.cuda.get_device_name``) or "cpu", ``path`` numpy or torch.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from irld_ros.core.blas import single_threaded_blas
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.dynamics import logits_from_probs, outcome_probs, state_outcome_probs, true_dynamics
from irld_ros.core.estimators import IRLDProblem, SufficientStats
from irld_ros.core.gridworld import TileMap, successors
from irld_ros.core.implicit import KRYLOV_THREADS, LU_MAX_STATES, forward_value_sensitivities
from irld_ros.core.planning import BellmanKernel, solve_kernel

BETA, GAMMA, TOL = 5.0, 0.9, 1e-10
KEYS = ["cells", "what", "numpy_s", "torch_s", "torch_over_numpy", "max_diff", "diff_of", "device"]


def fastest(fn: Callable[[], Any], repeats: int) -> tuple[Any, float]:
    """``(result, wall seconds)`` of the fastest of ``repeats`` calls."""
    best: tuple[Any, float] | None = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t0
        if best is None or wall < best[1]:
            best = (out, wall)
    assert best is not None
    return best


def _rel(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.abs(np.asarray(x) - np.asarray(y)).max() / max(float(np.abs(y).max()), 1e-300))


def _row(n: int, what: str, numpy_s: float, torch_s: float, diff: tuple[float, str], device: str, name: str, **extra: Any) -> dict:
    """One row: the numpy path ran on the CPU, the torch path on ``device`` (``name``: the GPU's or "cpu")."""
    return {
        "cells": n * n,
        "what": what,
        "numpy_s": numpy_s,
        "torch_s": torch_s,
        "torch_over_numpy": torch_s / numpy_s,
        "max_diff": diff[0],
        "diff_of": diff[1],
        "device": name,
        "torch_device": device,
        "numpy_device": "cpu",
        **extra,
    }


def device_rows(n: int, device: str, make_map: Callable[[int], TileMap], make_demos: Callable[..., Any], *, repeats: int) -> list[dict]:
    """Soft VI, one ED value + gradient and a full ED fit on n x n, numpy against torch on ``device``."""
    from irld_ros.core.estimators.ed import EDEstimator
    from irld_ros.core.estimators.objective import EDObjective
    from irld_ros.core.planning_torch import TorchPlanner

    m = make_map(n)
    probs = true_dynamics(m)
    kernel = BellmanKernel.from_model(m.reward_of_state, state_outcome_probs(probs, m.tile_of_state), successors(m), GAMMA)
    planner = TorchPlanner(kernel.layout, device)
    options = {"beta": BETA, "backup": "lse", "tol": TOL, "max_iter": 100_000}
    rows = []
    with single_threaded_blas():
        ref, t_np = fastest(lambda: solve_kernel(kernel, **options), repeats)
    out, t_torch = fastest(lambda: planner.solve_kernel(kernel, **options), repeats)
    rows.append(
        _row(
            n,
            "soft VI (lse, Newton)",
            t_np,
            t_torch,
            (_rel(out.V, ref.V), "V, rel"),
            device,
            planner.name,
            krylov=[ref.krylov_iterations, out.krylov_iterations],
        )
    )

    data = make_demos(m, max(1, 100 * n * n // 4096))
    stats = SufficientStats.from_transitions(m, data)
    theta = logits_from_probs(0.9 * probs + 0.02)

    def gradient(dev: str) -> np.ndarray:
        return EDObjective(IRLDProblem.create(m, EstimatorConfig(device=dev)), stats)(theta).grad_theta

    with single_threaded_blas():
        g_np, t_np = fastest(lambda: gradient("cpu"), repeats)
    g_torch, t_torch = fastest(lambda: gradient(device), repeats)
    rows.append(_row(n, "ED value + gradient", t_np, t_torch, (_rel(g_torch, g_np), "grad, rel"), device, planner.name))

    def fit(dev: str) -> Any:
        return EDEstimator().fit(IRLDProblem.create(m, EstimatorConfig(device=dev, uncertainty="none")), data)

    with single_threaded_blas():
        e_np, t_np = fastest(lambda: fit("cpu"), repeats)
    e_torch, t_torch = fastest(lambda: fit(device), repeats)
    rows.append(
        _row(
            n,
            "ED fit (uncertainty none)",
            t_np,
            t_torch,
            (float(np.abs(e_torch.probs - e_np.probs).max()), "probs, abs"),
            device,
            planner.name,
            episodes=max(1, 100 * n * n // 4096),
            iterations=[e_np.iterations, e_torch.iterations],
            J=[max(e.extra.get("start_values", [np.nan])) for e in (e_np, e_torch)],
        )
    )
    if n * n > LU_MAX_STATES:  # the Laplace step's Krylov branch
        rows += laplace_rows(n, device, planner.name, m, stats, theta, repeats=repeats)
    return rows


def laplace_rows(n: int, device: str, name: str, m: TileMap, stats: Any, theta: np.ndarray, *, repeats: int) -> list[dict]:
    """The Laplace step on the Krylov branch of n x n, numpy against torch on ``device``: the
    forward sensitivities at the fixed point of ``theta``, then ``adjoint_neg_hessian`` there."""
    from irld_ros.core.estimators.laplace import adjoint_neg_hessian, krylov_solver
    from irld_ros.core.estimators.objective import EDObjective

    def objective(dev: str) -> EDObjective:
        return EDObjective(IRLDProblem.create(m, EstimatorConfig(device=dev)), stats)

    kernel = BellmanKernel.from_model(m.reward_of_state, state_outcome_probs(outcome_probs(theta), m.tile_of_state), successors(m), GAMMA)
    sol = solve_kernel(kernel, beta=BETA, backup="lse", tol=TOL, max_iter=100_000)
    args = {"Q": sol.Q, "V": sol.V, "pi": sol.pi, "beta": BETA, "backup": "lse", "method": "auto"}
    with single_threaded_blas():
        f_np, t_np = fastest(lambda: forward_value_sensitivities(kernel, **args), repeats)
    f_torch, t_torch = fastest(lambda: forward_value_sensitivities(kernel, **args, column_solver=krylov_solver(device)), repeats)
    diff = (_rel(f_torch.dV, f_np.dV), "dV, rel")
    columns = f_np.dV.shape[1] * 4 // 5  # the reduced columns solved (O - 1 of each row's O)
    rows = [_row(n, "Laplace: forward sensitivities (Krylov)", t_np, t_torch, diff, device, name, columns=columns, threads=KRYLOV_THREADS)]
    del f_np, f_torch
    with single_threaded_blas():
        H_np, t_np = fastest(lambda: adjoint_neg_hessian(objective("cpu"), theta), repeats)
    H_torch, t_torch = fastest(lambda: adjoint_neg_hessian(objective(device), theta), repeats)
    rows.append(_row(n, "Laplace: adjoint_neg_hessian", t_np, t_torch, (_rel(H_torch, H_np), "H, rel"), device, name))
    return rows


def warm_up(device: str, make_map: Callable[[int], TileMap]) -> None:
    """One small solve on ``device`` first, so no row pays for starting CUDA."""
    from irld_ros.core.planning_torch import TorchPlanner

    m = make_map(16)
    kernel = BellmanKernel.from_model(m.reward_of_state, state_outcome_probs(true_dynamics(m), m.tile_of_state), successors(m), GAMMA)
    TorchPlanner(kernel.layout, device).solve_kernel(kernel, beta=BETA, backup="lse", tol=TOL, max_iter=1000)
