"""Shared checks of ED objectives for the tests in test/core."""

from __future__ import annotations

import numpy as np
import pytest


def assert_gradient_matches_central_differences(objective, theta: np.ndarray, out, h: float = 1e-5) -> None:
    """``out`` (``objective(theta)``) has the exact gradient in theta and beta: each entry within
    1e-6 (relative) of central differences of the objective's value with step ``h``."""

    def value(t, **kw):
        return objective(t, need_grad=False, update_warm_start=False, **kw).value

    numeric = np.zeros_like(theta)
    for idx in np.ndindex(theta.shape):
        e = np.zeros_like(theta)
        e[idx] = h
        numeric[idx] = (value(theta + e) - value(theta - e)) / (2 * h)
    assert np.max(np.abs(out.grad_theta - numeric)) < 1e-6 * max(1.0, np.max(np.abs(numeric)))
    b = objective.beta
    assert out.grad_beta == pytest.approx((value(theta, beta=b + h) - value(theta, beta=b - h)) / (2 * h), rel=1e-6)
