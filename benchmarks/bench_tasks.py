"""Cost of per-episode tasks: a full ED fit of 5 tasks vs one task at 64^2 cells, side by side.

The same random clustered land / pit map (as ``bench_core``) and the same number of
episodes; the one-task data follow the map's reward, the five-task data draw each
episode's task from five reward maps (the map's rewards rolled by 37 t cells, so the
goals move and the tile types stay).  Both fits run in this one process, alternately,
``--repeats`` times each; the table gives the fastest of each and their ratio.

    python benchmarks/bench_tasks.py [--n 64] [--tasks 5] [--episodes 100] [--repeats 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.estimators import IRLDProblem, SufficientStats
from irld_ros.core.estimators.ed import EDEstimator
from irld_ros.core.maps.thesis import random_tile_map
from irld_ros.core.metrics import dynamics_error
from irld_ros.core.tasks import task_union_map

BETA, GAMMA, LENGTH = 5.0, 0.9, 30


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=64)
    p.add_argument("--tasks", type=int, default=5)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    n = a.n
    m = random_tile_map(np.random.default_rng(0), shape=(n, n), n_goals=max(2, n // 8), n_starts=max(8, n))
    probs = true_dynamics(m)
    R = np.stack([np.roll(m.reward_of_state, 37 * t) for t in range(a.tasks)])
    reject = tuple(name for name in m.tile_names if name == "pit")
    cases = {}
    for label, rewards in (("one task", R[:1]), (f"{a.tasks} tasks", R)):
        sim = simulate_demos(
            m,
            probs,
            beta=BETA,
            gamma=GAMMA,
            n_demos=a.episodes,
            length=LENGTH,
            rng=np.random.default_rng(1),
            task_rewards=rewards,
            reject_tile_types=reject,
        )
        union = task_union_map(m, rewards)
        cases[label] = (union, sim.transitions)
    rows: dict[str, dict] = {label: {"seconds": [], "tasks": case[0].n_tasks} for label, case in cases.items()}
    for _ in range(a.repeats):
        for label, (union, data) in cases.items():
            problem = IRLDProblem.create(union, EstimatorConfig(beta=BETA, gamma=GAMMA))
            t0 = time.perf_counter()
            est = EDEstimator().fit(problem, data)
            rows[label]["seconds"].append(time.perf_counter() - t0)
            observed = SufficientStats.from_transitions(union, data).observed
            rows[label] |= {
                "transitions": len(data),
                "iterations": est.iterations,
                "evaluations": est.extra.get("evaluations"),
                "backups": est.extra.get("backups"),
                "converged": est.converged,
                "dynamics_error": dynamics_error(est.probs, probs, observed),
            }
    one, many = (min(rows[label]["seconds"]) for label in cases)
    print(f"{n}^2 cells, {a.episodes} episodes x {LENGTH} steps, fastest of {a.repeats}")
    print(f"{'fit':<10} {'tasks':>5} {'seconds':>8} {'L-BFGS it':>9} {'evals':>6} {'backups':>8}")
    for label, r in rows.items():
        print(f"{label:<10} {r['tasks']:>5} {min(r['seconds']):8.2f} {r['iterations']:>9} {r['evaluations']!s:>6} {r['backups']!s:>8}")
    print(f"ratio {many / one:.2f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"cells": n * n, "episodes": a.episodes, "rows": rows, "ratio": many / one}, f, indent=1, default=str)


if __name__ == "__main__":
    main()
