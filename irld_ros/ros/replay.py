"""Publish a bag over DDS with its original timing: ``irld-ros replay`` (like ``ros2 bag play``).

Messages are published as recorded (raw CDR, no decoding) in log-time order; message i
goes out ``(t_i - t_0) / rate`` seconds after the first (``rate = inf``: as fast as
possible), but at most ``max_message_rate`` messages per wall second: each message gets
the next slot of a schedule ``1 / max_message_rate`` apart (after a late wake-up up to
:data:`CATCH_UP` go out together), which holds every topic back together, so the order
of the messages is kept.  Each topic is offered with its recorded QoS (:func:`irld_ros.bags.playback_qos`),
so the latched ``map`` and ``goal`` reach late subscribers.  With ``clock_hz`` the bag
time is also published on ``/clock`` (rosgraph_msgs/Clock) for nodes with
``use_sim_time``: the bag's start before the first message, the message's log time
before every message and, at ``clock_hz``, the time reached while waiting.

Before the first message (:meth:`Replayer.wait_for_subscribers`) the replay waits up to
``wait_for_subscribers_s`` until every volatile topic (and ``/clock``) has a matched
subscription, then ``delay_s`` more, so that both ends of every match know each other:
a sample published before that is lost to a volatile subscriber.  Topics still without
a subscriber when the wait ends are named in one line and the replay goes on, as
``ros2 bag play`` would.

At the end the replay waits for its reliable subscribers' acknowledgements and counts
what the subscribed estimator nodes took (:mod:`irld_ros.ros.delivery`).
"""

from __future__ import annotations

import importlib
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..bags import BagReader, canonical_type, playback_qos
from ..core.errors import BagError
from .convert import rclpy_qos
from .delivery import DIAGNOSTICS_WAIT_S, FINAL_WAIT_S, DeliveryCheck, ReplayStats, node_names

