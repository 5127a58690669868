"""Side by side in one process: the Laplace step by finite differences of the exact
gradient (``EDObjective.neg_hessian``), by the second-order adjoint
(:func:`irld_ros.core.estimators.laplace.adjoint_neg_hessian`) and the adjoint with the
online updates' lag (:func:`~irld_ros.core.estimators.laplace.lagged_neg_hessian`, what ED
uses) on the built-in maps' seeds (cold fits; online sequences, whose flags are compared
with a full recompute on the same data) and bench_core's random maps (fit times).

    python benchmarks/laplace_compare.py [--seeds N] [--online-steps N] [--sizes 64,128 | --no-timing] [--out PATH]

Prints a JSON line per (map, seed) and per size; writes them all to
``benchmarks/results/laplace_compare.json``.  ``flag_differences_at`` lists the online steps
(0 = after the first episode) where two flag sets differ: ``lag_vs_same_point`` the lagged
information against an unlagged recompute at the same estimate, ``*_vs_recompute`` a warm
estimate against a cold fit of the same episodes, ``routes`` the two Hessian routes' warm
estimates.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_core import make_demos, make_map  # noqa: E402

from irld_ros.commands.flags import NumberList, OneLineParser, OutputPath, count  # noqa: E402
from irld_ros.core.config import EstimatorConfig  # noqa: E402
from irld_ros.core.demos import Transitions  # noqa: E402
from irld_ros.core.estimators import (  # noqa: E402
    IRLDProblem,
    SufficientStats,  # noqa: E402
    ed,
)
from irld_ros.core.estimators.ed import EDEstimator  # noqa: E402
from irld_ros.core.estimators.objective import EDObjective  # noqa: E402
from irld_ros.core.estimators.uncertainty import identifiability, laplace_uncertainty  # noqa: E402
from irld_ros.core.scenarios import PersonModel  # noqa: E402

LAGGED = ed.lagged_neg_hessian
ROUTES = {
    # without the log-beta row (no log_beta_curvature use): ED then differences it in u
    "finite_differences": lambda objective, theta, previous, **_: (objective.neg_hessian(theta), {}),
    "adjoint": lambda objective, theta, previous, **_: (ed.adjoint_neg_hessian(objective, theta), {}),
    "adjoint_lagged": LAGGED,
}


def fit(route: str, problem: IRLDProblem, data: Transitions, warm=None):  # type: ignore[no-untyped-def]
    """An ED fit with the Laplace Hessian of ``route``."""
    ed.lagged_neg_hessian = ROUTES[route]
    try:
        return EDEstimator().fit(problem, data, warm_start=warm)
    finally:
        ed.lagged_neg_hessian = LAGGED


def summary(est) -> dict:  # type: ignore[no-untyped-def]
    return {
        "probs": np.asarray(est.probs),
        "share": np.asarray(est.action_information_share),
        "std": np.asarray(est.prob_std),
        "flags": np.asarray(est.action_identifiable),
    }


def same_point_flags(problem: IRLDProblem, data: Transitions, est) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The flags of a full (unlagged) Laplace recompute at the estimate's own logits, beta and
    data, as ED computes them: the theta block at the estimate's beta, with
    ``estimate_beta`` the information marginal over log beta (``ed.marginal_neg_hessian``),
    and the estimate's ambiguous pairs (from its other starts) left out."""
    objective = EDObjective(problem, SufficientStats.from_transitions(problem.tile_map, data))
    c = problem.config
    if c.estimate_beta:
        objective.beta = est.beta
    H = ed.adjoint_neg_hessian(objective, est.theta)
    if c.estimate_beta:
        H = ed.marginal_neg_hessian(objective, est.theta, est.beta, H)[0]
    u = laplace_uncertainty(H, est.probs, problem.prior)
    ambiguous = est.extra.get("ambiguous_pairs")  # the other starts' finding, not the Hessian's
    return identifiability(
        u.per_action_share(),
        c.identifiable_share,
        prob_std=u.prob_std,
        std_limit=c.identifiable_std,
        outcomes=c.identifiable_outcomes,
        ambiguous=None if ambiguous is None else np.asarray(ambiguous, dtype=bool),
    ).actions


