"""What a replay sent, and what the estimator nodes subscribed to it say they took.

A publisher knows which nodes subscribe to each topic (the ROS graph) and whether its
reliable subscribers acknowledged every sample, which says the sample reached their
reader's history, not that the node took it before a keep_last history replaced it.
An estimator node counts every message it takes as ``received.<name>`` in its
/diagnostics status: :class:`DeliveryCheck` reads those counts before the first
message and after the last, and :class:`ReplayStats` reports per topic what was sent
and what each such node took.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from .. import interfaces as I
from .convert import rclpy_qos

DIAGNOSTICS_WAIT_S = 2.0
"""Before the first message: how long to wait for the first /diagnostics status of each
subscribing node (a node silent for that long is not checked)."""
FINAL_WAIT_S = 10.0
"""After the last message: the longest wait for the nodes' counts to reach what was sent
(or to stop changing over two statuses)."""


@dataclass
class TopicDelivery:
    """One topic's messages to one node: ``delivered`` is the increase of the node's ``received.<name>`` count."""

    topic: str
    node: str
    sent: int
    delivered: int

    @property
    def missing(self) -> int:
        """Messages the node did not take (sent - delivered; negative if another publisher also sent on the topic)."""
        return self.sent - self.delivered


@dataclass
class ReplayStats:
    """What a replay did.

    Attributes:
        messages: messages published.
        sent: messages published per topic (as published, after remapping).
        bag_s, wall_s: bag seconds covered and wall seconds spent publishing.
        loops: passes over the bag.
        unmatched: topics that had no subscriber when the wait ended.
        subscribers: per topic, the nodes subscribed to it at the end.
        acked: per topic with reliable subscribers, whether they acknowledged every sample.
        deliveries: per topic and reporting node, what it took (:class:`DeliveryCheck`).
        counted: the nodes' counts were looked for (not with ``wait_for_subscribers_s`` 0).
    """

    messages: int = 0
    sent: Counter[str] = field(default_factory=Counter)
    bag_s: float = 0.0
    wall_s: float = 0.0
    loops: int = 0
    unmatched: list[str] = field(default_factory=list)
    subscribers: dict[str, list[str]] = field(default_factory=dict)
    acked: dict[str, bool] = field(default_factory=dict)
    deliveries: list[TopicDelivery] = field(default_factory=list)
    counted: bool = False

    @property
    def speed(self) -> float:
        """Achieved bag seconds per wall second (multiple of real time)."""
        return self.bag_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def missing(self) -> int:
        """Messages that a reporting node did not take, over all topics and nodes."""
        return sum(max(0, d.missing) for d in self.deliveries)

    def table(self) -> list[str]:
        """One line per topic: messages sent, and where a node reported them, how many it took."""
        width = max((len(t) for t in self.sent), default=5)
        lines = [f"  {'topic':<{width}}  {'sent':>6}  delivered"]
        for topic in sorted(self.sent):
            got = [f"{d.delivered} to {d.node}" for d in self.deliveries if d.topic == topic]
            if not got:
                n, ack = len(self.subscribers.get(topic, [])), self.acked.get(topic)
                acked = "" if ack is None else ", all acknowledged" if ack else ", not all acknowledged"
                got = [f"? ({n} subscriber{'s' * (n != 1)}{acked})"]
            lines.append(f"  {topic:<{width}}  {self.sent[topic]:>6}  {', '.join(got)}")
        return lines

    def verdict(self) -> str:
        """One sentence: every counted message delivered, or how many were not (per topic and node)."""
        if not self.counted:
            return "delivery not counted (--wait-for-subscribers 0)"
        if not self.deliveries:
            return "delivery not counted: no subscriber reported received.* counts on /diagnostics (an irld estimator node does)"
        short = [d for d in self.deliveries if d.missing > 0]
        if not short:
            nodes = sorted({d.node for d in self.deliveries})
            whose = "its" if len(nodes) == 1 else "their"
            return f"{', '.join(nodes)} took every message sent on {whose} topics (as counted by received.* on /diagnostics)"
        parts = ", ".join(f"{d.missing} of {d.sent} on {d.topic} to {d.node}" for d in short)
        return f"{self.missing} messages were not delivered: {parts} (as counted by received.* on /diagnostics)"


INPUT_NAMES = tuple(t.name.rsplit("/", 1)[-1] for t in I.INPUTS)
"""The last name components of the estimator node's inputs, each counted as ``received.<name>``."""


def received_counts(status: Any) -> dict[str, int] | None:
    """An estimator node's ``received.<name>`` counts in its DiagnosticStatus (a name not yet
    counted is 0); None for a status that is not an estimator's (no ``accepted_transitions``)."""
    values = {kv.key: kv.value for kv in status.values}
    if "accepted_transitions" not in values:
        return None
    return {name: int(v) if (v := values.get(f"received.{name}", "0")).isdigit() else 0 for name in INPUT_NAMES}


UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
"""The node name the graph gives an endpoint whose node it has not yet learnt (rmw_fastrtps_cpp)."""


def node_names(infos: list[Any]) -> list[str]:
    """The fully qualified node names of endpoint infos, without unknown ones."""
    return sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos if UNKNOWN_NODE not in i.node_name})


class DeliveryCheck:
    """The ``received.*`` counts that estimator nodes report on /diagnostics, before and after a replay.

    A node is checked for a topic it subscribes to (the ROS graph) when it reported an
    estimator status (``hardware_id`` its fully qualified name, with
    ``accepted_transitions``) before the first message, and the topic's last name
    component is one of its inputs' (:data:`INPUT_NAMES`: ``/human/pose`` is counted as
    ``received.pose``).  The count in that status is the baseline; what the node took of
    the replay is the increase, exact while nothing else publishes on the topic.
    """

    def __init__(self, node: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.node = node
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[int, dict[str, int]]] = {}  # hardware_id -> (status serial, counts)
        self._serial = 0
        self.baseline: dict[str, dict[str, int]] = {}
        node.create_subscription(DiagnosticArray, I.DIAGNOSTICS.name, self._on_diagnostics, rclpy_qos(I.DIAGNOSTICS_QOS))

    def _on_diagnostics(self, msg: Any) -> None:
        with self._lock:
            for status in msg.status:
                counts = received_counts(status)
                if counts is not None:
                    self._serial += 1
                    self._latest[status.hardware_id] = (self._serial, counts)

    def latest(self, name: str) -> tuple[int, dict[str, int]] | None:
        """The newest counts node ``name`` reported, with the status' arrival serial; None if none came."""
        with self._lock:
            return self._latest.get(name)

    def subscribers(self, topic: str) -> list[str]:
        """Fully qualified names of the nodes subscribed to ``topic`` (one whose name the graph
        does not know yet, ``_NODE_NAME_UNKNOWN_``, is left out)."""
        return node_names(self.node.get_subscriptions_info_by_topic(topic))

    def take_baseline(self, topics: list[str], timeout_s: float, on_wait: Any = None) -> None:
        """Wait up to ``timeout_s`` until every node subscribed to ``topics`` is known by name and has
        reported, and keep their counts (``on_wait`` is called while waiting)."""
        deadline = time.monotonic() + timeout_s
        while True:
            named = all(UNKNOWN_NODE not in i.node_name for t in topics for i in self.node.get_subscriptions_info_by_topic(t))
            wanted = sorted({n for t in topics for n in self.subscribers(t)})
            if (named and all(self.latest(n) is not None for n in wanted)) or time.monotonic() >= deadline:
                break
            if on_wait is not None:
                on_wait()
            time.sleep(0.02)
        for n in wanted:
            got = self.latest(n)
            if got is not None:
                self.baseline[n] = got[1]

    def pairs(self, sent: Counter[str]) -> list[tuple[str, str, str]]:
        """(topic, node, count name) for each topic sent and each baselined node that counts it."""
        out = []
        for topic in sorted(sent):
            key = topic.rstrip("/").rsplit("/", 1)[-1]
            for n in self.subscribers(topic):
                if key in INPUT_NAMES and n in self.baseline:
                    out.append((topic, n, key))
        return out

    def deliveries(self, sent: Counter[str], timeout_s: float, on_wait: Any = None) -> list[TopicDelivery]:
        """What each checked node took of ``sent``, once its counts reach it or stop changing over two statuses.

        ``on_wait`` is called while waiting (the replay keeps /clock moving, so that nodes
        on sim time keep publishing their status).
        """
        pairs = self.pairs(sent)

        def current() -> list[TopicDelivery]:
            out = []
            for topic, n, key in pairs:
                got = self.latest(n)
                now = got[1].get(key, 0) if got is not None else 0
                out.append(TopicDelivery(topic, n, sent[topic], now - self.baseline[n][key]))
            return out

        deadline = time.monotonic() + timeout_s
        seen: dict[str, tuple[int, dict[str, int]]] = {}  # node -> (serial, counts) of its newest status
        unchanged: Counter[str] = Counter()  # node -> statuses since its counts last changed
        while time.monotonic() < deadline:
            now = current()
            short = {d.node for d in now if d.missing > 0}
            if not short:
                return now
            for n in short:
                got = self.latest(n)
                if got is not None and (n not in seen or seen[n][0] != got[0]):
                    unchanged[n] = unchanged[n] + 1 if n in seen and seen[n][1] == got[1] else 0
                    seen[n] = got
            if all(unchanged[n] >= 2 for n in short):
                return now
            if on_wait is not None:
                on_wait()
            time.sleep(0.02)
        return current()
