"""Goals known only as candidates, over Fast DDS: ``goal_candidates`` in, ``~/goal_posterior`` out.

The node takes the designed map from the ``map`` topic and no ``goal`` at all: a latched
PoseArray of three candidate goals makes the map (the first candidate) and hides the goal of
every episode after it among the three.  Fifteen 15-step episodes, each toward one of the
three drawn at random, are published; one ED update marginalises their goals, and
``~/goal_posterior`` gives each episode's posterior over the candidates.  A ``goal`` message
then makes the goal known again.
"""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, call_trigger, wait_for
from std_msgs.msg import Float64MultiArray

from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.persistence import LOG_NAME, decode_records
from irld_ros.node.tasks import TASKS_NAME
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.inputs import LATCHED
from irld_ros.ros.person import PersonPublisher

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CANDIDATES = [(3, 3), (0, 3), (3, 0)]


def _grid(tile_map) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.height, msg.info.width = tile_map.shape
    msg.info.resolution = 1.0
    msg.info.origin.orientation.w = 1.0
    msg.data = np.where(tile_map.tiles == tile_map.tile_names.index("pit"), 100, 0)[::-1].reshape(-1).astype(int).tolist()
    return msg


def _pose(geometry: GridGeometry, cell: tuple[int, int]) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y = geometry.cell_center(*cell)
    pose.orientation.w = 1.0
    return pose


def test_hidden_goals_among_candidates_get_their_posterior(tmp_path):
    tile_map = designed_map()
    geometry = GridGeometry(*tile_map.shape)
    W = tile_map.shape[1]
    rewards = np.zeros((len(CANDIDATES), tile_map.n_states))
    for g, (r, c) in enumerate(CANDIDATES):
        rewards[g, r * W + c] = 10.0  # a goal message's reward: goal_reward at the cell, nothing else
    plain = tile_map.__class__(**{**tile_map.__dict__, "rewards": np.zeros(tile_map.shape)})
    sim = simulate_demos(
        plain, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=15, length=15, rng=np.random.default_rng(7), task_rewards=rewards
    )
    truth = [int(sim.transitions.task[sim.transitions.episode == e][0]) for e in range(15)]
    state = tmp_path / "state"
    spinner = Spinner()
    try:
        overrides = [
            Parameter("state_dir", value=str(state)),
            Parameter("update_on_episode_end", value=False),
            Parameter("diagnostics_period", value=0.1),
            Parameter("occupancy_tiles", value="0:land,100:pit"),
            Parameter("grid_wrap", value=True),
        ]
        node = spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
        client = spinner.node("candidates_client")
        listener = Listener(client)
        posteriors: list[Float64MultiArray] = []
        got = threading.Event()
        client.create_subscription(Float64MultiArray, "/estimator/goal_posterior", lambda m: (posteriors.append(m), got.set()), LATCHED)
        client.create_publisher(OccupancyGrid, "map", LATCHED).publish(_grid(tile_map))
        candidates = PoseArray()
        candidates.header.frame_id = "map"
        candidates.poses = [_pose(geometry, cell) for cell in CANDIDATES]
        client.create_publisher(PoseArray, "goal_candidates", LATCHED).publish(candidates)
        wait_for(lambda: listener.diag().get("tasks") == "3", 30, "the candidates' tasks", detail=listener.diag)
        person = PersonPublisher(client, tile_map, geometry)
        assert person.wait_for_subscribers(30.0) and person.handshake(listener.heard_episode_command, 30.0)
        person.publish_all(sim.transitions, episode_gap_s=2.0, dt_s=0.01)
        n = len(sim.transitions)
        wait_for(lambda: listener.diag().get("accepted_transitions") == str(n), 30, "every transition", detail=listener.diag)
        assert call_trigger(client, "/estimator/update_now", timeout=30).success
        assert got.wait(120), f"no goal posterior; {listener.diag()}"
        msg = posteriors[-1]
        rows = np.asarray(msg.data).reshape(msg.layout.dim[0].size, msg.layout.dim[1].size)
        assert [d.label for d in msg.layout.dim] == ["episode", "episode_id,candidates"] and rows.shape == (15, 4)
        np.testing.assert_allclose(rows[:, 1:].sum(axis=1), 1.0)
        p_true = rows[np.arange(15), 1 + np.asarray(truth)[rows[:, 0].astype(int) - int(rows[0, 0])]]
        assert np.mean(p_true >= 0.9) >= 0.9, p_true

        goal = PoseStamped()
        goal.header.frame_id, goal.pose = "map", _pose(geometry, CANDIDATES[1])
        client.create_publisher(PoseStamped, "goal", LATCHED).publish(goal)
        wait_for(lambda: node.runtime.controller.ingest.task == 1, 15, "the goal made known (candidate 1's task)")
    finally:
        spinner.close()
    records, _ = decode_records((state / LOG_NAME).read_bytes())
    assert len(records) == n and {r.task for r in records} == {-1}
    table = json.loads((state / TASKS_NAME).read_text())
    assert [t["states"] for t in table["tasks"]] == [[r * W + c] for r, c in CANDIDATES] and table["candidate_sets"] == [[0, 1, 2]]


def test_a_map_file_of_candidate_goals_hides_every_episodes_goal(tmp_path):
    import yaml

    from irld_ros.core.maps.grid_yaml import map_to_dict

    tile_map = designed_map()
    data = map_to_dict(tile_map)
    data.pop("rewards", None)
    data.pop("goals", None)
    data["goals"] = [{"cell": list(c), "reward": 10, "candidate": True} for c in CANDIDATES]
    map_file = tmp_path / "candidates.yaml"
    map_file.write_text(yaml.safe_dump(data, sort_keys=False))
    sim = simulate_demos(
        tile_map, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=6, length=15, rng=np.random.default_rng(3)
    )  # the map's own goal: any episode will do, the test is where its goal goes
    spinner = Spinner()
    try:
        overrides = [Parameter("map_file", value=str(map_file)), Parameter("state_dir", value=str(tmp_path / "state"))]
        overrides += [Parameter("update_on_episode_end", value=False), Parameter("diagnostics_period", value=0.1)]
        node = spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
        assert node.runtime.controller.ingest.task == -1  # the episodes to come: hidden among the file's candidates
        client = spinner.node("candidates_file_client")
        listener = Listener(client)
        got = threading.Event()
        client.create_subscription(Float64MultiArray, "/estimator/goal_posterior", lambda m: got.set(), LATCHED)
        person = PersonPublisher(client, tile_map, GridGeometry(*tile_map.shape))
        assert person.wait_for_subscribers(30.0) and person.handshake(listener.heard_episode_command, 30.0)
        person.publish_all(sim.transitions, episode_gap_s=2.0, dt_s=0.01)
        n = len(sim.transitions)
        wait_for(lambda: listener.diag().get("accepted_transitions") == str(n), 30, "every transition", detail=listener.diag)
        assert listener.diag()["tasks"] == "3"
        assert call_trigger(client, "/estimator/update_now", timeout=30).success
        assert got.wait(120), f"no goal posterior; {listener.diag()}"
    finally:
        spinner.close()
