"""The capability map claims only what is identified: every move its value summarises."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.estimators import Estimate
from irld_ros.core.maps.thesis import designed_map
from irld_ros.interfaces import UNKNOWN
from irld_ros.node.capability import capability_grid, tile_capability, tile_capability_std


def estimate(action_identifiable: np.ndarray, prob_std: float = 0.1) -> Estimate:
    """A two-tile-type estimate (land moves as intended, pit stays) with the given per-action flags."""
    K = action_identifiable.shape[0]
    probs = np.zeros((K, 5, 5))
    probs[0] = np.eye(5)
    probs[1:, :, 4] = 1.0
    z = np.zeros(1)
    flags = np.asarray(action_identifiable, dtype=bool)
    return Estimate(
        "ed",
        ("land", "pit"),
        probs,
        probs,
        np.full((K, 5, 5), prob_std),
        np.ones(K),
        flags[:, :4].all(axis=1),
        z,
        z,
        z,
        z,
        {},
        0,
        True,
        0.0,
        action_identifiable=flags,
    )


def test_a_tile_type_with_every_move_identified_gets_its_value():
    est = estimate(np.ones((2, 5), dtype=bool))
    assert tile_capability(est, 2).tolist() == [0, 100]


def test_one_unidentified_move_makes_the_cell_unknown_an_unidentified_stay_does_not():
    flags = np.ones((2, 5), dtype=bool)
    flags[0, 3] = False  # land-left never informed
    flags[1, 4] = False  # pit-stay never informed: not part of the capability value
    est = estimate(flags)
    assert tile_capability(est, 2).tolist() == [UNKNOWN, 100]
    grid = capability_grid(designed_map(), est)
    assert set(np.unique(grid)) == {UNKNOWN, 100}


def test_the_capability_std_is_the_four_moves_std_in_percent_and_unknown_where_the_value_is():
    flags = np.ones((2, 5), dtype=bool)
    flags[1, 0] = False
    est = estimate(flags, prob_std=0.1)
    # 100 * sqrt(4 * 0.1^2) / 4 = 5
    assert tile_capability_std(est, 2).tolist() == [5, UNKNOWN]
    assert tile_capability_std(None, 2).tolist() == [UNKNOWN, UNKNOWN]


def test_the_interval_of_a_probability_is_p_plus_minus_z_std_inside_0_1():
    est = estimate(np.ones((2, 5), dtype=bool), prob_std=0.1)
    lower, upper = est.interval(0.9)
    assert upper[0, 0, 0] == 1.0 and lower[0, 0, 0] == pytest.approx(1.0 - 0.1644854, abs=1e-6)
    assert lower[0, 0, 1] == 0.0 and upper[0, 0, 1] == pytest.approx(0.1644854, abs=1e-6)
