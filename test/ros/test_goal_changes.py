"""Goal changes keep the person's data: ten goals in turn over Fast DDS, a SIGKILL between two.

The node (a subprocess) takes its map from the ``map`` topic and each goal from the
latched ``goal`` topic.  After each goal one episode toward it is published.  A goal change
adds a task and resets nothing: every transition of every episode is in the log with the
task of the goal it was published under, across a SIGKILL and restart after the sixth
goal; ``tasks.json`` holds the ten goals in order; one update fits them all.
"""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from ros_util import Listener, Spinner, call_trigger, started_node, wait_for

from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.tasks import goal_task_rewards
from irld_ros.node.persistence import LOG_NAME, decode_records
from irld_ros.node.tasks import TASKS_NAME
from irld_ros.ros.inputs import LATCHED
from irld_ros.ros.person import PersonPublisher, episodes_of

pytestmark = [pytest.mark.ros, pytest.mark.slow]

GOALS = [(0, 0), (0, 6), (6, 0), (6, 6), (3, 0), (0, 3), (3, 6), (6, 3), (1, 1), (5, 5)]


def _grid(tile_map) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.height, msg.info.width = tile_map.shape
    msg.info.resolution = 1.0
    msg.info.origin.orientation.w = 1.0
    values = np.where(tile_map.tiles == tile_map.tile_names.index("pit"), 100, 0)
    msg.data = values[::-1].reshape(-1).astype(int).tolist()
    return msg


def _goal(geometry: GridGeometry, cell: tuple[int, int]) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "map"
    msg.pose.position.x, msg.pose.position.y = geometry.cell_center(*cell)
    msg.pose.orientation.w = 1.0
    return msg


def test_ten_goal_changes_and_a_sigkill_keep_every_transition(tmp_path):
    tile_map = designed_map()
    geometry = GridGeometry(*tile_map.shape)
    state = tmp_path / "state"
    args = ["--ros-args", "-p", "method:=mle", "-p", f"state_dir:={state}", "-p", "diagnostics_period:=0.1"]
    args += ["-p", "update_on_episode_end:=false", "-p", "occupancy_tiles:=0:land,100:pit", "-p", "grid_wrap:=true"]
    spinner = Spinner()
    procs = []
    try:
        client = spinner.node("goal_changes_client")
        listener = Listener(client)
        map_pub = client.create_publisher(OccupancyGrid, "map", LATCHED)
        goal_pub = client.create_publisher(PoseStamped, "goal", LATCHED)
        person = PersonPublisher(client, tile_map, geometry)
        map_pub.publish(_grid(tile_map))

        def start(log: str):
            return started_node(args, listener, procs, log=tmp_path / log)

        proc = start("node1.log")
        expected: list[tuple[int, int, int, int]] = []  # (s, a, s', task) of every published transition
        t = client.get_clock().now().nanoseconds - int(200e9)
        for task, cell in enumerate(GOALS):
            goal_pub.publish(_goal(geometry, cell))
            wait_for(lambda task=task: listener.diag().get("tasks") == str(task + 1), 30, f"goal {task}", detail=listener.diag)
            if task == 0:
                assert person.wait_for_subscribers(30.0)
                assert person.handshake(listener.heard_episode_command, 30.0), "the node never heard us"
            rewards = goal_task_rewards(tile_map, [(*cell, 10.0)])[0] - tile_map.rewards.reshape(-1)
            toward = tile_map.__class__(**{**tile_map.__dict__, "rewards": rewards.reshape(tile_map.shape)})
            sim = simulate_demos(toward, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=1, length=8, rng=np.random.default_rng(task))
            (episode,) = episodes_of(sim.transitions)
            t = person.publish_episode(episode, t0_ns=t, dt_ns=int(0.01e9)) + int(2e9)
            d = sim.transitions
            expected += [(int(s), int(a), int(s2), task) for s, a, s2 in zip(d.s, d.a, d.s_next)]
            wait_for(
                lambda n=len(expected): listener.diag().get("accepted_transitions") == str(n), 30, f"episode {task}", detail=listener.diag
            )
            if task == 5:  # between two goal changes: SIGKILL, then a new node on the same state
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=30)
                proc = start("node2.log")
                wait_for(
                    lambda n=len(expected): listener.diag().get("buffered_transitions") == str(n),
                    30,
                    "the restored log",
                    detail=listener.diag,
                )
                assert listener.diag()["tasks"] == "6"
                assert person.handshake(listener.heard_episode_command, 30.0)
        assert call_trigger(client, "/estimator/update_now", timeout=30).success
        last = str(len(expected) - 1)
        wait_for(lambda: listener.diag().get("estimate_seq") == last, 60, "the update on ten tasks", detail=listener.diag)
        assert listener.diag()["last_update_result"].startswith(f"ok: mle on {len(expected)} transitions")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        spinner.close()
    records, _ = decode_records((state / LOG_NAME).read_bytes())
    assert [(r.s, r.a, r.s_next, r.task) for r in records] == expected
    tasks = json.loads((state / TASKS_NAME).read_text())["tasks"]
    W = tile_map.shape[1]
    assert [t["states"] for t in tasks] == [[r * W + c] for r, c in GOALS]
