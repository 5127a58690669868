"""Bad input over DDS: each case is rejected and counted; none crashes or moves the estimate.

The node (MLE, so that a refit on unchanged data is bit-identical) takes its map from the
``map`` OccupancyGrid and ``goal`` topics, as on a robot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, call_trigger, wait_for
from std_msgs.msg import String

from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.errors import MapError
from irld_ros.core.geometry import GridGeometry
from irld_ros.ros.convert import grid_to_tile_map
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.person import PersonPublisher
from irld_ros.ros.runtime import LATCHED

pytestmark = pytest.mark.ros

GEOMETRY = GridGeometry(6, 6, resolution=0.5, origin_x=-1.0, origin_y=2.0, frame_id="map")
VALUES = np.array(
    [[0, 0, 0, 0, 0, 0], [0, 100, 100, 0, 0, 0], [0, 100, 100, 0, 0, 0], [0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 100, 0], [0, 0, 0, 0, 0, 0]]
)
GOAL = (0, 5)


def _grid() -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.width = msg.info.height = 6
    msg.info.resolution = 0.5
    msg.info.origin.position.x, msg.info.origin.position.y = -1.0, 2.0
    msg.info.origin.orientation.w = 1.0
    msg.data = VALUES[::-1].reshape(-1).tolist()
    return msg


def _goal(cell=GOAL, frame="map") -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = GEOMETRY.cell_center(*cell)
    msg.pose.orientation.w = 1.0
    return msg


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    spinner = Spinner()
    overrides = [
        Parameter("method", value="mle"),
        Parameter("state_dir", value=str(tmp_path_factory.mktemp("state"))),
        Parameter("diagnostics_period", value=0.1),
        Parameter("update_on_episode_end", value=False),
        Parameter("max_pending", value=50),
    ]
    node = spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
    client = spinner.node("bad_input_client")
    listener = Listener(client)
    map_pub = client.create_publisher(OccupancyGrid, "map", LATCHED)
    goal_pub = client.create_publisher(PoseStamped, "goal", LATCHED)
    map_pub.publish(_grid())
    goal_pub.publish(_goal())
    wait_for(lambda: listener.diag().get("map", "") != "", 15, "the node to build its map from the topics", detail=listener.diag)
    tile_map = grid_to_tile_map(_grid(), value_to_tile={0: "land", 100: "pit"}, goal=GOAL, goal_reward=10.0, wrap=False)
    tile_map = tile_map.with_dynamics({"land": {"slip": 0.2}, "pit": "stuck"})
    sim = simulate_demos(tile_map, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=10, length=10, rng=np.random.default_rng(1))
    person = PersonPublisher(client, tile_map, GEOMETRY)
    assert person.wait_for_subscribers()
    assert person.handshake(listener.heard_episode_command), "the node never heard us"
    person.publish_all(sim.transitions)
    n = len(sim.transitions)
    wait_for(lambda: listener.diag().get("accepted_transitions") == str(n), 15, f"{n} accepted transitions", detail=listener.diag)
    assert call_trigger(client, "/estimator/update_now").success
    wait_for(lambda: listener.diag().get("updates") == "1" and listener.person_model, 15, "the first estimate")
    yield {
        "spinner": spinner,
        "node": node,
        "client": client,
        "listener": listener,
        "person": person,
        "map_pub": map_pub,
        "goal_pub": goal_pub,
        "n": n,
        "tile_map": tile_map,
    }
    spinner.close()


def _rejected(listener: Listener, reason: str) -> int:
    return int(listener.diag().get(f"rejected.{reason}", "0"))


def _expect(listener: Listener, reason: str, before: int, count: int = 1) -> None:
    wait_for(
        lambda: _rejected(listener, reason) >= before + count, 10, f"rejected.{reason} to reach {before + count}", detail=listener.diag
    )


def test_bad_samples_are_rejected_and_counted(setup):
    listener, person, n = setup["listener"], setup["person"], setup["n"]
    estimate_before = list(listener.person_model[-1].probs)
    now = setup["client"].get_clock().now().nanoseconds
    state = setup["tile_map"].state_of(3, 3)
    t = now

    def sample(stamp, *, x=None, y=None, frame="map", vx=1.0, pose=True, action=True):
        p, a = person.messages(state, 1, stamp)
        if x is not None:
            p.pose.position.x = x
        if y is not None:
            p.pose.position.y = y
        p.header.frame_id = a.header.frame_id = frame
        a.twist.linear.x = vx
        if pose:
            person.pose.publish(p)
        if action:
            person.action.publish(a)

    cases = [
        ("pose_not_finite", lambda: sample(t + 1_000, x=math.nan, action=False)),
        ("pose_not_finite", lambda: sample(t + 2_000, y=math.inf, action=False)),
        ("pose_off_map", lambda: sample(t + 3_000, x=100.0, action=False)),
        ("wrong_frame_id", lambda: sample(t + 4_000, frame="odom")),
        ("stamp_in_future", lambda: sample(now + int(30e9))),
        ("action_not_finite", lambda: sample(t + 5_000, vx=math.nan, pose=False)),
        ("bad_episode_command", lambda: person.episode.publish(String(data="banana"))),
    ]
    for reason, publish in cases:
        before = _rejected(listener, reason)
        publish()
        _expect(listener, reason, before)

    # a pose and its duplicate, then a pose stamped before it (out of order)
    before_dup, before_order = _rejected(listener, "duplicate"), _rejected(listener, "stamp_out_of_order")
    sample(t + 10_000_000, action=False)
    sample(t + 10_000_000, action=False)
    sample(t + 9_000_000, action=False)
    _expect(listener, "duplicate", before_dup)
    _expect(listener, "stamp_out_of_order", before_order)

    # an action with no pose at its stamp: dropped once a later pair forms
    before = _rejected(listener, "action_without_pose")
    sample(t + 20_000_000, pose=False)
    sample(t + 40_000_000)
    _expect(listener, "action_without_pose", before)

    # a flood of poses without actions beyond the pairing queue bound (max_pending = 50)
    before = _rejected(listener, "pairing_queue_overflow")
    for i in range(80):
        sample(t + 50_000_000 + i * 1_000_000, action=False)
    _expect(listener, "pairing_queue_overflow", before, 30)

    # none of it made a transition or changed the estimate; the node still answers
    diag = listener.fresh_diag()
    assert diag["accepted_transitions"] == str(n) and diag["buffered_transitions"] == str(n)
    updates = int(diag["updates"])
    assert call_trigger(setup["client"], "/estimator/update_now").success
    wait_for(lambda: listener.diag().get("updates") == str(updates + 1), 15, "a refit on the unchanged buffer")
    assert list(listener.person_model[-1].probs) == estimate_before


def test_invalid_maps_are_rejected_and_counted(setup):
    listener = setup["listener"]
    map_before = listener.diag()["map"]
    estimate_before = list(listener.person_model[-1].probs)
    bad_value = _grid()
    bad_value.data = [55] * 36
    short = _grid()
    short.data = short.data[:-1]
    zero_res = _grid()
    zero_res.info.resolution = 0.0
    for msg in (bad_value, short, zero_res):
        before = _rejected(listener, "invalid_map")
        setup["map_pub"].publish(msg)
        setup["goal_pub"].publish(_goal())
        _expect(listener, "invalid_map", before)
    for goal in (_goal(frame="odom"), _goal_off_map()):
        before = _rejected(listener, "invalid_map")
        setup["map_pub"].publish(_grid())
        setup["goal_pub"].publish(goal)
        _expect(listener, "invalid_map", before)
    diag = listener.fresh_diag()
    assert diag["map"] == map_before and diag["buffered_transitions"] == str(setup["n"])
    assert list(listener.person_model[-1].probs) == estimate_before


def _goal_off_map() -> PoseStamped:
    msg = _goal()
    msg.pose.position.x = -50.0
    return msg


def test_transition_flood_beyond_the_buffer_bound_is_bounded(setup):
    listener, person, client, n = setup["listener"], setup["person"], setup["client"], setup["n"]
    from rclpy.parameter_client import AsyncParameterClient

    params = AsyncParameterClient(client, "/estimator")
    assert params.wait_for_services(timeout_sec=10.0)
    future = params.set_parameters([Parameter("max_transitions", value=n)])
    wait_for(future.done, 10, "set max_transitions")
    assert future.result().results[0].successful
    before = _rejected(listener, "buffer_overflow_dropped_oldest")
    diag = listener.fresh_diag()
    assert diag["buffered_transitions"] == str(n)  # full: every transition beyond it drops the oldest
    accepted_before = int(diag["accepted_transitions"])
    sim = simulate_demos(
        setup["tile_map"], true_dynamics(setup["tile_map"]), beta=5.0, gamma=0.9, n_demos=2, length=10, rng=np.random.default_rng(9)
    )
    person.publish_all(sim.transitions, episode_gap_s=0.1, start_ns=client.get_clock().now().nanoseconds)
    # the 20 transitions of the flood (and any the poses left pending by the bad-sample test complete)
    wait_for(
        lambda: int(listener.diag().get("accepted_transitions", 0)) >= accepted_before + 20, 10, "the flood accepted", detail=listener.diag
    )
    diag = listener.fresh_diag()
    accepted = int(diag["accepted_transitions"]) - accepted_before
    assert diag["buffered_transitions"] == str(n)
    assert _rejected(listener, "buffer_overflow_dropped_oldest") == before + accepted


def test_invalid_map_file_refuses_to_start_with_the_reason(setup, tmp_path):
    spinner = setup["spinner"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("tiles: [LLL, LL]\nlegend: {L: land}\ngoals: [{cell: [0, 0], reward: 1}]\n")
    overrides = [Parameter("map_file", value=str(bad)), Parameter("state_dir", value=str(tmp_path))]
    with pytest.raises(MapError, match=r"map_file .*bad\.yaml.*ragged rows"):
        EstimatorNode("bad_map", context=spinner.context, parameter_overrides=overrides)
    # nothing left behind: the state directory is free for a node with a good map
    good = [Parameter("map_file", value="designed"), Parameter("state_dir", value=str(tmp_path))]
    spinner.remove(spinner.add(EstimatorNode("good_map", context=spinner.context, parameter_overrides=good)))
