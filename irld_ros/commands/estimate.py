"""``irld-ros estimate``: estimate the dynamics from a bag, offline (no DDS).

Uses the same ``Estimator.fit`` as the node.  The person's model (beta, gamma, backup)
defaults to the one recorded in the bag; with ground truth in the bag the result
includes the metrics of ``irld-ros experiment``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..core.config import METHODS, field_info, settings_info
from ..core.errors import ParameterError
from ..core.pairing import PAIRING_NAMES, PairingSettings
from .experiment import add_goal_flag
from .flags import InputPath, MapSpec, Number, OutputPath, config_number


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``estimate`` subcommand."""
    p = sub.add_parser("estimate", help="estimate the dynamics from a bag offline and write result.json", description=__doc__)
    p.add_argument("bag", type=InputPath("bag"), help="bag directory (metadata.yaml + .mcap) or .mcap file")
    p.add_argument("--method", default="ed", choices=METHODS, help=field_info("method")["help"] + " (default: ed)")
    p.add_argument(
        "--out",
        type=OutputPath("result", parents=False, is_file=True),
        default=None,
        help="write the result JSON here (default: print a summary only)",
    )
    p.add_argument(
        "--figures",
        type=OutputPath("figure directory"),
        default=None,
        help="write dynamics.png and values.png here (needs the bag's ground truth)",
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Estimate, print a summary, write the JSON and figures."""
    from ..bags.estimate import run_bag
    from ..core.json_file import write_json
    from ..core.scenarios import resolve_map

    if args.goal is not None and args.map is None:
        raise ParameterError("--goal places the goal on the --map given; give --map too")
    tile_map = resolve_map(args.map, goal=args.goal) if args.map is not None else None
    bag_run = run_bag(
        args.bag,
        args.method,
        tile_map=tile_map,
        need_truth=args.figures is not None,
        beta=args.beta,
        gamma=args.gamma,
        backup=args.backup,
        prior_strength=args.prior_strength,
        uncertainty=args.uncertainty,
        pairing=PairingSettings(**{name: getattr(args, name) for name in PAIRING_NAMES if getattr(args, name) is not None}),
        pose_noise_std=args.pose_noise_std,
    )
    result = bag_run.result
    for warning in result["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    if args.figures is not None and bag_run.truth is not None:
        result["figures"] = write_figures(bag_run.truth, args.figures)
    est = result["estimate"]
    data = result["data"]
    print(
        f"{args.bag}: {data['transitions']} transitions in {data['episodes']} episodes"
        + (f" ({data['noisy_steps']} noisy steps fitted by EM)" if data.get("noisy_steps") else "")
        + f"; method {args.method}: fit {result['timing']['fit_s']:.2f} s, {est['iterations']} iterations, converged {est['converged']}"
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
    if args.out is not None:
        write_json(args.out, result)
        print(f"wrote {args.out}")
    if args.figures is not None:
        print(f"figures in {args.figures}/")
    return 0


def write_figures(truth: dict[str, Any], out: Path) -> list[str]:
    """dynamics.png and values.png of the estimate beside the truth."""
    from ..experiments.plots import plot_dynamics, plot_values

    out.mkdir(parents=True, exist_ok=True)
    plot_dynamics(truth, out / "dynamics.png")
    plot_values(truth, out / "values.png")
    return [str(out / "dynamics.png"), str(out / "values.png")]