def build_parser() -> argparse.ArgumentParser:
    """The flags; a bad value is one sentence and exit code 2 before any work."""
    parser = OneLineParser(prog="benchmarks/laplace_compare.py", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=count("seeds"), default=5, help="seeds per built-in map (default: 5)")
    parser.add_argument("--online-steps", type=count("online steps"), default=10, help="episodes of each online sequence (default: 10)")
    parser.add_argument(
        "--sizes",
        type=NumberList(count("size", lo=8), "sizes"),
        default=(64,),
        help="bench_core map sizes n (n x n) of the fit-time rows (default: 64)",
    )
    parser.add_argument("--no-timing", action="store_true", help="skip the fit-time rows")
    parser.add_argument(
        "--out",
        type=OutputPath("JSON", is_file=True),
        default=ROOT / "benchmarks" / "results" / "laplace_compare.json",
        help="JSON output (default: benchmarks/results/laplace_compare.json)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the comparison, print a line per row, write the JSON."""
    args = build_parser().parse_args(argv)
    out: dict = {"cold": [], "online": [], "timing": []}
    for name in ("designed", "random", "unreachable"):
        for seed in range(args.seeds):
            sc = PersonModel(map=name).scenario(seed)
            problem = IRLDProblem.create(sc.tile_map, EstimatorConfig())
            data = sc.simulation.transitions
            a, b = (summary(fit(r, problem, data)) for r in ("finite_differences", "adjoint"))
            out["cold"].append(
                {
                    "map": name,
                    "seed": seed,
                    "max_prob_diff": float(np.abs(a["probs"] - b["probs"]).max()),
                    "max_share_diff": float(np.nanmax(np.abs(a["share"] - b["share"]))),
                    "max_std_diff": float(np.nanmax(np.abs(a["std"] - b["std"]))),
                    "flags_equal": bool(np.array_equal(a["flags"], b["flags"])),
                }
            )
            # online sequence: one episode at a time, warm-started, flags of each route
            episodes = np.unique(data.episode)
            warm = {r: None for r in ROUTES}
            diffs: dict[str, list[int]] = {"routes": [], "lag_vs_same_point": [], **{f"{r}_vs_recompute": [] for r in ROUTES}}
            for step, e in enumerate(episodes[: args.online_steps]):
                keep = data.episode <= e
                sub = Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep], data.weight[keep])
                for r in ROUTES:
                    warm[r] = fit(r, problem, sub, warm[r])
                    recompute = fit("adjoint" if r == "adjoint_lagged" else r, problem, sub)
                    if not np.array_equal(warm[r].action_identifiable, recompute.action_identifiable):
                        diffs[f"{r}_vs_recompute"].append(step)
                if not np.array_equal(same_point_flags(problem, sub, warm["adjoint_lagged"]), warm["adjoint_lagged"].action_identifiable):  # noqa: E501
                    diffs["lag_vs_same_point"].append(step)
                if not np.array_equal(warm["finite_differences"].action_identifiable, warm["adjoint"].action_identifiable):
                    diffs["routes"].append(step)
            out["online"].append(
                {"map": name, "seed": seed, "steps": int(min(len(episodes), args.online_steps)), "flag_differences_at": diffs}
            )
            print(json.dumps(out["cold"][-1]), json.dumps(out["online"][-1]), flush=True)
    for n in [] if args.no_timing else [int(x) for x in args.sizes]:
        m = make_map(n)
        data = make_demos(m, max(1, 100 * n * n // 4096))
        problem = IRLDProblem.create(m, EstimatorConfig())
        row = {"cells": n * n}
        for r in ("finite_differences", "adjoint"):
            t = time.perf_counter()
            fit(r, problem, data)
            row[f"{r}_fit_s"] = time.perf_counter() - t
        out["timing"].append(row)
        print(json.dumps(row), flush=True)
    out["settings"] = {"seeds": args.seeds, "online_steps": args.online_steps, "config": "EstimatorConfig() defaults"}
    out["totals"] = {
        "online_steps": sum(row["steps"] for row in out["online"]),
        **{key: sum(len(row["flag_differences_at"][key]) for row in out["online"]) for key in out["online"][0]["flag_differences_at"]},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(json.dumps(out["totals"]), f"wrote {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
