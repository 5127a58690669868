"""Where the designed map's multi-goal pit error comes from.

On the designed map (50 episodes of 15 steps, beta estimated, the defaults), per seed:

1. ED with every episode toward the map's own reward, and with each episode's goal drawn
   from ``3,3;0,3;3,0`` (:func:`~irld_ros.core.tasks.goal_task_rewards`: 10 added to the
   map's rewards at the goal), at the default stopping rule and converged
   (``fitting.GTOL_WHITENED`` 3e-5, 1000x tighter); the three goals also with 150 episodes;
2. the pit's logits alone fitted (land and beta at the truth, the same objective and prior,
   L-BFGS to ``gtol`` 1e-9): what the action likelihood and the prior say of the pit
   without the estimated land and beta;
3. the expected evidence against a leaky pit: ``sum_s N_s KL(pi_true(.|s) || pi_leak(.|s))``
   over the episodes' visited states, ``pi_leak`` the person's policy were the pit to leave
   ``LEAK`` to each of its five outcomes (the pit is never entered: actions are its only
   evidence).

    python benchmarks/multigoal_study.py [--seeds N] [--out PATH]

Prints a table and writes ``benchmarks/results/multigoal_study.json``: per case the mean and
median pit error, the paired difference from one goal under the same fit (mean +- standard
error over seeds), and the mean fit time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import scipy.optimize

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from irld_ros.commands.flags import OneLineParser, OutputPath, count  # noqa: E402
from irld_ros.core.dynamics import logits_from_probs, outcome_probs  # noqa: E402
from irld_ros.core.estimators import IRLDProblem, SufficientStats, fitting  # noqa: E402
from irld_ros.core.estimators.latent import make_objective, sufficient_stats  # noqa: E402
from irld_ros.core.scenarios import Scenario  # noqa: E402
from irld_ros.core.tasks import parse_goals  # noqa: E402
from irld_ros.experiments.tabular import ExperimentSettings, run_seed  # noqa: E402

GOALS = "3,3;0,3;3,0"
CONVERGED_GTOL = 3e-5
LEAK = 0.003


@contextlib.contextmanager
def stopping_rule(gtol: float | None) -> Iterator[None]:
    """L-BFGS's whitened gradient tolerance set to ``gtol`` (None: the default) meanwhile."""
    default = fitting.GTOL_WHITENED
    fitting.GTOL_WHITENED = default if gtol is None else gtol
    try:
        yield
    finally:
        fitting.GTOL_WHITENED = default


def settings(goals: str, demos: int) -> ExperimentSettings:
    """ED on the designed map with episodes toward ``goals`` (empty: the map's reward)."""
    return ExperimentSettings(methods=("ed",), demos=demos, goals_per_episode=parse_goals(goals) if goals else ())


def pit_error(probs: np.ndarray, true_probs: np.ndarray, k_pit: int) -> float:
    """Mean absolute error of the pit's outcome probabilities (the unobserved error)."""
    return float(np.mean(np.abs(probs[k_pit] - true_probs[k_pit])))


def pit_only_fit(s: ExperimentSettings, sc: Scenario) -> float:
    """Pit error of the MAP of the pit's logits with land and beta at the truth."""
    tm, P = sc.tile_map, sc.true_probs
    k = tm.tile_names.index("pit")
    problem = IRLDProblem.create(tm, s.config().with_updates(estimate_beta=False))
    objective = make_objective(problem, sufficient_stats(tm, sc.simulation.transitions))
    theta = logits_from_probs(np.clip(P, 1e-12, 1.0))

    def neg_j(x: np.ndarray) -> tuple[float, np.ndarray]:
        theta[k] = x.reshape(theta[k].shape)
        out = objective(theta)
        return -out.value, -out.grad_theta[k].reshape(-1)

    x0 = logits_from_probs(problem.prior.mean)[k].reshape(-1)
    res = scipy.optimize.minimize(neg_j, x0, jac=True, method="L-BFGS-B", options={"gtol": 1e-9, "ftol": 1e-15, "maxiter": 2000})
    theta[k] = res.x.reshape(theta[k].shape)
    return pit_error(outcome_probs(theta), P, k)


def leak_evidence(s: ExperimentSettings, sc: Scenario) -> float:
    """``sum_s N_s KL(pi_true || pi_leak)`` (nats) over the states the episodes visit."""
    tm, P = sc.tile_map, sc.true_probs
    k = tm.tile_names.index("pit")
    leaky = P.copy()
    leaky[k] = (1.0 - P.shape[2] * LEAK) * P[k] + LEAK
    problem = IRLDProblem.create(tm, s.config())
    pi, pi_leak = (np.maximum(problem.solve(p).pi, 1e-300) for p in (P, leaky))
    visits = SufficientStats.from_transitions(tm, sc.simulation.transitions).action_counts.sum(axis=1)
    return float(visits @ np.sum(pi * (np.log(pi) - np.log(pi_leak)), axis=1))


