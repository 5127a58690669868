"""``irld-ros population-study``: the calibration harness's population mode (docs/site.md).

Per site (the designed map and harness maps of the calibration test seeds): a population
fitted from generated typical people, then other typical and atypical people fitted at 1 to
50 episodes with the flat prior and with the population prior
(:mod:`irld_ros.experiments.population`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .flags import OutputPath, add_fleet_flags, count


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``population-study`` subcommand."""
    from ..experiments.population import SiteSettings

    p = sub.add_parser(
        "population-study",
        help="does a site's population prior identify typical people sooner without misleading atypical ones?",
        description=__doc__,
    )
    for name, what in (
        ("fit_people", "typical people the population is fitted from, per site"),
        ("fit_episodes", "episodes of each of them"),
        ("typical", "typical test people per site"),
        ("atypical", "atypical test people per site"),
        ("max_episodes", "test people are fitted at 1 .. this many episodes"),
        ("harness_maps", "harness maps besides the designed map"),
    ):
        p.add_argument(
            "--" + name.replace("_", "-"),
            type=count(name.replace("_", " "), lo=0 if name == "harness_maps" else 1),
            default=getattr(SiteSettings, name),
            help=f"{what} (default: %(default)s)",
        )
    p.add_argument("--quick", action="store_true", help="the designed map, 6 + 1 + 1 people, 2 and 6 episodes (a smoke test)")
    p.add_argument(
        "--out", type=OutputPath("output directory"), default=Path("out/population"), help="output directory (default: out/population)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_fleet_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the study, print the table, write results.json."""
    from ..experiments.population import SiteSettings, format_table, run_population_study

    if args.quick:
        settings = SiteSettings(fit_people=6, fit_episodes=20, typical=1, atypical=1, max_episodes=6, episode_counts=(2, 6), harness_maps=0)
    else:
        settings = SiteSettings(
            fit_people=args.fit_people,
            fit_episodes=args.fit_episodes,
            typical=args.typical,
            atypical=args.atypical,
            max_episodes=args.max_episodes,
            episode_counts=tuple(range(1, args.max_episodes + 1)),
            harness_maps=args.harness_maps,
        )
    results = run_population_study(settings, args.out, scheduler=args.scheduler, workers=args.workers, progress=not args.quiet)
    print(format_table(results))
    print(f"wrote {args.out / 'results.json'}")
    return 0