ACK_WAIT_S = 5.0
"""After the last message: how long reliable subscribers get to acknowledge every sample, all
topics together (Fast DDS asks for acknowledgements every few seconds)."""
CATCH_UP = 10
"""Messages the rate limit lets out at once to catch up with its schedule after a late wake-up."""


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
            volatile topic (and /clock) has a matched subscriber (0 = do not wait, and
            check no delivery).
        delay_s: pause after that wait, before the first message (both ends of a match
            learn of it at slightly different times).
        max_message_rate: at most this many messages per wall second (> 0; inf = no
            limit), whatever the rate: a burst in the bag is spread out.
        progress: where the progress line goes (None = silent).
        warnings: where the line naming topics without a subscriber goes (None = silent).
    """

    rate: float = 1.0
    loop: bool = False
    topics: list[str] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    clock_hz: float | None = None
    wait_for_subscribers_s: float = 10.0
    delay_s: float = 0.5
    max_message_rate: float = 500.0
    progress: TextIO | None = sys.stderr
    warnings: TextIO | None = sys.stderr

    def validate(self) -> ReplayOptions:
        """BagError naming the first bad option."""
        if not (self.rate > 0) or math.isnan(self.rate):
            raise BagError(f"replay rate must be > 0 (a multiple of real time, inf = as fast as possible), got {self.rate!r}")
        if self.clock_hz is not None and not (0 < self.clock_hz < math.inf):
            raise BagError(f"clock rate must be a finite number of Hz > 0, got {self.clock_hz!r}")
        if not (self.wait_for_subscribers_s >= 0 and self.delay_s >= 0):
            raise BagError("waits must be >= 0 s")
        if not (self.max_message_rate > 0):
            raise BagError(f"message rate limit must be > 0 messages per second (inf = no limit), got {self.max_message_rate!r}")
        return self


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
    """Publishers for a bag's topics on an rclpy node, and the timed publishing loop.

    The node must be spun by the caller (it receives /diagnostics for the delivery check).
    """

    def __init__(self, node: Any, bag: BagReader, options: ReplayOptions) -> None:
        self.node = node
        self.bag = bag
        self.options = options.validate()
        self.topics = _select(bag, options.topics)
        self.publishers: dict[str, Any] = {}
        self.names: dict[str, str] = {}
        """Recorded topic -> published topic."""
        self.volatile: list[str] = []
        """Recorded topics published volatile (a late subscriber misses what came before)."""
        for name in self.topics:
            info = bag.topics[name]
            qos = playback_qos(info.offered_qos_profiles)
            self.names[name] = options.remap.get(name, name)
            self.publishers[name] = node.create_publisher(message_class(info.type), self.names[name], rclpy_qos(qos))
            if qos.durability != "transient_local":
                self.volatile.append(name)
        self.clock_pub = None
        if options.clock_hz is not None:
            from rclpy.qos import QoSProfile
            from rosgraph_msgs.msg import Clock

            self._clock_type = Clock
            self.clock_pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
        self.check = DeliveryCheck(node) if options.wait_for_subscribers_s > 0 else None
        self._slot = -math.inf
        self._clock_ns = bag.start_ns

    def _waited_for(self) -> dict[str, Any]:
        out = {self.names[n]: self.publishers[n] for n in self.volatile}
        if self.clock_pub is not None:
            out["/clock"] = self.clock_pub
        return out

    def unmatched(self) -> list[str]:
        """The volatile topics (and /clock) that have no matched subscriber now."""
        return sorted(t for t, p in self._waited_for().items() if p.get_subscription_count() == 0)

    def wait_for_subscribers(self, timeout_s: float) -> list[str]:
        """Wait up to ``timeout_s`` until every volatile topic (and /clock) has a matched subscriber; those still without one."""
        deadline = time.monotonic() + timeout_s
        while (missing := self.unmatched()) and time.monotonic() < deadline:
            self._clock(self.bag.start_ns)
            time.sleep(0.02)
        return missing

    def _clock(self, t_ns: int) -> None:
        if self.clock_pub is not None:
            self._clock_ns = int(t_ns)
            msg = self._clock_type()
            msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
            self.clock_pub.publish(msg)

    def _say(self, line: str, end: str = "\n") -> None:
        if self.options.progress is not None:
            print(line, end=end, file=self.options.progress, flush=True)

    def run(self) -> ReplayStats:
        """Wait for subscribers, publish the bag (once, or forever with ``loop``), count what was delivered."""
        o = self.options
        stats = ReplayStats()
        if o.wait_for_subscribers_s > 0:
            stats.unmatched = self.wait_for_subscribers(o.wait_for_subscribers_s)
            if stats.unmatched and o.warnings is not None:
                print(
                    f"[replay] no subscriber on {', '.join(stats.unmatched)} after {o.wait_for_subscribers_s:g} s; "
                    "publishing anyway (what they miss is lost)",
                    file=o.warnings,
                    flush=True,
                )
        self._clock(self.bag.start_ns)
        settle_end = time.monotonic() + o.delay_s
        if self.check is not None:
            stats.counted = True
            topics = [self.names[n] for n in self.topics]
            self.check.take_baseline(topics, o.delay_s + DIAGNOSTICS_WAIT_S, lambda: self._clock(self.bag.start_ns))
        while time.monotonic() < settle_end:
            self._clock(self.bag.start_ns)
            time.sleep(min(0.02, max(0.0, settle_end - time.monotonic())))
        total = sum(self.bag.topics[n].message_count for n in self.topics)
        duration = (self.bag.end_ns - self.bag.start_ns) / 1e9
        wall0 = time.monotonic()
        while True:
            self._pass(stats, total, duration)
            stats.loops += 1
            if not o.loop:
                break
        stats.wall_s = time.monotonic() - wall0
        self._say(
            f"\r[replay] done: {stats.messages} messages, {stats.bag_s:.1f} s of bag time in {stats.wall_s:.2f} s (x{stats.speed:.1f} real time)"
        )
        self._finish(stats)
        return stats

    def _finish(self, stats: ReplayStats) -> None:
        """Acknowledgements of reliable subscribers, subscribers per topic, the nodes' counts."""
        from rclpy.qos import ReliabilityPolicy

        end_ns, wall_end, rate = self._clock_ns, time.monotonic(), self.options.rate
        deadline = wall_end + ACK_WAIT_S
        for name, pub in self.publishers.items():
            topic = self.names[name]
            infos = self.node.get_subscriptions_info_by_topic(topic)
            stats.subscribers[topic] = node_names(infos)
            if any(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos):
                stats.acked[topic] = bool(pub.wait_for_all_acked(_duration(max(0.0, deadline - time.monotonic()))))

        def keep_clock_moving() -> None:  # nodes on sim time publish their status on sim-time timers
            self._clock(end_ns + int((time.monotonic() - wall_end) * (rate if math.isfinite(rate) else 1.0) * 1e9))

        if self.check is not None:
            stats.deliveries = self.check.deliveries(stats.sent, FINAL_WAIT_S, keep_clock_moving)

    def _wait_until(self, target: float, t0: int, start: float, next_ns: int) -> None:
        """Sleep until monotonic ``target``, publishing on /clock at ``clock_hz`` the bag time reached
        (never past ``next_ns``, the next message's log time: a late message does not turn the clock back)."""
        o = self.options
        period = 1.0 / o.clock_hz if o.clock_hz else 0.05
        while (now := time.monotonic()) < target:
            if self.clock_pub is not None and math.isfinite(o.rate):
                self._clock(min(next_ns, t0 + int((now - start) * o.rate * 1e9)))
            time.sleep(min(period, target - now))

    def _pass(self, stats: ReplayStats, total: int, duration: float) -> None:
        o = self.options
        start = time.monotonic()
        t0: int | None = None
        last_print = 0.0
        gap = 1.0 / o.max_message_rate
        n = 0
        for m in self.bag.messages(self.topics):
            if t0 is None:
                t0 = m.log_time_ns
            offset = (m.log_time_ns - t0) / 1e9
            target = start + offset / o.rate if math.isfinite(o.rate) else -math.inf
            # the limit's slots are 1/N apart; a late one (a sleep that overran) is caught up, by CATCH_UP slots at most
            self._slot = max(target, self._slot + gap, time.monotonic() - CATCH_UP * gap)
            self._wait_until(self._slot, t0, start, m.log_time_ns)
            self._clock(m.log_time_ns)
            self.publishers[m.topic].publish(m.data)
            n += 1
            stats.messages += 1
            stats.sent[self.names[m.topic]] += 1
            if o.progress is not None and (now := time.monotonic()) - last_print > 0.2:
                last_print = now
                self._say(f"\r[replay] {offset:7.1f} / {duration:.1f} s bag time  {n}/{total} messages  pass {stats.loops + 1}", end="")
        if t0 is not None:
            stats.bag_s += duration


def _duration(seconds: float) -> Any:
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(seconds * 1e9))


def replay(path: str | Path, options: ReplayOptions, *, ros_args: list[str] | None = None) -> ReplayStats:
    """Replay a bag in a node of its own (``irld_replay``, spun in a thread for /diagnostics) and shut down."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    bag = BagReader(path)
    rclpy.init(args=["irld-ros", *(ros_args or [])], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("irld_replay")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
    try:
        replayer = Replayer(node, bag, options)
        spinner.start()
        return replayer.run()
    finally:
        executor.shutdown(timeout_sec=2.0)
        rclpy.try_shutdown()  # the context's shutdown wakes a spin still waiting, whatever the load
        if spinner.is_alive():
            spinner.join(timeout=5.0)  # the spin thread ends before the node goes
        if not spinner.is_alive():
            node.destroy_node()  # destroying a node a live spin still holds can block for ever; the process ends it


def _spin(executor: Any) -> None:
    try:
        executor.spin()
    except Exception:  # noqa: BLE001 - shutdown races end the spin thread
        pass
