"""Maps: nav2's unknown cells (-1) outside the person's world under the default occupancy_tiles, and the capability map's load time."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from rclpy.clock import Clock
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, call_trigger, wait_for

from irld_ros.core.errors import MapError
from irld_ros.core.gridworld import OUTSIDE, WORLD, successors
from irld_ros.node.capability import capability_grid
from irld_ros.node.settings import NodeSettings, parse_occupancy_tiles
from irld_ros.ros.convert import grid_to_tile_map
from irld_ros.ros.estimator_node import EstimatorNode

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


def test_unknown_cells_of_a_nav2_map_are_outside_the_persons_world_by_default():
    tm = tile_map([[0, 0, -1], [0, 100, -1], [0, 0, -1]])
    assert tm.tile_names == ("land", "pit")
    assert tm.kind[:, 2].tolist() == [OUTSIDE] * 3 and (tm.kind[:, :2] == WORLD).all()
    assert tm.tile_names[tm.tiles[1, 1]] == "pit"
    succ = successors(tm)
    assert succ[tm.state_of(0, 1), 1] == tm.state_of(0, 1)  # a move into unknown space stays
    assert not any(tm.kind[r, c] == OUTSIDE for r, c in tm.starts)
    assert capability_grid(tm, None)[:, 2].tolist() == [-1, -1, -1]
    # mapped explicitly, -1 is a tile type like any other
    assert tile_map([[0, -1], [0, 0]], {0: "land", -1: "unknown"}).tile_names == ("land", "unknown")
    with pytest.raises(MapError, match="only unknown cells"):
        tile_map([[-1, -1], [-1, -1]])


def test_the_tile_types_are_those_the_grid_has():
    assert tile_map([[0, 0], [100, 0]]).tile_names == ("land", "pit")
    assert tile_map([[0, 0], [0, 0]]).tile_names == ("land",)


def test_an_unmapped_value_is_still_rejected_with_the_value():
    with pytest.raises(MapError, match=r"value 50 that occupancy_tiles does not map"):
        tile_map([[0, 50], [0, 0]])


def stamp_ns(t) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


@pytest.mark.ros
def test_the_capability_maps_load_time_is_when_the_map_was_loaded(tmp_path):
    """info.map_load_time stays the map's load time while header.stamp follows the estimate."""
    spinner = Spinner()
    try:
        clock = Clock()
        before = clock.now().nanoseconds
        overrides = [Parameter("map_file", value="designed"), Parameter("state_dir", value=str(tmp_path))]
        spinner.add(EstimatorNode("load_time", context=spinner.context, parameter_overrides=overrides))
        loaded = clock.now().nanoseconds
        client = spinner.node("load_time_client")
        listener = Listener(client, "/load_time")
        wait_for(lambda: listener.capability, 10, "the first capability map")
        first = listener.capability[0]
        assert before <= stamp_ns(first.info.map_load_time) <= loaded
        response = call_trigger(client, "/load_time/reset")  # publishes the (empty) estimate again, stamped now
        assert response.success, response.message
        wait_for(lambda: len(listener.capability) > 1, 10, "the capability map after the reset")
        again = listener.capability[-1]
        assert again.info.map_load_time == first.info.map_load_time
        assert stamp_ns(again.header.stamp) > loaded
    finally:
        spinner.close()
