"""Malformed payloads over DDS: any process on the domain may publish any bytes on the node's
topics.  Each such message is counted (``rejected.malformed``) and dropped; the node stays
up and every good sample around them is accepted.  The node runs as its own process, so a
crash would show as an exit, not as a test thread's exception."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from ros_util import Listener, Spinner, pose_msg, started_node, twist_msg, wait_for, wait_for_subscribers
from std_msgs.msg import String

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PAYLOADS = 10_000
"""Malformed payloads per topic in this test (the acceptance count)."""


def payloads(valid: bytes, rng: np.random.Generator, n: int) -> list[bytes]:
    """``n`` malformed payloads: random bytes (3-76 long), truncations of ``valid``, and ``valid`` with a byte of its
    encapsulation header or of its frame_id's length flipped (a stamp or a value flipped would be a well-formed message)."""
    out = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            out.append(rng.integers(0, 256, int(rng.integers(3, 77)), dtype=np.uint8).tobytes())
        elif kind == 1:
            out.append(valid[: int(rng.integers(0, len(valid)))])
        else:
            flipped = bytearray(valid)
            flipped[int(rng.choice([b for b in (0, 1, 2, 3, 12, 13, 14, 15) if b < len(valid)]))] ^= 0xFF
            out.append(bytes(flipped))
    return out


def test_malformed_payloads_are_counted_and_the_node_keeps_its_data(tmp_path):
    ns = f"/fuzz_{os.getpid()}"
    log = tmp_path / "node.log"
    spinner = Spinner()
    procs: list = []
    rng = np.random.default_rng(7)
    try:
        node = spinner.node("fuzzer")
        listener = Listener(node, f"{ns}/estimator")
        args = ["--ros-args", "-r", f"__ns:={ns}", "-p", "map_file:=designed", "-p", f"state_dir:={tmp_path / 'state'}"]
        lossless = [f"qos_overrides.{ns}/human/{t}.subscription.reliability:=reliable" for t in ("pose", "action")]  # as the README says
        params = [*args, "-p", "diagnostics_period:=0.2", "-p", "episode_gap:=100.0", *(a for q in lossless for a in ("-p", q))]
        started_node(params, listener, procs, log=log)
        qos = QoSProfile(depth=1000)
        tracker = spinner.node("tracker")  # the person's tracker: a writer of its own beside the hostile one
        pubs, good_pubs = {}, {}
        for kind, msg_type in (("pose", PoseStamped), ("action", TwistStamped), ("episode", String)):
            pubs[kind] = node.create_publisher(msg_type, f"{ns}/human/{kind}", qos)
            good_pubs[kind] = tracker.create_publisher(msg_type, f"{ns}/human/{kind}", qos)
        wait_for_subscribers(*pubs.values(), *good_pubs.values())
        valid = {
            "pose": serialize_message(pose_msg(1, 0.5, 0.5)),
            "action": serialize_message(twist_msg(1, 1.0)),
            "episode": serialize_message(String(data="noise")),  # flipped and still well-formed: a bad command, never a start
        }
        bad = {kind: payloads(valid[kind], rng, PAYLOADS) for kind in pubs}
        good, t0 = 0, time.time_ns() - 60 * 1_000_000_000  # the node's clock is the wall clock: a minute ago
        for i in range(PAYLOADS):
            for kind, pub in pubs.items():
                pub.publish(bad[kind][i])
            time.sleep(0.0005)  # about 3,000 hostile messages a second: a stream, not a flood that overruns any reader
            if i % (PAYLOADS // 6) == 0 and good < 6:  # a good sample now and then: along the bottom row, right
                t = t0 + good * 1_000_000_000
                good_pubs["pose"].publish(pose_msg(t, 0.5 + good, 0.5))
                good_pubs["action"].publish(twist_msg(t, 1.0))
                good += 1
        good_pubs["pose"].publish(pose_msg(t0 + good * 1_000_000_000, 0.5 + good, 0.5))  # the last pose, then the episode's end
        good_pubs["episode"].publish(String(data="end"))
        wait_for(
            lambda: listener.diag().get("accepted_transitions") == str(good), 30, f"{good} good transitions accepted", detail=listener.diag
        )
        assert procs[0].poll() is None, log.read_text()
        diag = listener.diag()
        assert int(diag["rejected.malformed"]) >= PAYLOADS, diag  # most of the pose and action payloads (DDS drops many others)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=20)
        spinner.close()
    assert "Traceback" not in log.read_text(), log.read_text()
