"""The ``regions`` OccupancyGrid over Fast DDS: the nav2 depot published as ``map`` with its
speed mask as ``regions`` makes the person grid a building map of the same files makes, on
``~/capability_map`` at ``cell_size`` and on ``~/capability_map_fine`` at the map's own grid
and frame; a regions grid with an unmapped value or of another size is one sentence in the
diagnostics, and nothing is estimated."""

from __future__ import annotations

import array
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from PIL import Image
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, wait_for

from irld_ros import interfaces as I
from irld_ros.core.gridworld import WALL
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.nav2 import OCCUPIED, UNKNOWN, load_nav2_map
from irld_ros.ros.convert import grid_values
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.runtime import LATCHED

pytestmark = pytest.mark.ros

NAV2 = Path(__file__).resolve().parents[1] / "fixtures" / "nav2"
GOAL = (29.0, 10.5)
SLOW = 50
"""The regions grid's value of the speed mask's zones (grey 127 and 191)."""


def f32(x: float) -> float:
    return float(np.float32(x))


def occupancy_grid(values: np.ndarray, nav2, frame: str = "map") -> OccupancyGrid:
    """``values`` (image order, top row first) on the nav2 map's grid."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.height, msg.info.width = (int(n) for n in values.shape)
    msg.info.resolution = nav2.resolution
    msg.info.origin.position.x, msg.info.origin.position.y = nav2.origin[:2]
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", np.ascontiguousarray(values[::-1], dtype=np.int8).tobytes())
    return msg


def goal(x: float, y: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "map"
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.w = 1.0
    return msg


def test_map_and_regions_topics_make_the_building_person_grid(tmp_path):
    nav2 = load_nav2_map(NAV2 / "depot.yaml")
    grey = np.asarray(Image.open(NAV2 / "depot_speed.pgm").convert("L"))
    regions = np.where(np.isin(grey, (127, 191)), SLOW, 0)
    building = tmp_path / "depot_regions.yaml"
    legend = {0: "floor", 127: "slow", 191: "slow", 205: "floor", 254: "floor"}  # as region_tiles: every value a tile type
    doc = {"map": str(NAV2 / "depot.yaml"), "regions": [{"image": str(NAV2 / "depot_speed.pgm"), "legend": legend}]}
    building.write_text(yaml.safe_dump(doc | {"goals": [{"position": list(GOAL), "reward": 10}]}))
    expected = load_map(building)

    spinner = Spinner()
    try:
        overrides = [
            Parameter("region_tiles", value=f"0:floor,{SLOW}:slow"),
            Parameter("cell_size", value=0.5),
            Parameter("method", value="mle"),
            Parameter("state_dir", value=str(tmp_path / "state")),
            Parameter("diagnostics_period", value=0.1),
        ]
        node = spinner.add(EstimatorNode("regions", context=spinner.context, parameter_overrides=overrides))
        client = spinner.node("regions_client")
        listener = Listener(client, "/regions")
        fine: list[OccupancyGrid] = []
        got_fine = threading.Event()

        def on_fine(msg: OccupancyGrid) -> None:
            fine.append(msg)
            got_fine.set()

        client.create_subscription(OccupancyGrid, "/regions/" + I.CAPABILITY_MAP_FINE.name.removeprefix("~/"), on_fine, LATCHED)
        map_pub = client.create_publisher(OccupancyGrid, I.MAP.name, LATCHED)
        goal_pub = client.create_publisher(PoseStamped, I.GOAL.name, LATCHED)
        regions_pub = client.create_publisher(OccupancyGrid, I.REGIONS.name, LATCHED)
        wait_for(lambda: listener.diag(), 15, "diagnostics of the node")

        def rejected(n: int) -> str:
            wait_for(lambda: int(listener.diag().get("rejected.invalid_map", "0")) >= n, 15, f"rejection {n}", detail=listener.diag)
            return listener.fresh_diag()["last_map_rejection"]

        # a region value region_tiles does not map: one sentence, nothing estimated
        regions_pub.publish(occupancy_grid(np.where(regions == SLOW, 77, 0), nav2))
        wait_for(lambda: listener.diag().get("received.regions") == "1", 15, "the regions message", detail=listener.diag)
        map_pub.publish(occupancy_grid(nav2.values, nav2))
        goal_pub.publish(goal(*GOAL))
        reason = rejected(1)
        assert "value 77 that region_tiles does not map" in reason and "\n" not in reason
        # regions of another size than the map
        regions_pub.publish(occupancy_grid(np.zeros((10, 12)), nav2))
        reason = rejected(2)
        assert "regions OccupancyGrid is 12 x 10 cells, the map is 604 x 307" in reason
        assert not listener.capability and not fine and node.runtime.controller.ingest.tile_map is None

        regions_pub.publish(occupancy_grid(regions, nav2))
        wait_for(lambda: listener.capability, 15, "the person-grid capability map", detail=listener.diag)
        assert got_fine.wait(15), "timed out after 15 s waiting for the fine capability map"

        tm = node.runtime.controller.ingest.tile_map
        assert tm.tile_names == expected.tile_names == ("floor", "slow")
        for key in ("tiles", "kind", "closed", "rewards"):
            np.testing.assert_array_equal(getattr(tm, key), getattr(expected, key), err_msg=key)
        coarse = listener.capability[-1]
        H, W = expected.shape
        assert (coarse.info.width, coarse.info.height) == (W, H) and coarse.info.resolution == f32(0.5)
        assert (coarse.info.origin.position.x, coarse.info.origin.position.y) == nav2.origin[:2]
        assert coarse.header.frame_id == "map"
        assert (grid_values(coarse)[expected.kind == WALL] == 100).all()

        msg = fine[-1]
        assert (msg.info.width, msg.info.height) == (nav2.shape[1], nav2.shape[0])
        assert msg.info.resolution == f32(nav2.resolution)
        assert (msg.info.origin.position.x, msg.info.origin.position.y) == nav2.origin[:2]
        assert msg.info.origin.orientation.w == 1.0 and msg.header.frame_id == "map"
        data = np.asarray(msg.data, dtype=np.int64)
        assert (data[nav2.occupancy_grid_data == OCCUPIED] == 100).all()
        assert (data[nav2.occupancy_grid_data == UNKNOWN] == -1).all()
        assert "last_map_rejection" not in listener.fresh_diag()
    finally:
        spinner.close()
