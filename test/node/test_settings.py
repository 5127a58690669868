"""The node's settings (irld_ros.node.settings): the pairing settings are PairingSettings' own."""

from __future__ import annotations

import pytest

from irld_ros.core.config import settings_info
from irld_ros.core.errors import ParameterError
from irld_ros.core.pairing import PAIRING_NAMES, PairingSettings
from irld_ros.node.settings import SETTING_NAMES, NodeSettings, setting_info


@pytest.mark.parametrize(
    ("name", "value"), [("episode_gap", 1e-4), ("pairing_tolerance", 50.0), ("max_pending", 5_000_000), ("stay_speed", 1e7)]
)
def test_the_node_and_the_bag_reader_refuse_the_same_pairing_values(name, value):
    """One declaration: a value the node refuses is refused offline with the same sentence."""
    with pytest.raises(ParameterError) as offline:
        PairingSettings(**{name: value})
    with pytest.raises(ParameterError) as online:
        NodeSettings().with_updates(**{name: value})
    assert str(offline.value) == str(online.value)
    assert setting_info(name) | {"type": None} == settings_info(PairingSettings, name, "pairing setting") | {"type": None}


def test_every_pairing_setting_is_a_node_setting_with_the_same_default():
    assert set(PAIRING_NAMES) <= set(SETTING_NAMES)
    assert PairingSettings.of(NodeSettings()) == PairingSettings()
