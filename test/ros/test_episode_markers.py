"""Episode markers are never lost and always applied in publication order, over DDS with the
node as its own process.

1,000 one-step episodes published as fast as rclpy can (reliable keep_all sample readers,
as the README recommends for lossless ingest; the node's episode reader is reliable,
depth 1000): every "start" / "end" and every sample reaches the node, and no transition
joins two episodes.  Markers travel on their own topic, so in such a burst a sample can be
taken before the marker published just before it arrives; the node's reorder window
(``reorder_window``) applies the marker first.  And episode commands at 50 Hz between
samples with the default QoS: the node takes 50 of 50 and forms exactly the episodes sent.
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

MAP = designed_map()
S = 1_000_000_000
MS = 1_000_000


def one_step_episodes(tmp_path, episodes: int, *, period_s: float, lossless: bool) -> tuple[list, dict[str, int]]:
    """``episodes`` one-step episodes, episode i in cell i % 7 of the top row (so a join of
    two is a transition that moves), each "start", two (pose, action) samples "stay", "end";
    one episode every ``period_s`` (0: as fast as rclpy can).  The node's log records and
    what the node counted as received."""
    ns = f"/markers_{os.getpid()}_{episodes}"
    state = tmp_path / "state"
    spinner = Spinner()
    procs: list = []
    try:
        node = spinner.node("one_step_person")
        listener = Listener(node, f"{ns}/estimator")
        args = ["--ros-args", "-r", f"__ns:={ns}", "-p", "map_file:=designed", "-p", f"state_dir:={state}", "-p", "diagnostics_period:=0.2"]
        args += ["-p", "update_on_episode_end:=false"]
        if lossless:  # as the README recommends for lossless ingest: reliable keep_all readers
            for q in (
                f"qos_overrides.{ns}/human/{t}.subscription.{p}"
                for t in ("pose", "action")
                for p in ("reliability:=reliable", "history:=keep_all")
            ):
                args += ["-p", q]
        started_node(args, listener, procs, log=tmp_path / "node.log")
        qos = QoSProfile(depth=5000 if lossless else 10, reliability=ReliabilityPolicy.RELIABLE)
        pose_pub = node.create_publisher(PoseStamped, f"{ns}/human/pose", qos)
        action_pub = node.create_publisher(TwistStamped, f"{ns}/human/action", qos)
        episode_pub = node.create_publisher(String, f"{ns}/human/episode", qos)
        wait_for_subscribers(pose_pub, action_pub, episode_pub)
        time.sleep(0.5)  # the node's best-effort readers may match a little after ours
        t0 = time.time_ns() - 2 * episodes * S  # stamps in the node's past
        start = time.monotonic()
        for i in range(episodes):
            if period_s > 0:
                time.sleep(max(0.0, start + i * period_s - time.monotonic()))
            x, y = i % 7 + 0.5, 6.5  # along the top row: episode i+1 starts one cell right of episode i
            episode_pub.publish(String(data="start"))
            for step in range(2):  # two samples in the same cell, "stay": one transition (A, stay, A)
                t = t0 + i * S + step * 100 * MS
                pose_pub.publish(pose_msg(t, x, y))
                action_pub.publish(twist_msg(t, 0.0))
            if period_s > 0:
                time.sleep(max(0.0, start + (i + 0.5) * period_s - time.monotonic()))
            episode_pub.publish(String(data="end"))
        sent = {"episode": 2 * episodes, "pose": 2 * episodes, "action": 2 * episodes}
        received = lambda: {k: int(listener.diag().get(f"received.{k}", "0")) for k in sent}  # noqa: E731
        wait_for(lambda: received() == sent, 60, "every marker and sample at the node", detail=received)
        wait_for(lambda: listener.diag().get("accepted_transitions") == str(episodes), 10, "every transition", detail=listener.diag)
        counts = received()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=20)
        spinner.close()
    records, _ = decode_records((state / LOG_NAME).read_bytes())
    return records, counts


def check_one_step_episodes(records: list, episodes: int) -> None:
    """One (A, stay, A) transition per episode, in the episode's own cell, and no other."""
    joined = [r for r in records if r.s != r.s_next]
    assert not joined, f"{len(joined)} of {len(records)} transitions joined two episodes"
    assert len(records) == episodes and len({r.episode for r in records}) == episodes
    assert [r.s for r in records] == [MAP.state_of(0, i % 7) for i in range(episodes)]


def test_a_thousand_one_step_episodes_lose_no_marker_and_join_no_two(tmp_path):
    records, _ = one_step_episodes(tmp_path, 1000, period_s=0.0, lossless=True)
    check_one_step_episodes(records, 1000)


def test_episode_commands_at_50_hz_all_reach_the_node_and_bracket_their_episodes(tmp_path):
    records, received = one_step_episodes(tmp_path, 25, period_s=0.04, lossless=False)  # a command every 20 ms
    assert received["episode"] == 50, received
    check_one_step_episodes(records, 25)