def ed_errors(s: ExperimentSettings, seeds: int, gtol: float | None) -> tuple[list[float], list[float]]:
    """ED's pit error and fit time per seed (the experiment harness's own runs)."""
    errors, times = [], []
    with stopping_rule(gtol):
        for seed in range(seeds):
            (record,), _ = run_seed(s, seed)
            errors.append(float(record["dynamics_error"]["unobserved"]))
            times.append(float(record["wall_time_s"]))
    return errors, times


def per_scenario(
    s: ExperimentSettings, seeds: int, measure: Callable[[ExperimentSettings, Scenario], float]
) -> tuple[list[float], list[float]]:
    """``measure(settings, scenario)`` per seed, with its time."""
    values, times = [], []
    for seed in range(seeds):
        sc = s.scenario(seed, s.goals_per_episode)
        t0 = time.perf_counter()
        values.append(measure(s, sc))
        times.append(time.perf_counter() - t0)
    return values, times


def row(case: str, goals: str, demos: int, fit: str, values: list[float], times: list[float], reference: list[float] | None) -> dict:
    """One table row; ``reference`` (one goal, the same fit) gives the paired difference."""
    v = np.asarray(values)
    out = {
        "case": case,
        "goals": goals or "map reward",
        "episodes": demos,
        "fit": fit,
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "mean_fit_s": float(np.mean(times)),
        "per_seed": values,
    }
    if reference is not None:
        d = v - np.asarray(reference)
        out["paired_vs_one_goal"] = float(d.mean())
        out["paired_se"] = float(d.std(ddof=1) / np.sqrt(d.size))
    return out


def study(seeds: int) -> list[dict]:
    """Every row of the module docstring, one goal first in each pair."""

    def pair(fit: str, measure: Callable[[str, int], tuple[list[float], list[float]]]) -> list[dict]:
        one = measure("", 50)
        return [row("one goal", "", 50, fit, *one, None), row("three goals", GOALS, 50, fit, *measure(GOALS, 50), one[0])]

    rows = pair("ED, default stopping rule", lambda g, n: ed_errors(settings(g, n), seeds, None))
    rows += pair(f"ED, converged (GTOL_WHITENED {CONVERGED_GTOL:g})", lambda g, n: ed_errors(settings(g, n), seeds, CONVERGED_GTOL))
    three_x = ed_errors(settings(GOALS, 150), seeds, None)
    rows.append(row("three goals, 3x episodes", GOALS, 150, "ED, default stopping rule", *three_x, rows[0]["per_seed"]))
    rows += pair("pit only (land, beta at the truth)", lambda g, n: per_scenario(settings(g, n), seeds, pit_only_fit))
    rows += pair(f"evidence against a {LEAK:g} leak (nats)", lambda g, n: per_scenario(settings(g, n), seeds, leak_evidence))
    return rows


def print_rows(rows: list[dict]) -> None:
    """The table: pit error (or evidence) per case."""
    print(f"{'fit':<42} {'case':<26} {'episodes':>8} {'mean':>8} {'median':>8} {'paired vs one goal':>20} {'fit s':>6}")
    for r in rows:
        paired = f"{r['paired_vs_one_goal']:+.4f} +- {r['paired_se']:.4f}" if "paired_vs_one_goal" in r else ""
        print(f"{r['fit']:<42} {r['case']:<26} {r['episodes']:>8} {r['mean']:8.4f} {r['median']:8.4f} {paired:>20} {r['mean_fit_s']:6.2f}")


def build_parser() -> argparse.ArgumentParser:
    """The flags; a bad value is one sentence and exit code 2 before any work."""
    parser = OneLineParser(prog="benchmarks/multigoal_study.py", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=count("seeds", lo=2), default=60, help="seeds per case (default: 60)")
    parser.add_argument(
        "--out",
        type=OutputPath("JSON", is_file=True),
        default=ROOT / "benchmarks" / "results" / "multigoal_study.json",
        help="JSON output (default: benchmarks/results/multigoal_study.json)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the study, print the table, write the JSON."""
    args = build_parser().parse_args(argv)
    rows = study(args.seeds)
    print_rows(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"seeds": args.seeds, "rows": rows}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
