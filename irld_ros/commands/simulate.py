"""``irld-ros simulate``: a Boltzmann-rational simulated person written to a bag.

The bag holds ``human/pose``, ``human/action``, ``human/episode``, ``map`` (latched
OccupancyGrid), ``goal`` (latched; with ``--goals-per-episode`` one before each episode,
its goal) and the ground truth in the ``irld_ros`` metadata
record, so that ``irld-ros estimate BAG`` can score an estimate with nothing but the bag.
"""

from __future__ import annotations

import argparse

from .experiment import add_goals_per_episode_flag, add_model_flags, model_settings
from .flags import Number, OutputPath, count


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand."""
    from ..bags.simulate import SimulationSettings

    p = sub.add_parser("simulate", help="simulate a person pursuing the goal and write the observations to a bag", description=__doc__)
    add_model_flags(p)
    p.add_argument(
        "--seed",
        type=count("seed", lo=0),
        default=SimulationSettings.seed,
        help="seed of the map (random) and the demonstrations, as in `irld-ros experiment` (default: %(default)s)",
    )
    p.add_argument(
        "--out",
        type=OutputPath("bag"),
        required=True,
        help="bag to write: NAME.mcap (one MCAP file) or NAME (a bag directory with metadata.yaml, as `ros2 bag record -o NAME`)",
    )
    p.add_argument(
        "--sample-rate",
        type=Number("sample rate", lo=0.0, open_lo=True),
        default=SimulationSettings.sample_rate,
        help="the person's steps per second, one pose and action each (Hz; default: %(default)s)",
    )
    p.add_argument(
        "--pose-rate",
        type=Number("pose rate", lo=0.0),
        default=SimulationSettings.pose_rate,
        help="poses and actions per second of a tracker faster than the steps, a multiple of the sample rate"
        " (Hz; default: %(default)s = the sample rate); read it with --step-period 1/sample rate",
    )
    p.add_argument("--no-final-action", action="store_true", help="send no action after an episode's last pose")
    p.add_argument(
        "--pose-noise",
        type=Number("pose noise", lo=0.0),
        default=SimulationSettings.pose_noise,
        help="standard deviation of Gaussian noise on each pose coordinate (m; default: %(default)s)",
    )
    p.add_argument(
        "--drop-rate",
        type=Number("drop rate", lo=0.0, hi=1.0, open_hi=True),
        default=SimulationSettings.drop_rate,
        help="probability that a pose or action message is lost (default: %(default)s)",
    )
    p.add_argument(
        "--episode-gap",
        type=Number("episode gap", lo=0.0, open_lo=True),
        default=SimulationSettings.episode_gap_s,
        help="silence between episodes (s; default: %(default)s)",
    )
    p.add_argument(
        "--period-jitter",
        type=Number("period jitter", lo=0.0, hi=0.5),
        default=SimulationSettings.period_jitter,
        help="irregular rate: each sample period drawn from [1 - j, 1 + j] / sample rate (default: %(default)s)",
    )
    p.add_argument(
        "--action-jitter",
        type=Number("action jitter", lo=0.0),
        default=SimulationSettings.action_jitter_s,
        help="each action stamped up to this before or after its pose (s; default: %(default)s)",
    )
    p.add_argument(
        "--resolution",
        type=Number("resolution", lo=0.0, open_lo=True),
        default=SimulationSettings.resolution,
        help="cell edge length (m; default: the map's own: a building map's cell_size and origin, else 1 m cells"
        " with the grid's bottom-left corner at the map-frame origin); a value other than a building map's cell_size is refused",
    )
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="MCAP chunk compression (default: zstd)")
    add_goals_per_episode_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Simulate and write the bag; print a one-line summary."""
    from ..bags.simulate import SimulationSettings, simulate_to_bag

    settings = SimulationSettings(
        **model_settings(args),
        seed=args.seed,
        sample_rate=args.sample_rate,
        pose_rate=args.pose_rate,
        final_action=not args.no_final_action,
        pose_noise=args.pose_noise,
        drop_rate=args.drop_rate,
        episode_gap_s=args.episode_gap,
        period_jitter=args.period_jitter,
        action_jitter_s=args.action_jitter,
        resolution=args.resolution,
        goals_per_episode=args.goals_per_episode,
    ).validate()
    report = simulate_to_bag(settings, args.out, compression=args.compression)
    size = sum(f.stat().st_size for f in ([report.path] if report.path.is_file() else report.path.iterdir()))
    print(
        f"wrote {report.path}: map {report.tile_map.name} {report.tile_map.shape[0]}x{report.tile_map.shape[1]}, "
        f"{args.demos} episodes ({report.simulation.rejected_episodes} redrawn), {report.messages} messages "
        f"({report.dropped} dropped), {report.duration_s:.1f} s of bag time, {size / 1024:.1f} KiB"
    )
    return 0
