"""``irld-ros demo``: the README's main job on the bundled default.

Runs the designed-map experiment (the thesis's Fig. 2.1 setting) and prints the table.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser("demo", help="the main job on the bundled default (designed-map experiment)", description=__doc__)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default: out/demo)")
    p.add_argument("--seeds", type=int, default=3, help="seeds of the designed-map experiment (default: 3)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the designed-map experiment and print its table."""
    from ..experiments.tabular import ExperimentSettings, format_table, run_experiment

    results = run_experiment(ExperimentSettings(map="designed", seeds=args.seeds), args.out)
    print(format_table(results))
    print(f"results and figures in {args.out}/")
    return 0
