"""``irld-ros demo``: the README's main job on the bundled default, end to end over ROS 2.

Starts the estimator node on the designed map (the thesis's Fig. 2.1 setting), feeds it
the bundled simulated demonstrations over DDS, waits for the capability map it publishes,
prints it as a text grid, saves a PNG plot and stops the node.  The offline designed-map
experiment is ``irld-ros experiment --map designed``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..core.config import TABULAR_METHODS, EstimatorConfig
from ..core.scenarios import PersonModel
from .flags import Number, OutputPath, count


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser(
        "demo", help="the main job: the estimator node on the bundled designed-map demonstrations, end to end", description=__doc__
    )
    p.add_argument("--out", type=OutputPath("output directory"), default=Path("out/demo"), help="output directory (default: out/demo)")
    p.add_argument("--method", default=EstimatorConfig.method, choices=TABULAR_METHODS, help="estimator of the node (default: %(default)s)")
    p.add_argument("--demos", type=count("demos"), default=PersonModel.demos, help="number of simulated episodes (default: %(default)s)")
    p.add_argument("--seed", type=count("seed", lo=0), default=0, help="seed of the simulated person (default: 0)")
    p.add_argument(
        "--timeout",
        type=Number("timeout", lo=0.0, open_lo=True),
        default=120.0,
        help="seconds to wait for the final estimate (default: 120)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the node end to end and print the capability map it published."""
    from ..ros.demo import run_demo

    return run_demo(args.out, method=args.method, demos=args.demos, seed=args.seed, timeout=args.timeout)
