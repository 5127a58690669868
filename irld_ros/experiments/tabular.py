"""The thesis's Chapter 2 experiments: simulate a person, estimate, score against truth.

``run_experiment`` loops over seeds and methods; every run draws its demonstrations
(and, for the random map, the map itself) from its seed, fits each method through the
common :class:`~irld_ros.core.estimators.Estimator` interface, and scores it with
:mod:`irld_ros.core.metrics`.  ``results.json`` has one record per (method, seed) and a
summary of means per method.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..core.config import METHODS, TABULAR_METHODS, EstimatorConfig, field_info
from ..core.errors import ParameterError
from ..core.estimators import IRLDProblem, SufficientStats, make_estimator
from ..core.json_file import write_json
from ..core.metrics import score
from ..core.scenarios import PersonModel
from .provenance import code_stamp


@dataclass
class ExperimentSettings(PersonModel):
    """One experiment: a map, true dynamics, the person's model, data and methods."""

    seeds: int = 10
    methods: tuple[str, ...] = TABULAR_METHODS
    prior_strength: float = field(default_factory=lambda: float(field_info("prior_strength")["default"]))
    goals_per_episode: tuple[tuple[int, int, float], ...] = ()
    """goals (row, col, reward) each episode draws its own from (:func:`~irld_ros.core.tasks.goal_task_rewards`);
    empty = every episode has the map's reward"""
    pose_only: bool = False
    """the fits see the cells only, every action unobserved (a tracker without intended
    actions), marginalised by ED (:mod:`~irld_ros.core.estimators.latent`); method ed only"""

    def validate(self) -> ExperimentSettings:
        """Check the settings; one ParameterError naming the first bad one."""
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise ParameterError(f"seeds must be an integer >= 1, got {self.seeds!r}")
        if not self.methods:
            raise ParameterError(f"methods must name at least one of {', '.join(METHODS)}")
        for m in self.methods:
            if m not in METHODS:
                raise ParameterError(f"unknown method {m!r}; expected one of {', '.join(METHODS)}")
        if self.pose_only and set(self.methods) != {"ed"}:
            raise ParameterError(
                f"pose_only fits marginalise the actions, which only method ed does; got methods {', '.join(self.methods)}"
            )
        self.config()
        return self

    def config(self) -> EstimatorConfig:
        """The estimator settings shared by every method of this experiment."""
        return EstimatorConfig(beta=self.beta, gamma=self.gamma, backup=self.backup, prior_strength=self.prior_strength).validate()


def run_seed(settings: ExperimentSettings, seed: int, progress: tqdm | None = None) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """All methods on one seed; returns run records and what the figures need."""
    scenario = settings.scenario(seed, settings.goals_per_episode)
    tile_map, true_probs, sim = scenario.tile_map, scenario.true_probs, scenario.simulation
    config = settings.config()
    truth_problem = IRLDProblem.create(tile_map, config)
    truth = truth_problem.solve(true_probs)
    observed = SufficientStats.from_transitions(tile_map, sim.transitions).observed
    shown = sim.transitions.without_actions() if settings.pose_only else sim.transitions
    records, estimates = [], {}
    for method in settings.methods:
        problem = IRLDProblem.create(tile_map, config.with_updates(method=method, seed=seed))
        estimate = make_estimator(method).fit(problem, shown)
        rec = score(estimate, problem=problem, true_probs=true_probs, observed=observed, Q_true=truth.Q, pi_true=truth.pi, seed=seed)
        rec["rejected_episodes"] = sim.rejected_episodes
        records.append(rec)
        estimates[method] = estimate
        if progress is not None:
            progress.update(1)
            progress.set_postfix(seed=seed, method=method, unobs=rec["dynamics_error"]["unobserved"])
    context = {
        "tile_map": tile_map,
        "true_probs": true_probs,
        "truth": truth,
        "estimates": estimates,
        "transitions": sim.transitions,
        "prior_mean": truth_problem.prior.mean,
    }
    return records, context


def _mean_nested(values: list[Any]) -> Any:
    if isinstance(values[0], dict):
        return {k: _mean_nested([v[k] for v in values]) for k in values[0]}
    if isinstance(values[0], bool):
        return float(np.mean(values))
    numbers = [v for v in values if v is not None]
    return float(np.mean(numbers)) if numbers else None


SUMMARY_KEYS = (
    "dynamics_error",
    "prior_shift",
    "q_error",
    "policy_kl",
    "log_likelihood",
    "wall_time_s",
    "identifiable",
    "information_share",
)


def summarize(runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Mean of every metric per method (same nesting as the run records)."""
    summary: dict[str, dict[str, Any]] = {}
    for method in dict.fromkeys(r["method"] for r in runs):
        mine = [r for r in runs if r["method"] == method]
        summary[method] = {k: _mean_nested([r[k] for r in mine]) for k in SUMMARY_KEYS}
        summary[method]["n_runs"] = len(mine)
        if "reward_best_cells" in mine[0]:
            summary[method]["best_reward_below_runner_up"] = float(
                np.mean([r["reward_best_cells"] < r["reward_runner_up_cells"] for r in mine])
            )
    return summary


def run_experiment(settings: ExperimentSettings, out: Path | None = None, *, progress: bool = True, figures: bool = True) -> dict[str, Any]:
    """Run every (seed, method); write results.json and figures to ``out``."""
    settings.validate()
    runs: list[dict[str, Any]] = []
    first_context = None
    with tqdm(total=settings.seeds * len(settings.methods), desc=f"experiment {settings.map}", disable=not progress, unit="fit") as bar:
        for seed in range(settings.seeds):
            records, context = run_seed(settings, seed, bar)
            runs.extend(records)
            if first_context is None:
                first_context = context
    results = {"code": code_stamp(), "settings": asdict(settings), "runs": runs, "summary": summarize(runs)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "results.json", results)
        if figures and first_context is not None and not settings.goals_per_episode:  # the figures draw one task
            from .plots import plot_dynamics, plot_errors, plot_values

            plot_dynamics(first_context, out / "dynamics.png")
            plot_values(first_context, out / "values.png")
            plot_errors(results, out / "errors.png")
    return results


def format_table(results: dict[str, Any]) -> str:
    """A plain-text summary table of an experiment (one row per method)."""

    def f(x: Any) -> str:
        return "   -  " if x is None else f"{x:6.3f}"

    lines = [
        f"map={results['settings']['map']}  seeds={results['settings']['seeds']}  demos={results['settings']['demos']}"
        + (f"  goals per episode={len(results['settings']['goals_per_episode'])}" if results["settings"].get("goals_per_episode") else "")
        + ("  pose-only" if results["settings"].get("pose_only") else ""),
        f"{'method':<8} {'dyn err obs':>11} {'dyn err unobs':>13} {'prior shift unobs':>17} {'Q error':>8} {'policy KL':>9} {'time s':>7} {'identifiable':>14}",
    ]
    for method, s in results["summary"].items():
        ident = ", ".join(f"{k}:{v:.0%}" for k, v in s["identifiable"].items())
        lines.append(
            f"{method:<8} {f(s['dynamics_error']['observed']):>11} {f(s['dynamics_error']['unobserved']):>13} {f(s['prior_shift']['unobserved']):>17} "
            f"{f(s['q_error']):>8} {f(s['policy_kl']):>9} {s['wall_time_s']:7.2f} {ident:>14}"
        )
    return "\n".join(lines)
