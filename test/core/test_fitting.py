"""L-BFGS in preconditioned coordinates (core.estimators.fitting)."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.estimators.fitting import hessian_preconditioner, lbfgs_maximize, newton_first_step_scale


def quadratic(H: np.ndarray, x_star: np.ndarray, calls: list[np.ndarray]):  # type: ignore[no-untyped-def]
    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        calls.append(x.copy())
        d = x - x_star
        return -0.5 * float(d @ H @ d), -(H @ d)

    return fun


def problem(n: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n), rng.normal(size=n)


@pytest.mark.parametrize("distance", [0.3, 0.9])  # max |g_y| above the whitened gtol 0.03; ||g_y|| below 1
def test_a_warm_start_whitened_by_the_exact_hessian_takes_the_newton_step_first(distance):
    # an online update: the last estimate's Hessian whitens y, and the new optimum is a short Newton step away
    H, x_star = problem()
    L = hessian_preconditioner(H, floor=0.0)
    assert L is not None
    direction = np.linalg.solve(L.T, np.ones(x_star.size) / np.sqrt(x_star.size))  # unit length in y
    x0 = x_star + distance * direction
    calls: list[np.ndarray] = []
    res = lbfgs_maximize(quadratic(H, x_star, calls), x0, max_iter=50, scale=L)
    np.testing.assert_allclose(res.x, x_star, atol=1e-10)
    assert len(calls) == 2  # x0, then the Newton step, accepted: no overshoot to back off from
    assert res.nit == 1


def test_the_first_step_scale_is_the_whitened_gradient_norm_below_one():
    assert newton_first_step_scale(np.array([0.03, 0.04])) == pytest.approx(0.05)
    assert newton_first_step_scale(np.array([3.0, 4.0])) == 1.0
    assert newton_first_step_scale(np.zeros(3)) == 1.0
    assert newton_first_step_scale(np.array([np.nan, 0.1])) == 1.0


def test_the_result_is_in_the_original_coordinates_with_the_gradient_of_minus_j():
    H, x_star = problem(seed=1)
    L = hessian_preconditioner(H, floor=0.0)
    x0 = x_star + 0.01
    res = lbfgs_maximize(quadratic(H, x_star, []), x0, max_iter=50, scale=L)
    d = res.x - x_star
    np.testing.assert_allclose(res.jac, H @ d, atol=1e-9)  # minimize's jac: of -J, in x
