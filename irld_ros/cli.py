"""``irld-ros``: the command-line interface (one subcommand per module in ``commands``)."""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .core.errors import IRLDError

COMMANDS = ("demo", "experiment", "prior_study", "simulate", "estimate", "estimator", "replay", "record", "fault_lines")
"""Subcommand modules under ``irld_ros.commands``, in --help order."""


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="irld-ros",
        description="Inverse Reinforcement Learning for Dynamics: estimate what a person can do from how they pursue a known goal.",
    )
    parser.add_argument("--version", action="version", version=f"irld-ros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(f"irld_ros.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; user errors end in one sentence on stderr and exit code 2."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "accepts_ros_args", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.extra_args = extra
    try:
        return int(args.func(args) or 0)
    except IRLDError as exc:
        print(f"irld-ros {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"irld-ros {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
