"""``irld-ros record``: record the estimator node's outputs (and optionally its inputs) to a bag.

Records every topic under ``--prefix`` (default ``/estimator/``, the node's private
outputs), the ``--topics`` named, and with ``--inputs`` the demonstration topics.
Stops on Ctrl-C / SIGTERM or after ``--duration``; the bag appears only when finished.
"""

from __future__ import annotations

import argparse
import sys

from .flags import Number, OutputPath, TopicName


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``record`` subcommand."""
    p = sub.add_parser("record", help="record the node's outputs (and optionally its inputs) from DDS to a bag", description=__doc__)
    p.add_argument(
        "--out",
        type=OutputPath("bag"),
        required=True,
        help="bag to write: NAME.mcap (one MCAP file) or NAME (a bag directory with metadata.yaml)",
    )
    p.add_argument("--topics", type=TopicName(), nargs="+", default=[], metavar="TOPIC", help="also record these topics")
    p.add_argument(
        "--prefix",
        type=TopicName(namespace=True),
        default="/estimator/",
        help="record every topic under this namespace (default: /estimator/; '' = none)",
    )
    p.add_argument("--inputs", action="store_true", help="also record human/pose, human/action, human/episode, map and goal")
    p.add_argument(
        "--duration",
        type=Number("duration", lo=0.0, open_lo=True),
        default=None,
        help="stop after this many seconds (default: until Ctrl-C)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run, accepts_ros_args=True)


def run(args: argparse.Namespace) -> int:
    """Record and print what was written."""
    from ..ros.record import RecordOptions, record

    options = RecordOptions(
        topics=args.topics, prefix=args.prefix, inputs=args.inputs, duration_s=args.duration, progress=None if args.quiet else sys.stderr
    )
    counts = record(args.out, options, ros_args=args.extra_args)
    print(
        f"recorded {sum(counts.values())} messages on {len(counts)} topics to {args.out}"
        + "".join(f"\n  {t}: {n}" for t, n in sorted(counts.items()))
    )
    return 0
