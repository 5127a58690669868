"""The load figures of docs/reliability.md and the README, measured: the node as its own
process, a publisher in this test at a fixed rate.

- reliable keep_all (the QoS the README recommends for lossless ingest) at 1,000 pairs/s
  through a 20 s SIGSTOP of the node, run as the launch files run it (with the participant
  profile config/fastdds_estimator.xml): every pair received and accepted.  Without the
  profile Fast DDS's participant lease is 20 s, and a node stopped that long is dropped by
  its writers, whose unacknowledged samples go with it (measured: a 20 s stop lost about
  one writer history, 5,000 samples per topic, counted as sequence gaps);
- the default QoS (the contract's reliable writer, the node's best-effort readers) at
  5,000 pairs/s, 5 runs: losses allowed and counted, no false transition accepted (every
  accepted (s, a, s') is the one sent at its stamp).

With ``IRLD_RECORD_RESULTS=1`` each test writes what it measured to
``docs/results/load.json``; docs/reliability.md's load table is generated from that file
(``python -m irld_ros.experiments.results_md --write``), so no figure there is one a test
did not produce.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy._rclpy_pybind11 import RCLError
from ros_util import FASTDDS_PROFILE, PROFILE_ENV, ROOT, Listener, Spinner, fastdds_lease_s, node_process, wait_for
from std_msgs.msg import String

from irld_ros import interfaces as I
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.thesis import designed_map
from irld_ros.interfaces import Qos
from irld_ros.node.persistence import LOG_NAME, decode_records
from irld_ros.ros.convert import rclpy_qos
from irld_ros.ros.person import PersonPublisher

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RESULTS = ROOT / "docs" / "results" / "load.json"
DT_NS = 10_000_000  # stamps 10 ms apart: far beyond the pairing tolerance, whatever the publication rate
KEEP_ALL = [
    f"qos_overrides./{t}.subscription.{p}" for t in (I.POSE.name, I.ACTION.name) for p in ("reliability:=reliable", "history:=keep_all")
]


def record(name: str, figures: dict) -> None:
    """Store ``figures`` under ``name`` in docs/results/load.json (only with IRLD_RECORD_RESULTS=1)."""
    if os.environ.get("IRLD_RECORD_RESULTS") != "1":
        return
    stored = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    stored[name] = figures
    RESULTS.write_text(json.dumps(stored, indent=2, sort_keys=True) + "\n")


class Load:
    """A node process (state in ``tmp_path``) and a feeder publishing pairs on one random walk."""

    def __init__(self, tmp_path: Path, *, writer: Qos, reader_overrides: list[str], node_env: dict[str, str] | None = None) -> None:
        self.state = tmp_path / "state"
        args = ["--ros-args", "-p", "map_file:=designed", "-p", "method:=mle", "-p", f"state_dir:={self.state}"]
        args += ["-p", "diagnostics_period:=0.2", "-p", "update_on_episode_end:=false", "-p", "max_transitions:=1000000"]
        for o in reader_overrides:
            args += ["-p", o]
        self.log = tmp_path / "node.log"
        self.proc = node_process(args, log=self.log, env=node_env)
        self.spinner = Spinner()
        feeder = self.spinner.node("load_figures_feeder")
        self.listener = Listener(feeder)
        self.tile_map = designed_map()
        self.person = PersonPublisher(feeder, self.tile_map, GridGeometry(*self.tile_map.shape))
        self.pose_pub = feeder.create_publisher(PoseStamped, I.POSE.name, rclpy_qos(writer))
        self.action_pub = feeder.create_publisher(TwistStamped, I.ACTION.name, rclpy_qos(writer))
        wait_for(
            lambda: min(self.pose_pub.get_subscription_count(), self.action_pub.get_subscription_count()) > 0, 30, "the node's readers"
        )
        assert self.person.handshake(self.listener.heard_episode_command, 30.0), "the node never counted an episode command"
        self.sent: dict[int, tuple[int, int, int]] = {}  # stamp of s' -> (s, a, s') sent
        self.pairs = 0
        self._succ, self._rng = successors(self.tile_map), np.random.default_rng(7)
        self._s = int(self.tile_map.start_states[0])
        self._t = time.time_ns() - 10**12  # stamps in the node's past, 10 ms apart

    def episode(self, pairs: int, rate: float, *, during=None) -> float:
        """One episode of ``pairs`` pairs at ``rate`` pairs/s ("start" ... "end"); ``during(i)``
        is called before pair i.  The rate achieved (pairs/s)."""
        messages, last = [], None
        for _ in range(pairs):  # built first, so the publication rate is the writer's, not the message building's
            a = int(self._rng.integers(0, 5))
            self._t += DT_NS
            if last is not None:
                self.sent[self._t] = (last[0], last[1], self._s)
            messages.append(self.person.messages(self._s, a, self._t))
            last, self._s = (self._s, a), int(self._succ[self._s, a])
        self.person.episode.publish(String(data="start"))
        start = time.monotonic()
        for i, pair in enumerate(messages):
            if during is not None:
                during(i)
            ahead = start + i / rate - time.monotonic()
            if ahead > 0.002:
                time.sleep(ahead)
            for pub, msg in zip((self.pose_pub, self.action_pub), pair):
                for _ in range(100_000):
                    try:
                        pub.publish(msg)
                        break
                    except RCLError:  # a reliable keep_all writer refuses while its history is full
                        time.sleep(0.001)
        achieved = pairs / (time.monotonic() - start)
        self.person.episode.publish(String(data="end"))
        self.pairs += pairs
        return achieved

    def settled(self) -> dict[str, str]:
        """The diagnostics once every pose is accounted for (taken or counted lost) or the count
        stood still for 2 s, and the reorder window is empty."""
        counts: list[int] = []

        def done() -> bool:
            diag = self.listener.fresh_diag()
            counts.append(int(diag.get("received.pose", "0")))
            lost = int(diag.get("lost.pose.sequence_gaps", "0"))
            return (counts[-1] + lost >= self.pairs or counts[-10:].count(counts[-1]) == 10) and diag["reorder_waiting"] == diag[
                "held_episode_commands"
            ] == "0"

        wait_for(done, 120, "the node to take every pair", interval=0.0)
        time.sleep(0.5)
        return self.listener.fresh_diag()

    def false_transitions(self) -> tuple[int, int]:
        """(accepted transitions in the log, those that are not the one sent at their stamp)."""
        records, _ = decode_records((self.state / LOG_NAME).read_bytes())
        return len(records), sum(self.sent.get(r.stamp_ns) != (r.s, r.a, r.s_next) for r in records)

    def close(self) -> None:
        self.spinner.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGINT)
        assert self.proc.wait(timeout=30) == 0, self.log.read_text()


def test_reliable_keep_all_loses_nothing_through_a_20_s_sigstop_at_1000_pairs_per_s(tmp_path):
    pairs, rate, stop_at, stop_s = 12_000, 1000.0, 1000, 20.0
    writer = Qos(reliability="reliable", history="keep_all")
    load = Load(tmp_path, writer=writer, reader_overrides=KEEP_ALL, node_env=PROFILE_ENV)
    stopped: list[float] = []

    def resume() -> None:
        load.proc.send_signal(signal.SIGCONT)
        stopped.append(time.monotonic())

    def during(i: int) -> None:  # the writer blocks once its history is full: the SIGCONT comes from a timer
        if i == stop_at:
            load.proc.send_signal(signal.SIGSTOP)
            stopped.append(time.monotonic())
            threading.Timer(stop_s, resume).start()

    try:
        achieved = load.episode(pairs, rate, during=during)
        wait_for(lambda: len(stopped) == 2, stop_s + 5, "the SIGCONT")
        diag = load.settled()
        accepted, false = load.false_transitions()
    finally:
        load.close()
    figures = {
        "pairs_sent": pairs,
        "rate_target": rate,
        "rate_achieved": round(achieved, 1),
        "sigstop_s": round(stopped[1] - stopped[0], 1),
        "pairs_received": int(diag["received.pose"]),
        "lost": int(diag["lost.pose.sequence_gaps"]) + int(diag["lost.action.sequence_gaps"]),
        "transitions_accepted": accepted,
        "transitions_expected": pairs - 1,
        "false_transitions": false,
        "pairing_overflow": int(diag.get("queue.pairing_overflow", "0")),
        "lost_middleware": int(diag["lost.pose.middleware"]) + int(diag["lost.action.middleware"]),
        "max_taken_at_once": int(diag["queue.max_taken_at_once"]),
        "participant_lease_s": fastdds_lease_s(FASTDDS_PROFILE),
    }
    record("keep_all_sigstop", figures)
    figures["rejected"] = {k: v for k, v in diag.items() if k.startswith("rejected.") and v != "0"}
    assert figures["sigstop_s"] >= stop_s, figures
    assert figures["pairs_received"] == pairs and diag["received.action"] == str(pairs), figures
    assert figures["lost"] == 0 and accepted == pairs - 1 and false == 0, figures


def test_default_qos_at_5000_pairs_per_s_accepts_no_false_transition_in_5_runs(tmp_path):
    runs, pairs, rate = 5, 10_000, 5000.0
    load = Load(tmp_path, writer=I.SAMPLE_WRITER, reader_overrides=[])
    figures: dict[str, list] = {
        k: []
        for k in (
            "rate_achieved",
            "pairs_received",
            "lost",
            "transitions_accepted",
            "false_transitions",
            "warned_while_losing",
            "warning_after",
        )
    }
    try:
        seen_received, seen_lost, seen_accepted = 0, 0, 0
        for _ in range(runs):
            first = len(load.listener.diagnostics)
            figures["rate_achieved"].append(round(load.episode(pairs, rate), 1))
            diag = load.settled()
            messages = [st.message for arr in load.listener.diagnostics[first:] for st in arr.status if st.hardware_id == "/estimator"]
            figures["warned_while_losing"].append(any(m.startswith("losing samples") for m in messages))
            figures["warning_after"].append(load.listener.fresh_diag()["_message"].startswith("losing samples"))
            accepted, false = load.false_transitions()
            received = int(diag["received.pose"])
            lost = int(diag["lost.pose.sequence_gaps"]) + int(diag["lost.action.sequence_gaps"])
            figures["pairs_received"].append(received - seen_received)
            figures["lost"].append(lost - seen_lost)
            figures["transitions_accepted"].append(accepted - seen_accepted)
            figures["false_transitions"].append(false - sum(figures["false_transitions"]))
            seen_received, seen_lost, seen_accepted = received, lost, accepted
    finally:
        load.close()
    record("default_qos_5000", {"runs": runs, "pairs_sent": pairs, "rate_target": rate, **figures})
    assert figures["false_transitions"] == [0] * runs, figures
    assert figures["warned_while_losing"] == [n > 0 for n in figures["lost"]], "diagnostics WARN while samples are lost"
    assert not any(figures["warning_after"]), "and not once the loss stopped"
    assert all(a <= pairs - 1 for a in figures["transitions_accepted"]), figures
