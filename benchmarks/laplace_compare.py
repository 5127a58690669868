"""Side by side in one process: the Laplace step by finite differences of the exact
gradient (``EDObjective.neg_hessian``) vs the second-order adjoint
(:func:`irld_ros.core.estimators.laplace.adjoint_neg_hessian`) on the built-in maps' seeds
(cold fits and online sequences) and bench_core's random maps (fit times).

    python benchmarks/laplace_compare.py [--seeds N] [--sizes 64 128]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_core import make_demos, make_map  # noqa: E402

from irld_ros.core.config import EstimatorConfig  # noqa: E402
from irld_ros.core.demos import Transitions  # noqa: E402
from irld_ros.core.estimators import IRLDProblem, ed  # noqa: E402
from irld_ros.core.estimators.ed import EDEstimator  # noqa: E402
from irld_ros.core.scenarios import PersonModel  # noqa: E402

ROUTES = {
    "finite_differences": lambda objective, theta, R=None, **_: objective.neg_hessian(theta, R),
    "adjoint": ed.adjoint_neg_hessian,
}


def fit(route: str, problem: IRLDProblem, data: Transitions, warm=None):  # type: ignore[no-untyped-def]
    """An ED fit with the Laplace Hessian of ``route``."""
    ed.adjoint_neg_hessian = ROUTES[route]
    try:
        return EDEstimator().fit(problem, data, warm_start=warm)
    finally:
        ed.adjoint_neg_hessian = ROUTES["adjoint"]


def summary(est) -> dict:  # type: ignore[no-untyped-def]
    return {
        "probs": np.asarray(est.probs),
        "share": np.asarray(est.action_information_share),
        "std": np.asarray(est.prob_std),
        "flags": np.asarray(est.action_identifiable),
    }


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--sizes", type=int, nargs="*", default=[64])
    parser.add_argument("--online-steps", type=int, default=10)
    args = parser.parse_args()
    out: dict = {"cold": [], "online": [], "timing": []}
    for name in ("designed", "random", "unreachable"):
        for seed in range(args.seeds):
            sc = PersonModel(map=name).scenario(seed)
            problem = IRLDProblem.create(sc.tile_map, EstimatorConfig())
            data = sc.simulation.transitions
            a, b = (summary(fit(r, problem, data)) for r in ROUTES)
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
            diffs: dict[str, list[int]] = {"routes": [], **{f"{r}_vs_recompute": [] for r in ROUTES}}
            for step, e in enumerate(episodes[: args.online_steps]):
                keep = data.episode <= e
                sub = Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep], data.weight[keep])
                for r in ROUTES:
                    warm[r] = fit(r, problem, sub, warm[r])
                    if not np.array_equal(warm[r].action_identifiable, fit(r, problem, sub).action_identifiable):
                        diffs[f"{r}_vs_recompute"].append(step)
                if not np.array_equal(warm["finite_differences"].action_identifiable, warm["adjoint"].action_identifiable):
                    diffs["routes"].append(step)
            out["online"].append(
                {"map": name, "seed": seed, "steps": int(min(len(episodes), args.online_steps)), "flag_differences_at": diffs}
            )
            print(json.dumps(out["cold"][-1]), json.dumps(out["online"][-1]), flush=True)
    for n in args.sizes:
        m = make_map(n)
        data = make_demos(m, max(1, 100 * n * n // 4096))
        problem = IRLDProblem.create(m, EstimatorConfig())
        row = {"cells": n * n}
        for r in ROUTES:
            t = time.perf_counter()
            fit(r, problem, data)
            row[f"{r}_fit_s"] = time.perf_counter() - t
        out["timing"].append(row)
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
