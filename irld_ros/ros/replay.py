"""Publish a bag over DDS with its original timing: ``irld-ros replay`` (like ``ros2 bag play``).

Messages are published as recorded (raw CDR, no decoding) in log-time order; message i
goes out ``(t_i - t_0) / rate`` seconds after the first (``rate = inf``: as fast as
possible).  Each topic is offered with its recorded QoS (:func:`irld_ros.bags.playback_qos`),
so the latched ``map`` and ``goal`` reach late subscribers.  With ``clock_hz`` the bag
time is also published on ``/clock`` (rosgraph_msgs/Clock) for nodes with
``use_sim_time``: before every message and at ``clock_hz`` while waiting.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..bags import BagReader, canonical_type, playback_qos
from ..core.errors import BagError
from .convert import rclpy_qos


def message_class(type_name: str) -> Any:
    """The installed Python class of a ``pkg/msg/Type``; BagError if it is not installed."""
    pkg, ns, name = canonical_type(type_name).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError):
        raise BagError(
            f"message type {type_name!r} is not installed (no Python module {pkg}.{ns} with {name}); cannot publish or subscribe to it"
        ) from None


def parse_remaps(items: list[str]) -> dict[str, str]:
    """``from:=to`` pairs as a dict of absolute topic names."""
    out = {}
    for item in items:
        if ":=" not in item or not item.split(":=", 1)[0] or not item.split(":=", 1)[1]:
            raise BagError(f"remapping {item!r} must be of the form from:=to")
        a, b = item.split(":=", 1)
        out["/" + a.lstrip("/")] = "/" + b.lstrip("/")
    return out


@dataclass
class ReplayOptions:
    """How to replay a bag.

    Attributes:
        rate: playback speed as a multiple of real time (> 0; inf = as fast as possible).
        loop: start again from the beginning after the last message.
        topics: only these topics (relative or absolute names); None = all.
        remap: recorded topic -> published topic (absolute names).
        clock_hz: publish /clock at this rate (Hz) while waiting; None = no /clock.
        wait_for_subscribers_s: before starting, wait up to this long until every
            volatile topic has a subscriber (0 = do not wait).
        delay_s: pause after creating the publishers (discovery), before the first message.
        progress: where the progress line goes (None = silent).
    """

    rate: float = 1.0
    loop: bool = False
    topics: list[str] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    clock_hz: float | None = None
    wait_for_subscribers_s: float = 0.0
    delay_s: float = 0.2
    progress: TextIO | None = sys.stderr

    def validate(self) -> ReplayOptions:
        """BagError naming the first bad option."""
        if not (self.rate > 0) or math.isnan(self.rate):
            raise BagError(f"replay rate must be > 0 (a multiple of real time, inf = as fast as possible), got {self.rate!r}")
        if self.clock_hz is not None and not (0 < self.clock_hz < math.inf):
            raise BagError(f"clock rate must be a finite number of Hz > 0, got {self.clock_hz!r}")
        if self.wait_for_subscribers_s < 0 or self.delay_s < 0:
            raise BagError("waits must be >= 0 s")
        return self


@dataclass
class ReplayStats:
    """What a replay did: messages published, bag seconds covered, wall seconds spent."""

    messages: int = 0
    bag_s: float = 0.0
    wall_s: float = 0.0
    loops: int = 0

    @property
    def speed(self) -> float:
        """Achieved bag seconds per wall second (multiple of real time)."""
        return self.bag_s / self.wall_s if self.wall_s > 0 else math.inf


def _select(bag: BagReader, topics: list[str] | None) -> list[str]:
    if topics is None:
        return sorted(bag.topics)
    chosen = []
    for name in topics:
        info = bag.find_topic(name)
        if info is None:
            raise BagError(f"bag {str(bag.path)!r} has no topic {name!r}; it has {sorted(bag.topics)}")
        chosen.append(info.name)
    return chosen


class Replayer:
    """Publishers for a bag's topics on an rclpy node, and the timed publishing loop."""

    def __init__(self, node: Any, bag: BagReader, options: ReplayOptions) -> None:
        self.node = node
        self.bag = bag
        self.options = options.validate()
        self.topics = _select(bag, options.topics)
        self.publishers: dict[str, Any] = {}
        self.volatile: list[Any] = []
        for name in self.topics:
            info = bag.topics[name]
            qos = playback_qos(info.offered_qos_profiles)
            pub = node.create_publisher(message_class(info.type), options.remap.get(name, name), rclpy_qos(qos))
            self.publishers[name] = pub
            if qos.durability != "transient_local":
                self.volatile.append(pub)
        self.clock_pub = None
        if options.clock_hz is not None:
            from rclpy.qos import QoSProfile
            from rosgraph_msgs.msg import Clock

            self._clock_type = Clock
            self.clock_pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait until every volatile topic has a subscriber (True) or the timeout passes (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.volatile):
                return True
            time.sleep(0.02)
        return all(p.get_subscription_count() > 0 for p in self.volatile)

    def _clock(self, t_ns: int) -> None:
        if self.clock_pub is not None:
            msg = self._clock_type()
            msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
            self.clock_pub.publish(msg)

    def run(self) -> ReplayStats:
        """Publish the bag (once, or forever with ``loop``); returns what was done."""
        o = self.options
        if o.wait_for_subscribers_s > 0 and not self.wait_for_subscribers(o.wait_for_subscribers_s):
            missing = [n for n, p in self.publishers.items() if p in self.volatile and p.get_subscription_count() == 0]
            raise BagError(f"no subscriber appeared within {o.wait_for_subscribers_s:g} s for {missing}")
        time.sleep(o.delay_s)
        stats = ReplayStats()
        total = sum(self.bag.topics[n].message_count for n in self.topics)
        duration = (self.bag.end_ns - self.bag.start_ns) / 1e9
        wall0 = time.monotonic()
        while True:
            self._pass(stats, total, duration)
            stats.loops += 1
            if not o.loop:
                break
        stats.wall_s = time.monotonic() - wall0
        for pub in self.publishers.values():  # let reliable subscribers receive the tail before the publishers go
            if pub.get_subscription_count() > 0:
                pub.wait_for_all_acked(_duration(2.0))
        if o.progress is not None:
            print(
                f"\r[replay] done: {stats.messages} messages, {stats.bag_s:.1f} s of bag time in {stats.wall_s:.2f} s (x{stats.speed:.1f} real time)",
                file=o.progress,
            )
        return stats

    def _pass(self, stats: ReplayStats, total: int, duration: float) -> None:
        o = self.options
        start = time.monotonic()
        t0: int | None = None
        last_print = 0.0
        period = 1.0 / o.clock_hz if o.clock_hz else None
        n = 0
        for m in self.bag.messages(self.topics):
            if t0 is None:
                t0 = m.log_time_ns
            offset = (m.log_time_ns - t0) / 1e9
            if math.isfinite(o.rate):
                target = start + offset / o.rate
                while True:
                    now = time.monotonic()
                    if now >= target:
                        break
                    if period is not None:
                        self._clock(t0 + int((now - start) * o.rate * 1e9))
                        time.sleep(min(period, target - now))
                    else:
                        time.sleep(min(0.05, target - now))
            self._clock(m.log_time_ns)
            self.publishers[m.topic].publish(m.data)
            n += 1
            stats.messages += 1
            now = time.monotonic()
            if o.progress is not None and now - last_print > 0.2:
                last_print = now
                print(
                    f"\r[replay] {offset:7.1f} / {duration:.1f} s bag time  {n}/{total} messages  pass {stats.loops + 1}",
                    end="",
                    file=o.progress,
                    flush=True,
                )
        if t0 is not None:
            stats.bag_s += duration


def _duration(seconds: float) -> Any:
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(seconds * 1e9))


def replay(path: str | Path, options: ReplayOptions, *, ros_args: list[str] | None = None) -> ReplayStats:
    """Replay a bag in a node of its own (``irld_replay``) and shut down."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    bag = BagReader(path)
    rclpy.init(args=["irld-ros", *(ros_args or [])], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("irld_replay")
    try:
        return Replayer(node, bag, options).run()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
