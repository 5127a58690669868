"""Maps: nav2's unknown cells (-1) outside the person's world under the default occupancy_tiles, the capability map's load time,
and a map OccupancyGrid read as nav2 occupancy with a regions OccupancyGrid (the building maps' rule)."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from rclpy.clock import Clock
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, call_trigger, wait_for

from irld_ros.core.errors import MapError, ParameterError
from irld_ros.core.gridworld import OUTSIDE, WALL, WORLD, successors
from irld_ros.node.capability import capability_grid
from irld_ros.node.settings import NodeSettings, check_setting, parse_occupancy_tiles
from irld_ros.ros.convert import grid_to_tile_map, grids_to_building_map, nav2_map_of_grid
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


# ------------------------------------------------------------ map + regions topics


def regions_pair(values: list[list[int]], labels: list[list[int]], *, cell_size: float = 0.0, goal=(0.5, 2.5)):
    return grids_to_building_map(
        grid(values), grid(labels), value_to_tile={0: "floor", 7: "mud"}, goal=goal, goal_reward=10.0, cell_size=cell_size
    )


def test_with_regions_the_map_is_nav2_occupancy_and_the_regions_tile_types():
    tm = regions_pair([[0, 0, 100], [0, 100, -1], [0, 0, 0]], [[0, 7, 7], [0, 7, 0], [7, 7, 0]])
    assert tm.tile_names == ("floor", "mud") and tm.shape == (3, 3)
    assert tm.kind.tolist() == [[WORLD, WORLD, WALL], [WORLD, WALL, OUTSIDE], [WORLD, WORLD, WORLD]]
    assert tm.tile_names[tm.tiles[0, 1]] == "mud" and tm.tile_names[tm.tiles[2, 2]] == "floor"
    assert tm.rewards[0, 0] == 10.0 and tm.placement.cell_size == 1.0 and tm.placement.fine.shape == (3, 3)
    assert capability_grid(tm, None)[1].tolist() == [-1, 100, -1]  # wall 100, unknown -1


def test_a_coarser_cell_size_coarsens_the_map_by_the_building_rule():
    walls = np.zeros((4, 4), dtype=int)
    walls[:, 1] = 100  # a wall one pixel thin between columns 0 and 2
    tm = regions_pair(walls.tolist(), np.zeros((4, 4), dtype=int).tolist(), cell_size=2.0, goal=(3.0, 3.0))
    assert tm.shape == (2, 2) and (tm.kind == WORLD).all()
    assert tm.closed[0, 0, 1] and tm.closed[0, 1, 3]  # the thin wall closes the move between the cells


@pytest.mark.parametrize(
    ("labels", "kwargs", "message"),
    [
        ([[0, 3], [0, 0]], {}, r"regions OccupancyGrid has value 3 that region_tiles does not map \(it maps \[0, 7\]\)"),
        ([[0, 0, 0], [0, 0, 0]], {}, "regions OccupancyGrid is 3 x 2 cells, the map is 2 x 2"),
        ([[0, 0], [0, 0]], {"goal": (1.5, 1.5)}, r"goal \(1.5, 1.5\) m is in a wall"),
        ([[0, 0], [0, 0]], {"goal": (9.0, 0.5)}, r"goal \(9, 0.5\) m is off the map"),
        ([[0, 0], [0, 0]], {"cell_size": 0.5}, "map topic: cell_size 0.5 m must be at least the map's resolution 1.0 m"),
    ],
)
def test_bad_regions_are_one_sentence(labels, kwargs, message):
    with pytest.raises(MapError, match=message) as info:
        regions_pair([[0, 100], [0, 0]], labels, **kwargs)
    assert "\n" not in str(info.value)


def test_regions_on_another_grid_or_a_map_value_outside_nav2_occupancy_are_refused():
    moved = grid([[0, 0], [0, 0]])
    moved.info.origin.position.x = 0.5
    with pytest.raises(MapError, match="regions OccupancyGrid lies elsewhere than the map"):
        grids_to_building_map(grid([[0, 0], [0, 0]]), moved, value_to_tile={0: "floor"}, goal=(0.5, 0.5), goal_reward=1.0, cell_size=0)
    with pytest.raises(MapError, match="map OccupancyGrid has value 120, not a nav2 occupancy"):
        regions_pair([[0, 120], [0, 0]], [[0, 0], [0, 0]])
    with pytest.raises(ParameterError, match="region_tiles entry 'x' must be 'value:name'"):
        check_setting("region_tiles", "x")


def test_the_float32_resolution_is_read_as_the_map_files_decimal():
    msg = grid([[0, 0], [0, 0]])
    msg.info.resolution = float(np.float32(0.05))
    assert nav2_map_of_grid(msg).resolution == 0.05
