"""The node under load: what it loses it reports, and a reliable keep_all link loses nothing.

The node runs as a subprocess, spun as ``ros2 run`` spins it; a publisher in the test
sends one long episode of pose + action pairs as fast as it can (a burst).  Rates are
not asserted (no timed assertions): the accounting is.  Also: the values
:mod:`irld_ros.ros.wire` reads from serialized messages equal rclpy's deserialization.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy._rclpy_pybind11 import RCLError
from rclpy.serialization import serialize_message
from ros_util import Listener, Spinner, node_process, wait_for
from std_msgs.msg import String

from irld_ros import interfaces as I
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.thesis import designed_map
from irld_ros.interfaces import Qos
from irld_ros.ros import wire
from irld_ros.ros.convert import rclpy_qos
from irld_ros.ros.person import PersonPublisher


def test_wire_values_equal_rclpy_deserialization():
    rng = np.random.default_rng(0)
    for i in range(300):
        pose, twist = PoseStamped(), TwistStamped()
        frame = "f" * int(rng.integers(0, 12)) + "é" * int(rng.integers(0, 2))
        sec, nanosec = int(rng.integers(-(2**31), 2**31)), int(rng.integers(0, 10**9))
        v = [float(x) for x in rng.normal(size=13) * 10.0 ** rng.integers(-3, 300)]
        if i % 7 == 0:
            v[i % 13] = [math.nan, math.inf, -math.inf][i % 3]
        for msg in (pose, twist):
            msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec = frame, sec, nanosec
        p, q = pose.pose.position, pose.pose.orientation
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = v[:7]
        lin, ang = twist.twist.linear, twist.twist.angular
        lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = v[7:]
        stamp = sec * 1_000_000_000 + nanosec
        got_pose, got_twist = wire.pose_values(serialize_message(pose)), wire.twist_values(serialize_message(twist))
        assert got_pose[:2] == got_twist[:2] == (frame, stamp)
        np.testing.assert_array_equal(got_pose[2], v[:7])
        np.testing.assert_array_equal(got_twist[2], v[7:])


def test_pose_with_covariance_values_equal_rclpy_deserialization():
    from geometry_msgs.msg import PoseWithCovarianceStamped

    rng = np.random.default_rng(1)
    for i in range(100):
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec = "m" * (i % 9), i, 7 * i
        v = [float(x) for x in rng.normal(size=7 + 36)]
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = v[:7]
        msg.pose.covariance = v[7:]
        got = wire.pose_covariance_values(serialize_message(msg))
        assert got[:2] == ("m" * (i % 9), i * 1_000_000_000 + 7 * i)
        np.testing.assert_array_equal(got[2], v)
    data = serialize_message(msg)
    np.testing.assert_array_equal(wire.pose_covariance_values(b"\x00\x09" + data[2:])[2], v)  # via rclpy


def test_other_representations_are_deserialized_by_rclpy():
    pose = PoseStamped()
    pose.header.frame_id, pose.pose.position.x = "map", 1.5
    data = serialize_message(pose)
    assert wire.decode_stamped(b"\x00\x09" + data[2:], 7) is None  # an unknown representation id
    assert wire.decode_stamped(data[:20], 7) is None  # too short for its fields
    assert wire.pose_values(data)[2][0] == 1.5


def burst(person: PersonPublisher, pose_pub, action_pub, pairs: int, t0_ns: int) -> None:
    """One episode of ``pairs`` pairs, published as fast as this process can (waiting on a full keep_all writer)."""
    tile_map = person.tile_map
    succ, rng = successors(tile_map), np.random.default_rng(5)
    s = int(tile_map.start_states[0])
    person.episode.publish(String(data="start"))
    for i in range(pairs):
        a = int(rng.integers(0, 5))
        for pub, msg in zip((pose_pub, action_pub), person.messages(s, a, t0_ns + i * 10_000_000)):
            for _ in range(20_000):
                try:
                    pub.publish(msg)
                    break
                except RCLError:  # a reliable keep_all writer refuses while its history is full
                    time.sleep(0.001)
        s = int(succ[s, a])


def run_burst(tmp_path, *, writer: Qos, reader_overrides: list[str], pairs: int) -> dict[str, str]:
    """A node, a burst of ``pairs`` from a writer of QoS ``writer``; the node's diagnostics once its count settled."""
    args = ["--ros-args", "-p", "map_file:=designed", "-p", "method:=mle", "-p", f"state_dir:={tmp_path / 'state'}"]
    args += ["-p", "diagnostics_period:=0.1", "-p", "update_on_episode_end:=false", "-p", f"max_transitions:={2 * pairs}"]
    for o in reader_overrides:
        args += ["-p", o]
    proc = node_process(args, log=tmp_path / "node.log")
    spinner = Spinner()
    try:
        feeder = spinner.node("load_feeder")
        listener = Listener(feeder)
        tile_map = designed_map()
        person = PersonPublisher(feeder, tile_map, GridGeometry(*tile_map.shape))
        qos = rclpy_qos(writer)
        pose_pub = feeder.create_publisher(PoseStamped, I.POSE.name, qos)
        action_pub = feeder.create_publisher(TwistStamped, I.ACTION.name, qos)
        wait_for(lambda: min(pose_pub.get_subscription_count(), action_pub.get_subscription_count()) > 0, 30, "the node's readers")
        assert person.handshake(listener.heard_episode_command, 30.0), "the node never counted an episode command"
        burst(person, pose_pub, action_pub, pairs, feeder.get_clock().now().nanoseconds - int(pairs * 0.01e9) - int(2e9))
        counts: list[int] = []

        def settled() -> bool:  # every pose accounted for (taken or reported lost), or the count still for 5 s
            diag = listener.fresh_diag()
            counts.append(int(diag.get("received.pose", "0")))
            return counts[-1] + int(diag.get("lost.pose.sequence_gaps", "0")) >= pairs or counts[-50:].count(counts[-1]) == 50

        wait_for(settled, 120, "the node to take the burst", interval=0.0)
        wait_for(lambda: listener.fresh_diag()["reorder_waiting"] == "0", 10, "the reorder window to empty")
        return listener.fresh_diag()
    finally:
        spinner.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, (tmp_path / "node.log").read_text()


