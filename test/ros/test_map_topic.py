"""A map from the 'map' topic: nav2's unknown cells (-1) under the default occupancy_tiles."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid

from irld_ros.core.errors import MapError
from irld_ros.node.settings import NodeSettings, parse_occupancy_tiles
from irld_ros.ros.convert import grid_to_tile_map

DEFAULT = parse_occupancy_tiles(NodeSettings().occupancy_tiles)


def grid(values: list[list[int]]) -> OccupancyGrid:
    """An OccupancyGrid of ``values`` (TileMap rows, top first) at 1 m, frame 'map'."""
    v = np.asarray(values)
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.height, msg.info.width = v.shape
    msg.info.resolution = 1.0
    msg.info.origin.orientation.w = 1.0
    msg.data = v[::-1].reshape(-1).tolist()
    return msg


def tile_map(values: list[list[int]], mapping: dict[int, str] = DEFAULT):
    return grid_to_tile_map(grid(values), value_to_tile=mapping, goal=(0, 0), goal_reward=10.0, wrap=False)


def test_a_nav2_map_with_unknown_cells_loads_under_the_default_mapping():
    tm = tile_map([[0, 0, -1], [0, 100, -1], [0, 0, -1]])
    assert tm.tile_names == ("land", "pit", "unknown")
    assert [tm.tile_names[t] for t in tm.tiles[:, 2]] == ["unknown"] * 3
    assert tm.tile_names[tm.tiles[1, 1]] == "pit"


def test_the_tile_types_are_those_the_grid_has():
    assert tile_map([[0, 0], [100, 0]]).tile_names == ("land", "pit")  # no unknown cell: no 'unknown' tile type
    assert tile_map([[0, 0], [0, 0]]).tile_names == ("land",)


def test_an_unmapped_value_is_still_rejected_with_the_value():
    with pytest.raises(MapError, match=r"value 50 that occupancy_tiles does not map"):
        tile_map([[0, 50], [0, 0]])
