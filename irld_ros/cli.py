"""``irld-ros``: the command-line interface (one subcommand per module in ``commands``)."""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .commands.flags import OneLineParser, sentence
from .core.errors import IRLDError

COMMANDS = (
    "demo",
    "experiment",
    "prior_study",
    "calibrate",
    "population_study",
    "simulate",
    "estimate",
    "population",
    "estimator",
    "replay",
    "record",
    "fault_lines",
)
"""Subcommand modules under ``irld_ros.commands``, in --help order."""


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered."""
    parser = OneLineParser(
        prog="irld-ros",
        description="Inverse Reinforcement Learning for Dynamics: estimate what a person can do from how they pursue a known goal.",
    )
    parser.add_argument("--version", action="version", version=f"irld-ros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(f"irld_ros.commands.{name}").register(sub)
    return parser


def subcommand_parser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    """The parser of subcommand ``name`` (argparse offers no public lookup)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code.  User errors end in one sentence on stderr and code 2.

    A bad flag is reported by the parser before any work starts; an :class:`IRLDError`
    or an ``OSError`` (a file that cannot be read or written) raised while the command
    runs is printed as ``irld-ros COMMAND: error: SENTENCE.``
    """
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra and not getattr(args, "accepts_ros_args", False):
            subcommand_parser(parser, args.command).error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # --help, --version, or a bad flag already reported in one line
        return exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    args.extra_args = extra
    try:
        return int(args.func(args) or 0)
    except IRLDError as exc:
        print(f"irld-ros {args.command}: error: {sentence(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        what = f"cannot use {str(exc.filename)!r}: {exc.strerror}" if exc.filename else str(exc)
        print(f"irld-ros {args.command}: error: {sentence(what)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"irld-ros {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
