"""Record topics from DDS to a bag: ``irld-ros record`` (like ``ros2 bag record``).

By default it records everything the estimator node publishes (topics under
``/estimator/``: transition parameters, their std, tile types, capability map,
markers) and, with ``inputs``, the demonstration topics too.  Topics are discovered
while recording (a publisher may appear late); each is subscribed with a QoS that
matches all its publishers' offers (transient_local when they all are, so latched
results are captured) and recorded with those offers in ``offered_qos_profiles``.
Messages are written as received (raw CDR) with the publisher's send time (the DDS
source timestamp) as log and publish time, so the bag keeps the order in which they were
sent even where DDS delivers two topics out of order (an episode marker overtaking the last
pose); the receive time is used where the middleware gives no source timestamp.  The
bag is finished on SIGINT / SIGTERM or after ``duration_s``; until then it is a hidden
``.part`` file.
"""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..bags import BagWriter, Qos
from ..bags.demonstrations import TOPICS
from ..core.errors import BagError
from .convert import rclpy_qos
from .replay import message_class

DEFAULT_PREFIX = "/estimator/"
INPUT_TOPICS = tuple("/" + t for t in TOPICS)


@dataclass
class RecordOptions:
    """What to record.

    Attributes:
        topics: exact topic names to record (absolute or relative to /).
        prefix: also record every topic under this namespace ('' = none).
        inputs: also record the demonstration topics (human/pose, ..., map, goal).
        duration_s: stop after this long (None = until SIGINT / SIGTERM).
        discovery_period_s: how often to look for new matching topics.
        progress: where the progress line goes (None = silent).
    """

    topics: list[str] = field(default_factory=list)
    prefix: str = DEFAULT_PREFIX
    inputs: bool = False
    duration_s: float | None = None
    discovery_period_s: float = 0.25
    progress: TextIO | None = sys.stderr

    def wanted(self, topic: str) -> bool:
        """Whether a discovered topic is to be recorded."""
        names = {"/" + t.lstrip("/") for t in self.topics}
        if self.inputs:
            names |= set(INPUT_TOPICS)
        return topic in names or bool(self.prefix and topic.startswith("/" + self.prefix.strip("/") + "/"))


def _offer(info: Any) -> Qos:
    """A publisher endpoint's offered QoS as a :class:`~irld_ros.bags.Qos`."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    p = info.qos_profile
    return Qos(
        reliability="best_effort" if p.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable",
        durability="transient_local" if p.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile",
        history="keep_all" if p.history == HistoryPolicy.KEEP_ALL else "keep_last",
        depth=int(p.depth),
    )


def request_qos(offers: list[Qos]) -> Qos:
    """rosbag2's rule: reliable / transient_local only when every publisher offers it; the
    history keep_all, so that a recorder slower than a burst for a while loses nothing a
    reliable writer still holds."""
    reliable = bool(offers) and all(o.reliability == "reliable" for o in offers)
    latched = bool(offers) and all(o.durability == "transient_local" for o in offers)
    return Qos(
        reliability="reliable" if reliable else "best_effort",
        durability="transient_local" if latched else "volatile",
        history="keep_all",
        depth=100,
    )


class Recorder:
    """Subscriptions (raw) on an rclpy node writing every message to a :class:`BagWriter`."""

    def __init__(self, node: Any, writer: BagWriter, options: RecordOptions) -> None:
        self.node = node
        self.writer = writer
        self.options = options
        self.subscriptions: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def discover(self) -> list[str]:
        """Subscribe to matching topics that appeared since the last call; returns them."""
        new = []
        for name, types in self.node.get_topic_names_and_types():
            if name in self.subscriptions or not self.options.wanted(name) or not types:
                continue
            offers = [_offer(i) for i in self.node.get_publishers_info_by_topic(name)]
            if not offers:
                continue  # only subscribers so far: wait for a publisher's QoS
            type_name = types[0]
            cls = message_class(type_name)
            self.writer.add_topic(name, type_name, "\n".join(o.to_yaml() for o in offers))
            self.counts[name] = 0
            self.subscriptions[name] = self.node.create_subscription(
                cls, name, self._callback(name), rclpy_qos(request_qos(offers)), raw=True
            )
            new.append(name)
        return new

    def _callback(self, topic: str) -> Any:
        def on_message(data: bytes, info: dict) -> None:
            sent = int(info.get("source_timestamp") or 0) if isinstance(info, dict) else 0
            self.writer.write(topic, data, log_time_ns=sent if sent > 0 else time.time_ns())
            self.counts[topic] += 1

        return on_message


def record(out: str | Path, options: RecordOptions, *, ros_args: list[str] | None = None) -> dict[str, int]:
    """Record until SIGINT / SIGTERM or ``duration_s``; returns messages per topic."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    if options.duration_s is not None and not options.duration_s > 0:
        raise BagError(f"duration must be > 0 s, got {options.duration_s!r}")
    stop = {"flag": False}

    def request_stop(signum: int, frame: Any) -> None:
        stop["flag"] = True

    writer = BagWriter(out)
    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node = executor = None
    try:
        rclpy.init(args=["irld-ros", *(ros_args or [])], signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("irld_record")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        recorder = Recorder(node, writer, options)
        start = time.monotonic()
        next_discovery = 0.0
        last_print = 0.0
        while not stop["flag"]:
            now = time.monotonic()
            if options.duration_s is not None and now - start >= options.duration_s:
                break
            if now >= next_discovery:
                recorder.discover()
                next_discovery = now + options.discovery_period_s
            executor.spin_once(timeout_sec=0.05)
            if options.progress is not None and now - last_print > 0.5:
                last_print = now
                total = sum(recorder.counts.values())
                print(
                    f"\r[record] {now - start:6.1f} s  {len(recorder.counts)} topics  {total} messages",
                    end="",
                    file=options.progress,
                    flush=True,
                )
        writer.close()
    except BaseException:
        writer.abort()
        raise
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if options.progress is not None:
        print(
            f"\r[record] wrote {writer.path}: {sum(recorder.counts.values())} messages on {len(recorder.counts)} topics",
            file=options.progress,
        )
    return dict(recorder.counts)
