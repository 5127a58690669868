"""Shared fitting machinery: L-BFGS maximisation and assembling an :class:`Estimate`."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import scipy.optimize

from ..dynamics import outcome_probs
from .base import Estimate, IRLDProblem
from .uncertainty import finite_difference_hessian, laplace_uncertainty


def lbfgs_maximize(fun: Callable[[np.ndarray], tuple[float, np.ndarray]], x0: np.ndarray, *, max_iter: int) -> scipy.optimize.OptimizeResult:
    """Maximise ``fun`` (value, gradient) with L-BFGS from ``x0``."""

    def neg(x: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad = fun(x)
        return -value, -grad

    return scipy.optimize.minimize(neg, x0, jac=True, method="L-BFGS-B", options={"maxiter": max_iter, "gtol": 1e-7, "ftol": 1e-13, "maxcor": 20})


def assemble_estimate(
    method: str,
    problem: IRLDProblem,
    theta: np.ndarray,
    *,
    grad_theta: Callable[[np.ndarray], np.ndarray],
    terms: dict[str, float],
    reward: np.ndarray,
    iterations: int,
    converged: bool,
    message: str,
    t0: float,
    Q0: np.ndarray | None = None,
    extra: dict | None = None,
) -> Estimate:
    """Estimate with the induced Q / V / pi and Laplace uncertainty at ``theta``.

    ``grad_theta`` is the exact gradient of J in theta (the reward held fixed); the
    observed information is its finite-difference Jacobian.
    """
    probs = outcome_probs(theta)
    vi = problem.solve(probs, R=reward, Q0=Q0)
    K = probs.shape[0]
    if problem.config.uncertainty == "laplace":
        H = -finite_difference_hessian(lambda x: grad_theta(x.reshape(theta.shape)).reshape(-1), theta.reshape(-1))
        prob_std, share = laplace_uncertainty(H, probs, problem.prior)
    else:
        prob_std, share = np.full(probs.shape, np.nan), np.full(K, np.nan)
    identifiable = np.nan_to_num(share, nan=0.0) >= problem.config.identifiable_share
    return Estimate(
        method=method,
        tile_names=problem.tile_map.tile_names,
        theta=theta,
        probs=probs,
        prob_std=prob_std,
        information_share=share,
        identifiable=identifiable,
        reward=reward,
        Q=vi.Q,
        V=vi.V,
        pi=vi.pi,
        log_likelihood=dict(terms),
        iterations=iterations,
        converged=converged,
        wall_time_s=time.perf_counter() - t0,
        message=message,
        extra=extra or {},
    )
