"""Map input over DDS: a grid beyond the cell bound is refused at once with bounded memory
and the node keeps serving; a rejected map or goal is forgotten alone, so a valid one that
follows pairs with the latched other without being published again; the reason is in the
diagnostics."""

from __future__ import annotations

import array
import resource

import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, wait_for

from irld_ros.core.bounds import MAX_CELLS
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.runtime import LATCHED

pytestmark = pytest.mark.ros


def _grid(side: int = 6, value: int = 0) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.width = msg.info.height = side
    msg.info.resolution = 1.0
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", bytes([value & 0xFF]) * (side * side))
    return msg


def _goal(x: float = 5.5, y: float = 5.5, frame: str = "map") -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.w = 1.0
    return msg


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@pytest.fixture()
def node_and_client(tmp_path):
    spinner = Spinner()
    overrides = [
        Parameter("method", value="mle"),
        Parameter("state_dir", value=str(tmp_path / "state")),
        Parameter("diagnostics_period", value=0.1),
    ]
    spinner.add(EstimatorNode("map_inputs", context=spinner.context, parameter_overrides=overrides))
    client = spinner.node("map_inputs_client")
    listener = Listener(client, "/map_inputs")
    map_pub = client.create_publisher(OccupancyGrid, "map", LATCHED)
    goal_pub = client.create_publisher(PoseStamped, "goal", LATCHED)
    wait_for(lambda: listener.diag(), 15, "diagnostics of the node")
    yield listener, map_pub, goal_pub
    spinner.close()


def _rejections(listener: Listener) -> int:
    return int(listener.diag().get("rejected.invalid_map", "0"))


def test_huge_grid_is_refused_quickly_with_bounded_memory_and_the_node_keeps_serving(node_and_client):
    listener, map_pub, goal_pub = node_and_client
    goal_pub.publish(_goal())
    side = 5000
    assert side * side > MAX_CELLS
    huge = _grid(side)
    rss_before = _rss_mb()
    map_pub.publish(huge)
    wait_for(lambda: _rejections(listener) == 1, 30, "the 5000 x 5000 grid to be rejected", detail=listener.diag)
    diag = listener.fresh_diag()
    assert "25000000 cells, more than the bound of 4000000" in diag["last_map_rejection"]
    assert "more than the bound" in diag["_message"] and diag["_level"] == "1"
    # the node (in this process) grew by little more than the message itself (25 MB, a few copies)
    assert _rss_mb() - rss_before < 400
    del huge
    # it keeps serving: the valid map that follows pairs with the latched goal
    map_pub.publish(_grid())
    wait_for(lambda: listener.diag().get("map") == "map_topic 6x6", 15, "the valid map after the huge one", detail=listener.diag)
    diag = listener.fresh_diag()
    assert "last_map_rejection" not in diag and diag["_level"] == "1"  # WARN: no estimate yet


def test_bad_map_then_good_map_is_accepted_without_republishing_the_goal(node_and_client):
    listener, map_pub, goal_pub = node_and_client
    goal_pub.publish(_goal())
    map_pub.publish(_grid(value=55))  # a value occupancy_tiles does not map
    wait_for(lambda: _rejections(listener) == 1, 15, "the bad map to be rejected", detail=listener.diag)
    assert "value 55" in listener.fresh_diag()["last_map_rejection"]
    map_pub.publish(_grid())
    wait_for(lambda: listener.diag().get("map") == "map_topic 6x6", 15, "the good map after the bad one", detail=listener.diag)
    # and a bad goal is forgotten alone: the map stays, a good goal after it makes a new map
    goal_pub.publish(_goal(frame="odom"))
    wait_for(lambda: _rejections(listener) == 2, 15, "the goal in another frame to be rejected", detail=listener.diag)
    assert "differs from the map's" in listener.fresh_diag()["last_map_rejection"]
    goal_pub.publish(_goal(x=0.5, y=0.5))
    wait_for(lambda: "last_map_rejection" not in listener.fresh_diag(), 15, "the good goal to make a map", detail=listener.diag)
    assert listener.diag()["map"] == "map_topic 6x6" and _rejections(listener) == 2


def test_a_grid_before_any_goal_is_bounded_and_refused_or_held_at_once(node_and_client):
    listener, map_pub, goal_pub = node_and_client
    huge = _grid(5000)  # over the cell bound: refused when it comes, not held until a goal does
    map_pub.publish(huge)
    wait_for(lambda: _rejections(listener) == 1, 30, "the 5000 x 5000 grid to be refused without a goal", detail=listener.diag)
    assert "more than the bound of 4000000" in listener.fresh_diag()["last_map_rejection"]
    del huge
    map_pub.publish(_grid())
    wait_for(lambda: "is held until a goal comes" in listener.fresh_diag()["_message"], 15, "the held grid said so", detail=listener.diag)
    assert "6 x 6 cells" in listener.diag()["_message"]
    goal_pub.publish(_goal())
    wait_for(lambda: listener.diag().get("map") == "map_topic 6x6", 15, "the held grid and the goal", detail=listener.diag)
