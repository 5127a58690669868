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


def test_an_untaken_moves_claim_is_bounded_by_the_information_without_pooling() -> None:
    from irld_ros.core.dynamics import DirichletPrior
    from irld_ros.core.estimators.pooling import pooling_floor, pooling_hessian_block
    from irld_ros.core.estimators.uncertainty import laplace_uncertainty

    probs = slip_table(0.2)[None]  # one tile type, every move intended 0.8
    prior = DirichletPrior(np.full((1, 5, 5), 0.2), 0.5)
    data = np.zeros((25, 25))
    for a in (0, 1, 2, 4):  # up, down, left, stay: 200 transitions each; "right" none
        Jp = np.diag(probs[0, a]) - np.outer(probs[0, a], probs[0, a])
        data[a * 5 : (a + 1) * 5, a * 5 : (a + 1) * 5] = 200.0 * Jp
    Jp_all = np.zeros((25, 25))
    for a in range(5):
        Jp_all[a * 5 : (a + 1) * 5, a * 5 : (a + 1) * 5] = np.diag(probs[0, a]) - np.outer(probs[0, a], probs[0, a])
    strength = 20.0
    H = data + prior.strength * Jp_all - strength * pooling_hessian_block()
    pooled = laplace_uncertainty(H, probs, prior).prob_std
    unpooled = laplace_uncertainty(data + prior.strength * Jp_all, probs, prior).prob_std
    assert pooled[0, 3, 3] < 0.1 < unpooled[0, 3, 3]  # pooling alone would make "right" look known
    counts = np.array([[200.0, 200.0, 200.0, 0.0, 200.0]])
    factor = pooling_floor(H, probs, pooled, counts, strength, prior)
    np.testing.assert_allclose(factor[0, [0, 1, 2, 4]], 1.0)
    assert np.sqrt(factor[0, 3]) * pooled[0, 3, 3] == pytest.approx(unpooled[0, 3, 3], rel=1e-9)
    # a tile type with no transitions at all (avoided) is not this rule's
    np.testing.assert_allclose(pooling_floor(H, probs, pooled, np.zeros((1, 5)), strength, prior), 1.0)


def test_a_bad_side_the_person_never_tried_is_not_claimed_from_the_other_moves(monkeypatch) -> None:
    """Calibration test seed 5012 at 5 demonstrations: land's "right" (bad side, TV 0.5 from
    the pooled estimate) has no transitions; pooling alone made it look known (std 0.08)."""
    from irld_ros.core.config import EstimatorConfig
    from irld_ros.core.estimators import ed
    from irld_ros.core.fit import fit_dynamics
    from irld_ros.core.metrics import tv_distance
    from irld_ros.experiments.calibration import calibration_scenario

    scenario = calibration_scenario(5012, demos=5, length=15)
    land = scenario.tile_map.tile_names.index("land")
    data = scenario.simulation.transitions
    assert not np.any((scenario.tile_map.tile_of_state[data.s] == land) & (data.a == 3))
    for pose_only in (False, True):
        fit = fit_dynamics(scenario.tile_map, EstimatorConfig(), data.without_actions() if pose_only else data)[1]
        assert tv_distance(fit.probs, scenario.true_probs)[land, 3] > 0.4
        assert not fit.action_identifiable[land, 3]
        assert fit.action_identifiable[land, 1]  # "down", taken, is still claimed
    monkeypatch.setattr(ed, "pooling_floor", lambda *args, **kwargs: np.ones(np.shape(args[3])))
    fit = fit_dynamics(scenario.tile_map, EstimatorConfig(), data)[1]
    assert fit.action_identifiable[land, 3]  # what the rule removes