@pytest.mark.ros
@pytest.mark.slow
def test_a_burst_from_a_best_effort_writer_is_accounted_for(tmp_path):
    pairs = 20_000
    diag = run_burst(tmp_path, writer=Qos(reliability="best_effort", depth=100), reader_overrides=[], pairs=pairs)
    for topic in ("pose", "action"):
        taken, gaps = int(diag[f"received.{topic}"]), int(diag[f"lost.{topic}.sequence_gaps"])
        assert taken + gaps == pairs, f"{topic}: {taken} taken + {gaps} reported lost != {pairs} sent"
        assert diag[f"queue.depth.{topic}"] == f"keep_last {I.SAMPLE_READER.depth}"
        assert f"lost.{topic}.middleware" in diag
    assert int(diag["queue.max_taken_at_once"]) >= 1
    assert "queue.pairing_overflow" in diag


@pytest.mark.ros
@pytest.mark.slow
def test_a_reliable_keep_all_link_loses_nothing_in_a_burst(tmp_path):
    pairs = 10_000
    overrides = [
        f"qos_overrides./{t}.subscription.{p}" for t in (I.POSE.name, I.ACTION.name) for p in ("reliability:=reliable", "history:=keep_all")
    ]
    diag = run_burst(tmp_path, writer=Qos(reliability="reliable", history="keep_all"), reader_overrides=overrides, pairs=pairs)
    assert diag["queue.depth.pose"] == diag["queue.depth.action"] == "keep_all"
    assert diag["received.pose"] == diag["received.action"] == str(pairs)
    assert diag["lost.pose.sequence_gaps"] == diag["lost.action.sequence_gaps"] == "0"
    assert diag["accepted_transitions"] == str(pairs - 1)
