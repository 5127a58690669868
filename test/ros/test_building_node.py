"""A building map as map_file over Fast DDS: the person grid's own geometry on ~/capability_map
and the nav2 map's grid and frame exactly on ~/capability_map_fine."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, wait_for

from irld_ros import interfaces as I
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.gridworld import WALL
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.nav2 import OCCUPIED, UNKNOWN, load_nav2_map
from irld_ros.ros.convert import grid_values
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.runtime import LATCHED

ROOT = Path(__file__).resolve().parents[2]
BUILDING = ROOT / "maps" / "depot_building.yaml"
GOAL = (29.0, 10.5)  # the example's goal, map-frame metres


def f32(x: float) -> float:
    """What a float32 message field holds for ``x`` (MapMetaData.resolution is float32)."""
    return float(np.float32(x))


@pytest.mark.ros
def test_a_building_map_file_publishes_the_person_grid_and_the_nav2_grid(tmp_path):
    nav2 = load_nav2_map(ROOT / "maps" / "depot.yaml")
    tile_map = load_map(BUILDING)
    placement = tile_map.placement
    spinner = Spinner()
    try:
        overrides = [
            Parameter("map_file", value=str(BUILDING)),
            Parameter("frame_id", value="depot"),
            Parameter("state_dir", value=str(tmp_path)),
        ]
        spinner.add(EstimatorNode("building", context=spinner.context, parameter_overrides=overrides))
        client = spinner.node("building_client")
        listener = Listener(client, "/building")
        fine: list[OccupancyGrid] = []
        got = threading.Event()

        def on_fine(msg: OccupancyGrid) -> None:
            fine.append(msg)
            got.set()

        client.create_subscription(OccupancyGrid, "/building/" + I.CAPABILITY_MAP_FINE.name.removeprefix("~/"), on_fine, LATCHED)
        wait_for(lambda: listener.capability, 15, "the person-grid capability map")
        assert got.wait(15), "timed out after 15 s waiting for the fine capability map"

        coarse = listener.capability[0]
        H, W = tile_map.shape
        assert (coarse.info.width, coarse.info.height) == (W, H)
        assert coarse.info.resolution == f32(placement.cell_size)
        assert (coarse.info.origin.position.x, coarse.info.origin.position.y) == placement.origin
        assert coarse.header.frame_id == "depot"
        # a pose maps to the person cell through the published geometry, as it does in the map
        geometry = GridGeometry(
            H, W, resolution=placement.cell_size, origin_x=coarse.info.origin.position.x, origin_y=coarse.info.origin.position.y
        )
        cell = geometry.cell_of(*GOAL)
        assert cell is not None and tile_map.rewards[cell] > 0
        assert (grid_values(coarse)[tile_map.kind == WALL] == 100).all()

        msg = fine[-1]
        Hf, Wf = nav2.shape
        assert (msg.info.width, msg.info.height) == (Wf, Hf)
        assert msg.info.resolution == f32(nav2.resolution)
        assert (msg.info.origin.position.x, msg.info.origin.position.y) == nav2.origin[:2]
        assert msg.info.origin.orientation.w == 1.0 and msg.info.origin.orientation.z == 0.0  # the depot's yaw is 0
        assert msg.header.frame_id == "depot"
        data = np.asarray(msg.data, dtype=np.int64)
        expected = nav2.occupancy_grid_data
        assert (data[expected == OCCUPIED] == 100).all() and (data[expected == UNKNOWN] == -1).all()
        # no estimate yet: every free pixel of the world is unknown as its person cell is
        assert set(np.unique(data[(expected != OCCUPIED) & (expected != UNKNOWN)]).tolist()) <= {-1, 100}
    finally:
        spinner.close()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 7, 11])
def test_after_a_replay_the_node_publishes_what_the_offline_fit_of_the_bag_gives(tmp_path, seed):
    """Warm updates during the replay (every 150 transitions) may stop elsewhere in a flat
    region; once the data stop, the node refits them from scratch (refit_when_idle) and
    publishes the capability values and flags of ``irld-ros estimate`` on the same bag, and
    on ``~/capability_map_fine`` every free pixel of the stairs region shows the stairs'
    value: at least 80 (the person avoids them, stuck) where offline identifies them.
    Three people of 50 episodes each on the depot (floor, slow, stairs)."""
    from ros_util import replay_into_node

    from irld_ros.bags.demonstrations import read_demonstrations
    from irld_ros.bags.estimate import run_bag
    from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
    from irld_ros.node.capability import capability_grid

    bag = tmp_path / "depot.mcap"
    simulate_to_bag(SimulationSettings(map=str(BUILDING), seed=seed, demos=50), bag)
    run = run_bag(bag)
    assert run.truth is not None
    demos = read_demonstrations(bag)
    tile_map = demos.tile_map
    offline = capability_grid(tile_map, run.truth["estimates"]["ed"])
    spinner = Spinner()
    try:
        # the reorder window is wide for a loaded machine: this case is about warm and full
        # fits, not delivery skew between topics (one late episode command changes the data)
        params = [
            Parameter("map_file", value=str(BUILDING)),
            Parameter("update_every", value=150),
            Parameter("refit_when_idle", value=1.0),
            Parameter("reorder_window", value=2.0),
        ]
        listener, _ = replay_into_node(spinner, bag, tile_map, tmp_path, rate="100", params=params, client="building_replay_client")
        n = str(len(demos.transitions))
        wait_for(
            lambda: listener.diag().get("accepted_transitions") == n,
            10,
            f"the node to accept the bag's {n} transitions",
            detail=listener.diag,
        )

        def published() -> np.ndarray | None:
            return grid_values(listener.capability[-1]).reshape(tile_map.shape) if listener.capability else None

        def same() -> bool:
            grid = published()
            return grid is not None and bool(np.all((grid == -1) == (offline == -1)) and np.all(np.abs(grid - offline) <= 5))

        wait_for(same, 120, "the node's capability map to equal the offline fit's", detail=lambda: (published(), offline))
        assert (offline >= 0).any()  # something is known, so the comparison says something
        placement = load_map(BUILDING).placement
        assert placement is not None and placement.fine_tiles is not None
        stairs = tile_map.tile_names.index("stairs")
        known = offline[tile_map.tiles == stairs]
        assert (known >= 80).all() or (known == -1).all(), f"offline publishes the stairs stuck or unknown (seed {seed})"
        free = (placement.fine.values != OCCUPIED) & (placement.fine.values != UNKNOWN)
        stairs_px = free & (placement.fine_tiles == stairs)
        assert stairs_px.sum() > 1000

        def fine_now() -> np.ndarray | None:
            return grid_values(listener.capability_fine[-1]) if listener.capability_fine else None

        def fine_matches() -> bool:
            fine = fine_now()
            return fine is not None and bool(np.array_equal(fine, placement.fine_capability(published())))

        wait_for(fine_matches, 30, "the fine map of the last capability map", detail=fine_now)
        fine = fine_now()
        # stuck where offline identifies them, else unknown: never the floor's value
        grid = published()
        assert grid is not None and fine is not None
        node_stairs = int(grid[tile_map.tiles == stairs][0])
        assert (node_stairs >= 80) == (known[0] >= 80) and (fine[stairs_px] == node_stairs).all(), np.unique(fine[stairs_px])
        if seed == 3:
            assert known[0] >= 80, "offline identifies the stuck stairs (seed 3, 50 episodes)"
    finally:
        spinner.close()
