"""``irld-ros fault-lines``: the thesis's Chapter 4 neural algorithms and their fault lines.

Fits mle, ed, the thesis algorithms (A.0, A.1, A.2, B.0, B.1, B.LQ) and the bilevel
neural method on one map, measures the fault-line effects (Fig. 4.1-4.4, 4.8, 4.9) and
writes results.json (the tabular keys plus training curves) and PNG figures.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..core.estimators.neural.names import CHAPTER4_PRIOR_STRENGTH
from ..core.estimators.neural.names import FAULT_LINE_ALGORITHMS as ALGORITHMS
from .experiment import add_model_flags, model_settings
from .flags import NameList, Number, NumberList, OutputPath, config_number, count


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fault-lines`` subcommand."""
    p = sub.add_parser(
        "fault-lines", help="thesis Chapter 4: neural IRLD algorithms, their fault lines, the bilevel method", description=__doc__
    )
    add_model_flags(p)
    p.add_argument(
        "--algorithms",
        type=NameList(ALGORITHMS, "algorithm"),
        default=",".join(ALGORITHMS),
        help=f"comma-separated, of {', '.join(ALGORITHMS)} (default: all)",
    )
    p.add_argument("--seeds", type=count("seeds"), default=10, help="seeds of mle, ed and bilevel (default: 10)")
    p.add_argument(
        "--thesis-seeds", type=count("thesis seeds"), default=3, help="seeds of the slow thesis algorithms A.0 ... B.LQ (default: 3)"
    )
    p.add_argument(
        "--rhos",
        type=NumberList(Number("rho", lo=0.0, open_lo=True), "rho"),
        default="0.01,0.1,1,10,100",
        help="rho values of the A.0 sweep (Fig. 4.1/4.2) (default: 0.01,0.1,1,10,100)",
    )
    p.add_argument("--no-fault-figures", action="store_true", help="skip the figure experiments (rho sweep, BR_theta alone)")
    p.add_argument(
        "--scale",
        type=Number("scale", lo=0.0, open_lo=True),
        default=1.0,
        help="multiply the thesis algorithms' step counts (default: 1; 0.05 for a smoke test)",
    )
    p.add_argument(
        "--prior-strength",
        type=config_number("prior_strength"),
        default=CHAPTER4_PRIOR_STRENGTH,
        help="Dirichlet pseudo-counts per (tile type, action); the setting of the stored Chapter 4 results (default: %(default)s)",
    )
    p.add_argument("--multi-start", action="store_true", help="give tabular ED its second start (off in the stored Chapter 4 results)")
    p.add_argument(
        "--out", type=OutputPath("output directory"), default=Path("out/fault_lines"), help="output directory (default: out/fault_lines)"
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the experiment, print the table and the fault-line measures."""
    from ..experiments.neural import FaultLineSettings, format_table, run_fault_lines

    settings = FaultLineSettings(
        **model_settings(args),
        algorithms=args.algorithms,
        seeds=args.seeds,
        thesis_seeds=args.thesis_seeds,
        fault_lines=not args.no_fault_figures,
        rhos=args.rhos,
        scale=args.scale,
        prior_strength=args.prior_strength,
        multi_start=args.multi_start,
    ).validate()
    results = run_fault_lines(settings, args.out, progress=not args.quiet, figures=not args.no_figures)
    print(format_table(results))
    print(json.dumps(results["fault_lines"], indent=1, default=str)[:4000])
    print(f"wrote {args.out / 'results.json'}")
    return 0
