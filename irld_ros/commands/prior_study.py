"""``irld-ros prior-study``: choose the prior strength by cross-validation on simulated people."""

from __future__ import annotations

import argparse
from pathlib import Path

from .experiment import add_model_flags, model_settings, split_list


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``prior-study`` subcommand."""
    from ..experiments.prior import DEFAULT_STRENGTHS

    p = sub.add_parser(
        "prior-study",
        help="score prior strengths by held-out log-likelihood (and, for the report, error against truth)",
        description=__doc__,
    )
    add_model_flags(p)
    p.add_argument("--first-seed", type=int, default=100, help="first seed (default: 100, apart from the experiment's 0..9)")
    p.add_argument("--seeds", type=int, default=20, help="number of seeds (default: 20)")
    p.add_argument(
        "--strengths",
        default=",".join(f"{c:g}" for c in DEFAULT_STRENGTHS),
        help="comma-separated prior strengths in pseudo-counts (default: %(default)s)",
    )
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds over episodes (default: 5)")
    p.add_argument("--method", default="ed", choices=("mle", "ed", "serd"), help="tabular method to fit (default: ed)")
    p.add_argument("--out", type=Path, default=Path("out/prior_study"), help="output directory (default: out/prior_study)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_strengths(text: str) -> tuple[float, ...]:
    """``"0.1, 1"`` -> ``(0.1, 1.0)``; one ParameterError for a value that is not a number."""
    from ..core.errors import ParameterError

    values = []
    for item in split_list(text):
        try:
            values.append(float(item))
        except ValueError:
            raise ParameterError(f"prior strength {item!r} is not a number") from None
    return tuple(values)


def run(args: argparse.Namespace) -> int:
    """Run the study, print the table, write results.json and the figure."""
    from ..experiments.prior import PriorStudySettings, format_table, run_prior_study

    settings = PriorStudySettings(
        **model_settings(args),
        first_seed=args.first_seed,
        seeds=args.seeds,
        strengths=parse_strengths(args.strengths),
        folds=args.folds,
        method=args.method,
    )
    results = run_prior_study(settings, args.out, progress=not args.quiet, figures=not args.no_figures)
    print(format_table(results))
    print(f"wrote {args.out / 'results.json'}" + ("" if args.no_figures else f" and {args.out / 'prior_strength.png'}"))
    return 0
