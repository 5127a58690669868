"""Episode markers are never lost in a burst: 1,000 one-step episodes published as fast as
rclpy can, and every "start" / "end" and every sample reaches the node (reliable keep_all
readers for the samples, as the README recommends; the node's episode reader is reliable,
depth 1000).  The node runs as its own process.

What this does not check: that every marker is applied before the first sample published
after it.  Markers travel on their own topic, and in such a burst a sample can be taken
before the marker published just before it arrives; the two episodes then join (49 of
1,049 transitions in one run here).  That ordering is still open.
"""

from __future__ import annotations

import os
import time

import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_util import Listener, Spinner, pose_msg, started_node, twist_msg, wait_for, wait_for_subscribers
from std_msgs.msg import String

from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.persistence import LOG_NAME, decode_records

pytestmark = [pytest.mark.ros, pytest.mark.slow]

EPISODES = 1000
MAP = designed_map()
S = 1_000_000_000


def test_a_thousand_one_step_episodes_lose_no_marker(tmp_path):
    ns = f"/markers_{os.getpid()}"
    state = tmp_path / "state"
    spinner = Spinner()
    procs: list = []
    try:
        node = spinner.node("one_step_person")
        listener = Listener(node, f"{ns}/estimator")
        lossless = [  # as the README recommends for lossless ingest: reliable keep_all readers
            f"qos_overrides.{ns}/human/{t}.subscription.{policy}"
            for t in ("pose", "action")
            for policy in ("reliability:=reliable", "history:=keep_all")
        ]
        args = ["--ros-args", "-r", f"__ns:={ns}", "-p", "map_file:=designed", "-p", f"state_dir:={state}", "-p", "diagnostics_period:=0.2"]
        args += ["-p", "update_on_episode_end:=false", *(a for q in lossless for a in ("-p", q))]
        started_node(args, listener, procs, log=tmp_path / "node.log")
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        pose_pub = node.create_publisher(PoseStamped, f"{ns}/human/pose", qos)
        action_pub = node.create_publisher(TwistStamped, f"{ns}/human/action", qos)
        episode_pub = node.create_publisher(String, f"{ns}/human/episode", qos)
        wait_for_subscribers(pose_pub, action_pub, episode_pub)
        t0 = time.time_ns() - 2000 * S  # stamps in the node's past
        for i in range(EPISODES):
            r, c = 0, i % 7  # along the top row: episode i+1 starts one cell right of episode i
            x, y = c + 0.5, 6.5 - r
            episode_pub.publish(String(data="start"))
            for step in range(2):  # two samples in the same cell, "stay": one transition (A, stay, A)
                t = t0 + i * S + step * S // 2
                pose_pub.publish(pose_msg(t, x, y))
                action_pub.publish(twist_msg(t, 0.0))
            episode_pub.publish(String(data="end"))
        sent = {"episode": 2 * EPISODES, "pose": 2 * EPISODES, "action": 2 * EPISODES}
        received = lambda: {k: int(listener.diag().get(f"received.{k}", "0")) for k in sent}  # noqa: E731
        wait_for(lambda: received() == sent, 60, "every marker and sample at the node", detail=received)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=20)
        spinner.close()
    records, _ = decode_records((state / LOG_NAME).read_bytes())
    assert len(records) >= EPISODES  # one per episode, and more where two episodes joined (module docstring)
