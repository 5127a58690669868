"""``irld-ros experiment``: the thesis's Chapter 2 experiments on any map."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..core.config import METHODS, TABULAR_METHODS, field_info
from ..core.dynamics import parse_slip
from ..core.maps.building import parse_map_goal
from ..core.maps.thesis import LAND_SLIP
from ..core.scenarios import BUILTIN_MAPS, PersonModel
from ..core.tasks import GOAL_REWARD, parse_goals
from .flags import MapSpec, NameList, OutputPath, Parsed, config_number, count


def add_model_flags(p: argparse.ArgumentParser, *, demos_default: int = PersonModel.demos) -> None:
    """Flags shared by experiment and simulate: map, true dynamics, the person's model."""
    p.add_argument(
        "--map",
        type=MapSpec(),
        default=PersonModel.map,
        help=f"built-in map ({', '.join(BUILTIN_MAPS)}) or a map YAML file (default: %(default)s)",
    )
    p.add_argument(
        "--slip",
        type=Parsed(parse_slip, name="slip", bad=("x", "1.5", "land=2", "=0.2", "land")),
        default=None,
        help="slip of the true dynamics: a number sets every slip-type tile (pits stay stuck), tile=slip pairs "
        f"(land=0.1,mud=0.5) set exactly those tile types (default: the map's dynamics section, else {LAND_SLIP:g} for land)",
    )
    p.add_argument("--beta", type=config_number("beta"), default=field_info("beta")["default"], help=field_info("beta")["help"])
    p.add_argument("--gamma", type=config_number("gamma"), default=field_info("gamma")["default"], help=field_info("gamma")["help"])
    p.add_argument(
        "--backup", default=field_info("backup")["default"], choices=field_info("backup")["choices"], help=field_info("backup")["help"]
    )
    p.add_argument(
        "--demos",
        type=count("demos"),
        default=demos_default,
        help=f"number of demonstrations (episodes) per seed (default: {demos_default})",
    )
    p.add_argument("--length", type=count("length"), default=PersonModel.length, help="steps per demonstration (default: %(default)s)")
    add_goal_flag(p)


def add_goal_flag(p: argparse.ArgumentParser) -> None:
    """``--goal X,Y[:reward]``: the goal of a nav2 or building map in map-frame metres."""
    p.add_argument(
        "--goal",
        type=Parsed(lambda text: parse_map_goal(text, reward=GOAL_REWARD), name="goal", bad=("3", "1,x", "1,2,3", "1,2:0", "nan,1")),
        default=None,
        help=f"goal 'x,y[:reward]' in map-frame metres (reward default {GOAL_REWARD:g}) of a nav2 or building map, replacing"
        " its goals; a bare nav2 map_server YAML as --map needs it (default: the map's own goals)",
    )


MODEL_FLAGS = ("map", "slip", "beta", "gamma", "backup", "demos", "length", "goal")
"""Destinations of :func:`add_model_flags`, shared by the settings of every harness."""


def add_goals_per_episode_flag(p: argparse.ArgumentParser) -> None:
    """``--goals-per-episode 'row,col[:reward];...'``: each episode draws its goal from them (experiment and simulate)."""
    p.add_argument(
        "--goals-per-episode",
        type=Parsed(parse_goals, name="goals", bad=("3", "3,x", "1,2,3", "-1,0", "3,3:inf")),
        default=(),
        help="goals 'row,col[:reward]' separated by ';' (reward default 10, added to the map's rewards): "
        "each episode draws its goal from them and the fit pools the episodes (default: every episode has the map's reward)",
    )


def model_settings(args: argparse.Namespace) -> dict[str, object]:
    """The values of :func:`add_model_flags` as keyword arguments for a settings class."""
    return {name: getattr(args, name) for name in MODEL_FLAGS}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``experiment`` subcommand."""
    from ..experiments.tabular import ExperimentSettings

    p = sub.add_parser(
        "experiment", help="reproduce the thesis's Chapter 2 experiments: simulate, estimate, score, plot", description=__doc__
    )
    add_model_flags(p)
    p.add_argument("--seeds", type=count("seeds"), default=ExperimentSettings.seeds, help="number of seeds (default: %(default)s)")
    p.add_argument(
        "--methods",
        type=NameList(METHODS, "method"),
        default=",".join(TABULAR_METHODS),
        help=f"comma-separated methods: {', '.join(METHODS)} (default: %(default)s)",
    )
    p.add_argument(
        "--prior-strength",
        type=config_number("prior_strength"),
        default=field_info("prior_strength")["default"],
        help=field_info("prior_strength")["help"],
    )
    add_goals_per_episode_flag(p)
    p.add_argument(
        "--pose-only",
        action="store_true",
        help="the fits see the cells only, every action unobserved (a tracker without intended actions); method ed only",
    )
    p.add_argument(
        "--out",
        type=OutputPath("output directory"),
        default=Path("out/experiment"),
        help="output directory for results.json and figures (default: out/experiment)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the experiment, print the table, write results.json and figures."""
    from ..experiments.tabular import ExperimentSettings, format_table, run_experiment

    settings = ExperimentSettings(
        **model_settings(args),
        seeds=args.seeds,
        methods=args.methods,
        prior_strength=args.prior_strength,
        goals_per_episode=args.goals_per_episode,
        pose_only=args.pose_only,
    ).validate()
    results = run_experiment(settings, args.out, progress=not args.quiet, figures=not args.no_figures)
    print(format_table(results))
    print(
        f"wrote {args.out / 'results.json'}"
        + ("" if args.no_figures else f" and figures dynamics.png, values.png, errors.png in {args.out}")
    )
    return 0
