"""``irld-ros estimate``: estimate the dynamics from bags, offline (no DDS).

Uses the same ``Estimator.fit`` as the node.  The person's model (beta, gamma, backup)
defaults to the one recorded in the bag; with ground truth in the bag the result
includes the metrics of ``irld-ros experiment``.  One bag is estimated in this process;
several (or any with ``--scheduler``) on Dask, one result each
(:mod:`irld_ros.experiments.fleet`).
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path
from typing import Any

from ..core.config import METHODS, field_info, settings_info
from ..core.errors import ParameterError
from ..core.pairing import PAIRING_NAMES, PairingSettings
from .experiment import add_goal_flag
from .flags import InputPath, MapSpec, Number, OutputPath, add_fleet_flags, config_number


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``estimate`` subcommand."""
    p = sub.add_parser("estimate", help="estimate the dynamics from bags offline and write result.json", description=__doc__)
    p.add_argument(
        "bags",
        nargs="+",
        metavar="BAG",
        type=InputPath("bag"),
        help="bag directory (metadata.yaml + .mcap) or .mcap file; several are estimated on Dask (--scheduler, --workers), one result each",
    )
    p.add_argument("--method", default="ed", choices=METHODS, help=field_info("method")["help"] + " (default: ed)")
    p.add_argument(
        "--out",
        type=OutputPath("result", parents=False),
        default=None,
        help="write the result JSON here; with several bags a directory, NAME.json per bag, NAME the bag directory's"
        " name or the .mcap file's stem (default: print a summary only)",
    )
    p.add_argument(
        "--figures",
        type=OutputPath("figure directory"),
        default=None,
        help="write dynamics.png and values.png here, with several bags in FIGURES/NAME/ (needs the bags' ground truth)",
    )
    p.add_argument("--map", type=MapSpec(), default=None, help="map (built-in name or YAML file) for bags without the irld_ros record")
    add_goal_flag(p)
    for name in ("beta", "gamma", "prior_strength"):
        p.add_argument(
            "--" + name.replace("_", "-"),
            type=config_number(name),
            default=None,
            help=field_info(name)["help"] + " (default: the bag's, else " + str(field_info(name)["default"]) + ")",
        )
    p.add_argument(
        "--backup", default=None, choices=field_info("backup")["choices"], help=field_info("backup")["help"] + " (default: the bag's)"
    )
    p.add_argument(
        "--uncertainty",
        default=None,
        choices=field_info("uncertainty")["choices"],
        help=field_info("uncertainty")["help"] + " (default: laplace)",
    )
    for name in PAIRING_NAMES:
        info = settings_info(PairingSettings, name, "pairing setting")
        if isinstance(info["default"], bool):
            p.add_argument("--" + name.replace("_", "-"), action="store_true", default=None, help=info["help"] + " (default: off)")
            continue
        p.add_argument(
            "--" + name.replace("_", "-"),
            type=Number(name, integer=isinstance(info["default"], int), lo=info["lo"], hi=info["hi"]),
            default=None,
            help=info["help"] + (f" [{info['unit']}]" if info["unit"] else "") + f" (default: {info['default']}, the node's)",
        )
    p.add_argument(
        "--pose-noise-std",
        type=Number("pose noise std", lo=0.0),
        default=0.0,
        help="standard deviation of the poses' Gaussian noise [m]: > 0 fits with the cells hidden (forward-backward and EM,"
        " docs/model.md) instead of the nearest cell (default: 0, exact poses)",
    )
    p.add_argument(
        "--population-prior",
        type=InputPath("population model"),
        default=None,
        help=field_info("population_prior")["help"] + " (default: none)",
    )
    add_fleet_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Estimate each bag, print a summary per bag, write the JSON and figures.

    Exit code 1 when some of several bags failed (each named on stderr; the others'
    results are written).
    """
    from ..core.scenarios import resolve_map

    if args.goal is not None and args.map is None:
        raise ParameterError("--goal places the goal on the --map given; give --map too")
    options = {
        "method": args.method,
        "tile_map": resolve_map(args.map, goal=args.goal) if args.map is not None else None,
        "beta": args.beta,
        "gamma": args.gamma,
        "backup": args.backup,
        "prior_strength": args.prior_strength,
        "uncertainty": args.uncertainty,
        "pairing": PairingSettings(**{name: getattr(args, name) for name in PAIRING_NAMES if getattr(args, name) is not None}),
        "pose_noise_std": args.pose_noise_std,
        "population_prior": str(args.population_prior.absolute()) if args.population_prior is not None else None,
    }
    if len(args.bags) == 1 and args.scheduler is None:
        if args.out is not None and args.out.is_dir():
            raise ParameterError(f"cannot write result {str(args.out)!r}: it is a directory (a directory is the --out of several bags)")
        report_bag(estimate_one(args.bags[0], options=options, figures=args.figures), args.out)
        return 0
    return run_fleet(args, options)


def run_fleet(args: argparse.Namespace, options: dict[str, Any]) -> int:
    """Several bags on Dask: ``--out DIR/NAME.json`` and ``--figures DIR/NAME/`` per bag."""
    from ..experiments.fleet import fleet_map

    names = result_names(args.bags)
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise ParameterError(f"--out of several bags is a directory, one NAME.json per bag; {str(args.out)!r} is a file")
    # absolute paths: a worker's working directory is its own
    tasks = [
        (bag.absolute(), (args.figures / name).absolute() if args.figures is not None else None) for bag, name in zip(args.bags, names)
    ]
    fleet = fleet_map(
        functools.partial(estimate_task, options=options),
        tasks,
        scheduler=args.scheduler,
        workers=args.workers,
        desc="estimate",
        label=lambda task: str(task[0]),
    )
    if args.out is not None:
        args.out.mkdir(exist_ok=True)
    for bag, name, result in zip(args.bags, names, fleet.results):
        if result is not None:
            result["bag"] = str(bag)
            report_bag(result, args.out / f"{name}.json" if args.out is not None else None)
    failed = f"; failed: {', '.join(str(f.task[0]) for f in fleet.failures)}" if fleet.failures else ""
    print(
        f"{len(args.bags) - len(fleet.failures)} of {len(args.bags)} bags estimated on {fleet.where} ({fleet.workers} workers)"
        f" in {fleet.wall_s:.1f} s{failed}"
    )
    return 1 if fleet.failures else 0


def result_names(bags: list[Path]) -> list[str]:
    """NAME of each bag's result: the bag directory's name or the .mcap file's stem; ParameterError on a clash."""
    names = [bag.stem if bag.suffix == ".mcap" else bag.resolve().name for bag in bags]
    seen: dict[str, Path] = {}
    for bag, name in zip(bags, names):
        if name in seen:
            raise ParameterError(f"bags {str(seen[name])!r} and {str(bag)!r} would both write {name}.json: give bags of distinct names")
        seen[name] = bag
    return names


