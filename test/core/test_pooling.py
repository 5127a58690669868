"""Partial pooling of a tile type's moves: an untaken action borrows from the others."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.dynamics import logits_from_probs, slip_table
from irld_ros.core.estimators.pooling import RELATIVE, pooling_log_prior


def test_the_pooling_gradient_matches_central_differences_and_ignores_shifts():
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(3, 5, 5))
    value, grad = pooling_log_prior(theta, 0.7)
    h = 1e-6
    numeric = np.zeros_like(theta)
    for i in np.ndindex(theta.shape):
        e = np.zeros_like(theta)
        e[i] = h
        numeric[i] = (pooling_log_prior(theta + e, 0.7)[0] - pooling_log_prior(theta - e, 0.7)[0]) / (2 * h)
    np.testing.assert_allclose(grad, numeric, atol=1e-7)
    assert pooling_log_prior(theta + rng.normal(size=(3, 5, 1)), 0.7)[0] == pytest.approx(value)
    assert pooling_log_prior(theta, 0.0) == (0.0, pytest.approx(np.zeros_like(theta)))


def test_moves_alike_in_the_relative_frame_cost_nothing():
    theta = logits_from_probs(slip_table(0.2))[None]  # every move: intended 0.8, perpendiculars 0.1
    value, grad = pooling_log_prior(theta, 5.0)
    assert value == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(grad, 0.0, atol=1e-9)
    assert RELATIVE[3].tolist() == [3, 0, 1, 2, 4]  # left: intended left, clockwise = up, back = right


def test_the_pooling_hessian_block_is_the_priors_curvature_on_every_tile_type() -> None:
    from irld_ros.core.estimators.pooling import pooling_hessian_block

    theta = np.random.default_rng(7).normal(size=(3, 5, 5))
    x = theta.reshape(-1)
    step = 1e-3  # the prior is quadratic: central differences are exact up to rounding
    H = np.empty((x.size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = step
        plus = pooling_log_prior((x + e).reshape(theta.shape), 2.5)[1].reshape(-1)
        minus = pooling_log_prior((x - e).reshape(theta.shape), 2.5)[1].reshape(-1)
        H[:, j] = (plus - minus) / (2 * step)
    expected = np.kron(np.eye(3), 2.5 * pooling_hessian_block())
    assert np.abs(pooling_hessian_block()).max() > 0.5
    assert np.abs(H - expected).max() <= 1e-9
