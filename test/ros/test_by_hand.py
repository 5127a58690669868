"""The README's by-hand example over DDS: a few poses and actions typed in, the last pose without
its action, then ``end``: every transition accepted and not one WARN line in the node's log."""

from __future__ import annotations

import os
import signal
import time

import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import QoSProfile
from ros_util import ROOT, Listener, Spinner, started_node, wait_for, wait_for_subscribers
from std_msgs.msg import String

pytestmark = pytest.mark.ros


def test_the_readme_by_hand_example_logs_no_warning(tmp_path):
    readme = (ROOT / "README.md").read_text()
    args = "ros2 run irld_ros estimator --ros-args -p map_file:=designed -p episode_gap:=10.0"
    assert args in readme, "the README's by-hand example changed: follow it here"
    ns = f"/by_hand_{os.getpid()}"
    log = tmp_path / "node.log"
    spinner = Spinner()
    procs: list = []
    try:
        node = spinner.node("by_hand")
        listener = Listener(node, f"{ns}/estimator")
        started_node(
            [*args.split()[4:], "-r", f"__ns:={ns}", "-p", f"state_dir:={tmp_path / 'state'}", "-p", "diagnostics_period:=0.2"],
            listener,
            procs,
            log=log,
        )
        qos = QoSProfile(depth=10)  # ros2 topic pub's default: reliable, volatile
        pose_pub = node.create_publisher(PoseStamped, f"{ns}/human/pose", qos)
        action_pub = node.create_publisher(TwistStamped, f"{ns}/human/action", qos)
        episode_pub = node.create_publisher(String, f"{ns}/human/episode", qos)
        wait_for_subscribers(pose_pub, action_pub, episode_pub)
        time.sleep(1.0)  # discovery is two-sided: the node's best-effort reader may match our writer a little later
        for sec, x in ((1, 0.5), (2, 1.5), (3, 2.5)):  # the bottom row's cells, left to right; no action after the last pose
            pose = PoseStamped()
            pose.header.stamp.sec, pose.header.frame_id = sec, "map"
            pose.pose.position.x, pose.pose.position.y = x, 0.5
            pose_pub.publish(pose)
            if sec < 3:
                action = TwistStamped()
                action.header.stamp.sec, action.header.frame_id = sec, "map"
                action.twist.linear.x = 1.0
                action_pub.publish(action)
        episode_pub.publish(String(data="end"))
        wait_for(lambda: listener.diag().get("accepted_transitions") == "2", 20, "both transitions accepted", detail=listener.diag)
        wait_for(
            lambda: listener.diag().get("estimate_seq", "0") not in ("", "0") or listener.person_model, 60, "the update after the episode"
        )
        listener.fresh_diag()  # a few node ticks later: any rejection would have been logged by now
        procs[0].send_signal(signal.SIGINT)
        assert procs[0].wait(timeout=30) == 0
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        spinner.close()
    text = log.read_text()
    warnings = [line for line in text.splitlines() if "[WARN]" in line or "[ERROR]" in line]
    assert not warnings, text
    assert "rejected" not in text, text
