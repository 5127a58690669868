"""``irld-ros calibrate``: are the identifiable flags and the intervals trustworthy?  A study on generated people."""

from __future__ import annotations

import argparse
from pathlib import Path

from .flags import NameList, OutputPath, add_fleet_flags, count


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``calibrate`` subcommand."""
    from ..experiments.calibration import VARIANTS, CalibrationSettings
    from ..experiments.tracker_inputs import INPUTS, TrackerInput

    p = sub.add_parser(
        "calibrate",
        help="false-identifiable rate, interval coverage and errors per (tile type, action) on a generated family of people",
        description=__doc__,
    )
    p.add_argument(
        "--validation-seeds",
        type=count("validation seeds", lo=0),
        default=CalibrationSettings.validation_seeds,
        help="generated scenarios to choose on (fixed seeds; default: %(default)s)",
    )
    p.add_argument(
        "--test-seeds",
        type=count("test seeds", lo=0),
        default=CalibrationSettings.test_seeds,
        help="separate scenarios to report on (default: %(default)s)",
    )
    p.add_argument(
        "--variants",
        type=NameList(VARIANTS, "variant"),
        default=",".join(VARIANTS),
        help=f"comma-separated estimator variants: {', '.join(VARIANTS)} (default: %(default)s)",
    )
    p.add_argument(
        "--inputs",
        type=NameList(INPUTS, "tracker input", pattern=TrackerInput.parse),
        default=",".join(INPUTS),
        help=f"comma-separated tracker input classes: {', '.join(INPUTS)}, or another noise, rate or number of goals in the"
        " same pattern; the variants run on exact input, the defaults on the others (default: %(default)s)",
    )
    p.add_argument(
        "--demos", type=count("demos"), default=CalibrationSettings.demos, help="demonstrations per scenario (default: %(default)s)"
    )
    p.add_argument(
        "--length", type=count("length"), default=CalibrationSettings.length, help="steps per demonstration (default: %(default)s)"
    )
    p.add_argument("--quick", action="store_true", help="small maps, 2 + 2 seeds, 10 demonstrations (a smoke test)")
    p.add_argument(
        "--out", type=OutputPath("output directory"), default=Path("out/calibration"), help="output directory (default: out/calibration)"
    )
    p.add_argument("--no-figures", action="store_true", help="skip the reliability diagram")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_fleet_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the study, print the table, write results.json and reliability.png."""
    from ..experiments.calibration import CalibrationSettings, format_table, run_calibration

    if args.quick:
        settings = CalibrationSettings(
            validation_seeds=2,
            test_seeds=2,
            variants=tuple(args.variants),
            demos=10,
            length=args.length,
            quick=True,
            inputs=tuple(args.inputs),
        )
    else:
        settings = CalibrationSettings(
            validation_seeds=args.validation_seeds,
            test_seeds=args.test_seeds,
            variants=tuple(args.variants),
            demos=args.demos,
            length=args.length,
            inputs=tuple(args.inputs),
        )
    results = run_calibration(
        settings.validate(), args.out, progress=not args.quiet, figures=not args.no_figures, scheduler=args.scheduler, workers=args.workers
    )
    print(format_table(results))
    print(f"wrote {args.out / 'results.json'}" + ("" if args.no_figures else f" and {args.out / 'reliability.png'}"))
    return 0
