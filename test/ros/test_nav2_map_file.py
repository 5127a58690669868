"""A bare nav2 map_server YAML as map_file over Fast DDS: the node waits for the latched goal
topic, builds the building map of that file with the goal, refuses a goal in a wall in one
sentence (diagnostics), and a new goal is a new task of the same map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, wait_for

from irld_ros.core.geometry import map_geometry
from irld_ros.core.gridworld import WALL
from irld_ros.core.maps.load import load_map
from irld_ros.ros.convert import grid_values
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.runtime import LATCHED

pytestmark = pytest.mark.ros

NAV2 = Path(__file__).resolve().parents[1] / "fixtures" / "nav2"
DEPOT = NAV2 / "depot.yaml"


def goal(x: float, y: float, frame: str = "map") -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.w = 1.0
    return msg


def test_a_nav2_map_file_takes_its_goal_from_the_goal_topic(tmp_path):
    expected = load_map(DEPOT, goal=(29.0, 10.5, 4.0))
    geometry = map_geometry(expected)
    r, c = np.argwhere(expected.kind == WALL)[0]
    wall_x, wall_y = geometry.cell_center(int(r), int(c))
    spinner = Spinner()
    try:
        overrides = [
            Parameter("map_file", value=str(DEPOT)),
            Parameter("goal_reward", value=4.0),
            Parameter("method", value="mle"),
            Parameter("state_dir", value=str(tmp_path)),
            Parameter("diagnostics_period", value=0.1),
        ]
        node = spinner.add(EstimatorNode("nav2_file", context=spinner.context, parameter_overrides=overrides))
        client = spinner.node("nav2_file_client")
        listener = Listener(client, "/nav2_file")
        goal_pub = client.create_publisher(PoseStamped, "goal", LATCHED)
        wait_for(lambda: listener.diag(), 15, "diagnostics of the node")
        assert (
            "waiting for a goal on the 'goal' topic (or goal_candidates) for map_file" in listener.diag()["_message"]
            and not listener.capability
        )

        goal_pub.publish(goal(wall_x, wall_y))
        wait_for(lambda: "last_map_rejection" in listener.diag(), 15, "the goal in a wall to be rejected", detail=listener.diag)
        rejection = listener.diag()["last_map_rejection"]
        assert "m is in a wall" in rejection and "depot.yaml" in rejection and "\n" not in rejection
        assert not listener.capability

        goal_pub.publish(goal(29.0, 10.5))
        wait_for(lambda: listener.capability, 15, "the capability map of the nav2 map", detail=listener.diag)
        msg = listener.capability[-1]
        H, W = expected.shape
        assert (msg.info.width, msg.info.height) == (W, H) and msg.info.resolution == 0.5
        assert (msg.info.origin.position.x, msg.info.origin.position.y) == (geometry.origin_x, geometry.origin_y)
        assert (grid_values(msg)[expected.kind == WALL] == 100).all()
        tm = node.runtime.controller.ingest.tile_map
        np.testing.assert_array_equal(tm.rewards, expected.rewards)
        assert tm.tile_names == ("floor",)

        goal_pub.publish(goal(20.0, 10.0))  # a new goal on the same map: a new task, nothing reset
        wait_for(lambda: listener.diag().get("tasks") == "2", 15, "the new goal's task", detail=listener.diag)
        moved = node.runtime.controller.ingest.tile_map.rewards
        assert moved[geometry.cell_of(20.0, 10.0)] == 4.0 and moved[geometry.cell_of(29.0, 10.5)] == 0.0
        assert "last_map_rejection" not in listener.fresh_diag()
    finally:
        spinner.close()
