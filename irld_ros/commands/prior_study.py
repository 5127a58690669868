"""``irld-ros prior-study``: choose the prior strength by cross-validation on simulated people."""

from __future__ import annotations

import argparse
from pathlib import Path

from .experiment import add_model_flags, model_settings
from .flags import NumberList, OutputPath, config_number, count


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``prior-study`` subcommand."""
    from ..core.config import TABULAR_METHODS
    from ..experiments.prior import DEFAULT_STRENGTHS, PriorStudySettings

    p = sub.add_parser(
        "prior-study",
        help="score prior strengths by held-out log-likelihood (and, for the report, error against truth)",
        description=__doc__,
    )
    add_model_flags(p)
    p.add_argument(
        "--first-seed",
        type=count("first seed", lo=0),
        default=PriorStudySettings.first_seed,
        help="first seed (default: %(default)s, apart from the experiment's seeds)",
    )
    p.add_argument("--seeds", type=count("seeds"), default=PriorStudySettings.seeds, help="number of seeds (default: %(default)s)")
    p.add_argument(
        "--strengths",
        type=NumberList(config_number("prior_strength"), "prior strength"),
        default=",".join(f"{c:g}" for c in DEFAULT_STRENGTHS),
        help="comma-separated prior strengths in pseudo-counts (default: %(default)s)",
    )
    p.add_argument(
        "--folds",
        type=count("folds", lo=2),
        default=PriorStudySettings.folds,
        help="cross-validation folds over episodes (default: %(default)s)",
    )
    p.add_argument(
        "--method", default=PriorStudySettings.method, choices=TABULAR_METHODS, help="tabular method to fit (default: %(default)s)"
    )
    p.add_argument(
        "--out", type=OutputPath("output directory"), default=Path("out/prior_study"), help="output directory (default: out/prior_study)"
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the study, print the table, write results.json and the figure."""
    from ..experiments.prior import PriorStudySettings, format_table, run_prior_study

    settings = PriorStudySettings(
        **model_settings(args),
        first_seed=args.first_seed,
        seeds=args.seeds,
        strengths=args.strengths,
        folds=args.folds,
        method=args.method,
    ).validate()
    results = run_prior_study(settings, args.out, progress=not args.quiet, figures=not args.no_figures)
    print(format_table(results))
    print(f"wrote {args.out / 'results.json'}" + ("" if args.no_figures else f" and {args.out / 'prior_strength.png'}"))
    return 0