def estimate_task(task: tuple[Path, Path | None], *, options: dict[str, Any]) -> dict[str, Any]:
    """:func:`estimate_one` of ``(bag, figures)``: the function the fleet maps over the bags."""
    bag, figures = task
    return estimate_one(bag, options=options, figures=figures)


def estimate_one(bag: Path, *, options: dict[str, Any], figures: Path | None = None) -> dict[str, Any]:
    """One bag's result JSON (:func:`~irld_ros.bags.estimate.run_bag`), with its figures written to ``figures``."""
    from ..bags.estimate import run_bag

    options = dict(options)
    bag_run = run_bag(bag, options.pop("method"), tile_map=options.pop("tile_map"), need_truth=figures is not None, **options)
    result = bag_run.result
    if figures is not None and bag_run.truth is not None:
        result["figures"] = write_figures(bag_run.truth, figures)
    return result


def report_bag(result: dict[str, Any], out: Path | None) -> None:
    """Print a bag's warnings and summary; write its JSON to ``out``."""
    from ..core.json_file import write_json

    for warning in result["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    est = result["estimate"]
    data = result["data"]
    print(
        f"{result['bag']}: {data['transitions']} transitions in {data['episodes']} episodes"
        + (f" ({data['noisy_steps']} noisy steps fitted by EM)" if data.get("noisy_steps") else "")
        + f"; method {result['method']}: fit {result['timing']['fit_s']:.2f} s, {est['iterations']} iterations, converged {est['converged']}"
    )
    print("log-likelihood: " + ", ".join(f"{k} {v:.2f}" for k, v in est["log_likelihood"].items()))
    print("identifiable: " + ", ".join(f"{k}: {'yes' if v else 'no'}" for k, v in est["identifiable"].items()))
    m = result["metrics"]
    if m is not None:
        de = m["dynamics_error"]
        fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
        print(
            f"vs ground truth: dynamics TV observed {fmt(de['observed'])}, unobserved {fmt(de['unobserved'])}; Q error {m['q_error']:.3f}; policy KL {m['policy_kl']:.4f}"
        )
    if out is not None:
        write_json(out, result)
        print(f"wrote {out}")
    for figure in result.get("figures", ())[:1]:
        print(f"figures in {Path(figure).parent}/")


def write_figures(truth: dict[str, Any], out: Path) -> list[str]:
    """dynamics.png and values.png of the estimate beside the truth."""
    from ..experiments.plots import plot_dynamics, plot_values

    out.mkdir(parents=True, exist_ok=True)
    plot_dynamics(truth, out / "dynamics.png")
    plot_values(truth, out / "values.png")
    return [str(out / "dynamics.png"), str(out / "values.png")]
