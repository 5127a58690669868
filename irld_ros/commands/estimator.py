"""``irld-ros estimator``: run the online capability-estimation node.

Everything after ``--ros-args`` is passed to ROS (remaps, ``-p name:=value``,
``--params-file``, ``__node:=``, ``__ns:=``); ``--lifecycle`` runs the managed variant.
"""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``estimator`` subcommand."""
    p = sub.add_parser(
        "estimator",
        help="run the estimator node (ROS 2): poses + actions in, transition parameters and a capability map out",
        description=__doc__,
        epilog="example: irld-ros estimator --ros-args -p map_file:=designed -p method:=ed -r __node:=estimator",
    )
    p.add_argument(
        "--lifecycle", action="store_true", help="run the lifecycle (managed) node: configure / activate it with a lifecycle manager"
    )
    p.set_defaults(func=run, accepts_ros_args=True)


def run(args: argparse.Namespace) -> int:
    """Spin the node until SIGINT / SIGTERM."""
    from ..ros.estimator_node import main

    extra = list(args.extra_args)
    if extra and extra[0] != "--ros-args":
        print(f"irld-ros estimator: error: unrecognized arguments: {' '.join(extra)} (ROS arguments follow --ros-args)", file=sys.stderr)
        return 2
    return main((["--lifecycle"] if args.lifecycle else []) + extra)
