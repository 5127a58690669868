"""``irld-ros replay``: publish a bag over DDS with its original timing (like ``ros2 bag play``).

Each topic is offered with its recorded QoS (the latched map reaches late joiners);
``--clock`` also publishes the bag time on /clock for nodes with ``use_sim_time``.
Publishing starts once every volatile topic has a subscriber (or the wait ends: the
topics without one are named and the replay goes on); at the end a line per topic gives
the messages sent and, where an irld estimator node took them, how many it counted.
ROS arguments go after ``--ros-args``.
"""

from __future__ import annotations

import argparse
import math
import sys

from .flags import InputPath, Number, Remapping, TopicName


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``replay`` subcommand."""
    p = sub.add_parser("replay", help="publish a bag over DDS with its original timing", description=__doc__)
    p.add_argument("bag", type=InputPath("bag"), help="bag directory (metadata.yaml + .mcap) or .mcap file")
    p.add_argument(
        "--rate",
        type=Number("replay rate", lo=0.0, open_lo=True, allow_inf=True),
        default=1.0,
        help="speed as a multiple of real time (default: 1; inf = as fast as possible)",
    )
    p.add_argument("--loop", action="store_true", help="start again after the last message (until Ctrl-C)")
    p.add_argument("--topics", type=TopicName(), nargs="+", default=None, metavar="TOPIC", help="only these topics (default: all)")
    p.add_argument(
        "--remap", type=Remapping(), action="append", default=[], metavar="FROM:=TO", help="publish topic FROM as TO (repeatable)"
    )
    p.add_argument(
        "--clock",
        nargs="?",
        type=Number("clock rate", lo=0.0, open_lo=True),
        const=100.0,
        default=None,
        metavar="HZ",
        help="publish the bag time on /clock, at HZ while waiting (default when given: 100)",
    )
    p.add_argument(
        "--wait-for-subscribers",
        type=Number("wait for subscribers", lo=0.0),
        default=10.0,
        metavar="S",
        help="wait up to S seconds for a subscriber on every volatile topic (and /clock) before starting; "
        "those still without one are named and the replay goes on (default: 10; 0 = no wait and no delivery count)",
    )
    p.add_argument(
        "--delay",
        type=Number("delay", lo=0.0),
        default=0.5,
        metavar="S",
        help="pause after that wait, before the first message, so both ends of every match know of it (s; default: 0.5)",
    )
    p.add_argument(
        "--max-message-rate",
        type=Number("message rate limit", lo=0.0, open_lo=True, allow_inf=True),
        default=500.0,
        metavar="N",
        help="at most N messages per wall second, whatever --rate: a burst is spread out (default: 500; inf = no limit)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run, accepts_ros_args=True)


def run(args: argparse.Namespace) -> int:
    """Replay the bag; print what was published per topic and what the subscribing estimator nodes counted."""
    from ..ros.replay import ReplayOptions, parse_remaps, replay

    options = ReplayOptions(
        rate=args.rate,
        loop=args.loop,
        topics=args.topics,
        remap=parse_remaps(args.remap),
        clock_hz=args.clock,
        wait_for_subscribers_s=args.wait_for_subscribers,
        delay_s=args.delay,
        max_message_rate=args.max_message_rate,
        progress=None if args.quiet else sys.stderr,
    )
    stats = replay(args.bag, options, ros_args=args.extra_args)
    speed = "inf" if math.isinf(stats.speed) else f"{stats.speed:.1f}"
    print(f"replayed {stats.messages} messages of {args.bag} ({stats.bag_s:.1f} s of bag time) in {stats.wall_s:.2f} s: x{speed} real time")
    print("\n".join(stats.table()))
    print(stats.verdict())
    return 0
