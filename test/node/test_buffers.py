"""The node's ROS-free parts: the bounded buffer, settings, capability (pairing: test/core/test_pairing.py)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import Estimate
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.pairing import PairingSettings
from irld_ros.interfaces import BUFFER_OVERFLOW
from irld_ros.node import buffers as B
from irld_ros.node.capability import capability_grid, tile_capability
from irld_ros.node.settings import NodeSettings, check_setting, parse_occupancy_tiles, setting_info


def test_node_pairing_parameters_default_to_the_one_pairing_settings():
    """The node and the bag reader pair with the same defaults (core.pairing.PairingSettings)."""
    assert PairingSettings.of(NodeSettings()) == PairingSettings()
    for name in ("stay_speed", "pairing_tolerance", "episode_gap", "max_pending"):
        assert setting_info(name)["default"] == getattr(PairingSettings(), name), name


def test_buffer_bound_and_forgetting_weights():
    rejected: Counter = Counter()
    buf = B.TransitionBuffer(3, rejected)
    for i in range(5):
        buf.append(B.TransitionRecord(i, i, 0, i + 1, 0, i))
    assert len(buf) == 3 and rejected[BUFFER_OVERFLOW] == 2 and buf.last_seq == 4
    data = buf.transitions(forgetting_factor=0.5)
    assert data.s.tolist() == [2, 3, 4]
    np.testing.assert_allclose(data.weight, [0.25, 0.5, 1.0])
    assert buf.transitions(forgetting_factor=1.0).weight.tolist() == [1.0, 1.0, 1.0]


def test_settings_validation_names_the_value():
    with pytest.raises(ParameterError, match=r"forgetting_factor must be >= 0.5, got 0.1"):
        check_setting("forgetting_factor", 0.1)
    with pytest.raises(ParameterError, match=r"update_every must be an integer, got 2.5"):
        check_setting("update_every", 2.5)
    with pytest.raises(ParameterError, match=r"occupancy_tiles entry 'x:land'"):
        NodeSettings(occupancy_tiles="0:land,x:land").validate()
    assert parse_occupancy_tiles("0:land, 100:pit,50:mud") == {0: "land", 100: "pit", 50: "mud"}


def _estimate(probs: np.ndarray, identifiable) -> Estimate:
    K = probs.shape[0]
    z = np.zeros(0)
    return Estimate("mle", ("land", "pit"), probs, probs, probs, np.ones(K), np.array(identifiable), z, z, z, z, {}, 0, True, 0.0)


def test_capability_mapping_is_as_documented():
    land = np.full((5, 5), 0.05)
    np.fill_diagonal(land, 0.8)
    pit = np.full((5, 5), 0.0)
    pit[:, 4] = 1.0
    probs = np.stack([land, pit])
    assert tile_capability(_estimate(probs, [True, True]), 2).tolist() == [20, 100]
    assert tile_capability(_estimate(probs, [True, False]), 2).tolist() == [20, -1]
    assert tile_capability(None, 2).tolist() == [-1, -1]
    grid = capability_grid(designed_map(), _estimate(probs, [True, True]))
    assert grid[3, 2] == 100 and grid[0, 0] == 20 and grid[3, 3] == 20
