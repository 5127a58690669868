"""How strongly should the prior hold?  A cross-validation study of the prior strength.

For each seed of a :class:`~irld_ros.core.scenarios.PersonModel` this scores every
candidate strength by its held-out log-likelihood
(:func:`~irld_ros.core.estimators.selection.score_prior_strengths`, no ground truth) and,
for the report only, fits each strength on all the data and measures its dynamics error
against the truth.  ``results.json`` holds both per seed and pooled over seeds; the
strength chosen is the one with the highest pooled held-out log-likelihood.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..core.config import TABULAR_METHODS, EstimatorConfig
from ..core.errors import ParameterError
from ..core.estimators import IRLDProblem, SufficientStats, make_estimator
from ..core.estimators.selection import score_prior_strengths
from ..core.json_file import write_json
from ..core.metrics import dynamics_error, tile_tv
from ..core.scenarios import PersonModel
from .provenance import code_stamp

DEFAULT_STRENGTHS = (0.01, 0.03, 0.1, 0.2, 0.3, 0.5, 1.0, 3.0)


@dataclass
class PriorStudySettings(PersonModel):
    """A prior-strength study: the person model, which seeds, which strengths, how many folds."""

    first_seed: int = 100
    seeds: int = 20
    strengths: tuple[float, ...] = DEFAULT_STRENGTHS
    folds: int = 5
    method: str = "ed"

    def validate(self) -> PriorStudySettings:
        """Check the settings; one ParameterError naming the first bad one."""
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise ParameterError(f"seeds must be an integer >= 1, got {self.seeds!r}")
        if not isinstance(self.first_seed, int) or self.first_seed < 0:
            raise ParameterError(f"first seed must be an integer >= 0, got {self.first_seed!r}")
        if not self.strengths:
            raise ParameterError("give at least one prior strength to study")
        for c in self.strengths:
            EstimatorConfig(prior_strength=c).validate()
        if self.method not in TABULAR_METHODS:
            raise ParameterError(f"the prior study fits a tabular method ({', '.join(TABULAR_METHODS)}), got {self.method!r}")
        if not isinstance(self.folds, int) or self.folds < 2:
            raise ParameterError(f"folds must be an integer >= 2, got {self.folds!r}")
        return self

    def config(self, strength: float) -> EstimatorConfig:
        """The estimator settings at one prior strength."""
        return EstimatorConfig(beta=self.beta, gamma=self.gamma, backup=self.backup, method=self.method, prior_strength=strength).validate()


def study_seed(settings: PriorStudySettings, seed: int) -> dict[str, Any]:
    """One seed: held-out log-likelihood and (for the report) error against truth per strength."""
    scenario = settings.scenario(seed)
    data = scenario.simulation.transitions
    problem = IRLDProblem.create(scenario.tile_map, settings.config(settings.strengths[0]))
    scores = score_prior_strengths(problem, data, settings.strengths, n_folds=settings.folds, seed=seed)
    observed = SufficientStats.from_transitions(scenario.tile_map, data).observed
    errors, false_claims, flagged = [], [], []
    for c in settings.strengths:
        fitted = make_estimator(settings.method).fit(IRLDProblem.create(scenario.tile_map, settings.config(c)), data)
        errors.append(dynamics_error(fitted.probs, scenario.true_probs, observed))
        claimed = ~observed & np.asarray(fitted.identifiable, dtype=bool)
        wrong = claimed & (tile_tv(fitted.probs, scenario.true_probs) > FALSE_CLAIM_ERROR)
        flagged.append(int(claimed.sum()))
        false_claims.append(int(wrong.sum()))
    return {
        "seed": seed,
        "held_out_log_likelihood": list(scores.held_out_log_likelihood),
        "best": scores.best,
        "dynamics_error": errors,
        "unobserved_flagged_identifiable": flagged,
        "false_identifiable_claims": false_claims,
    }


FALSE_CLAIM_ERROR = 0.4
"""An unobserved tile type flagged identifiable is a false claim when its error (mean TV over
actions) exceeds this: half the 0.8 that the prior mean is from stuck pits."""


def summarize(settings: PriorStudySettings, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled held-out log-likelihood, how often each strength wins, and mean errors per strength."""
    pooled = np.sum([r["held_out_log_likelihood"] for r in runs], axis=0)
    wins = [sum(r["best"] == c for r in runs) for c in settings.strengths]

    def mean_error(i: int, part: str) -> float | None:
        values = [r["dynamics_error"][i][part] for r in runs if r["dynamics_error"][i][part] is not None]
        return float(np.mean(values)) if values else None

    return {
        "strengths": list(settings.strengths),
        "pooled_held_out_log_likelihood": pooled.tolist(),
        "chosen_strength": settings.strengths[int(np.argmax(pooled))],
        "wins": wins,
        "unobserved_flagged_identifiable": np.sum([r["unobserved_flagged_identifiable"] for r in runs], axis=0).tolist(),
        "false_identifiable_claims": np.sum([r["false_identifiable_claims"] for r in runs], axis=0).tolist(),
        "dynamics_error": {part: [mean_error(i, part) for i in range(len(settings.strengths))] for part in ("observed", "unobserved")},
    }


def run_prior_study(
    settings: PriorStudySettings, out: Path | None = None, *, progress: bool = True, figures: bool = True
) -> dict[str, Any]:
    """Run every seed; write results.json and prior_strength.png to ``out``."""
    settings.validate()
    seeds = range(settings.first_seed, settings.first_seed + settings.seeds)
    runs = [study_seed(settings, seed) for seed in tqdm(seeds, desc=f"prior study {settings.map}", disable=not progress, unit="seed")]
    results = {"code": code_stamp(), "settings": asdict(settings), "runs": runs, "summary": summarize(settings, runs)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "results.json", results)
        if figures:
            from .plots import plot_prior_study

            plot_prior_study(results, out / "prior_strength.png")
    return results


def format_table(results: dict[str, Any]) -> str:
    """One row per strength: pooled held-out log-likelihood, wins, and the errors against truth."""
    s, summary = results["settings"], results["summary"]

    def f(x: float | None) -> str:
        return "    -" if x is None else f"{x:5.3f}"

    best = max(summary["pooled_held_out_log_likelihood"])
    lines = [
        f"map={s['map']}  seeds={s['first_seed']}..{s['first_seed'] + s['seeds'] - 1}  demos={s['demos']}  method={s['method']}  folds={s['folds']}",
        f"{'strength':>8} {'held-out LL':>12} {'vs best':>8} {'wins':>5} {'dyn err obs':>12} {'dyn err unobs':>14} {'flagged':>8} {'false':>6}",
    ]
    for i, c in enumerate(summary["strengths"]):
        ll = summary["pooled_held_out_log_likelihood"][i]
        lines.append(
            f"{c:8.2f} {ll:12.1f} {ll - best:8.1f} {summary['wins'][i]:5d} "
            f"{f(summary['dynamics_error']['observed'][i]):>12} {f(summary['dynamics_error']['unobserved'][i]):>14}"
            f" {summary['unobserved_flagged_identifiable'][i]:8d} {summary['false_identifiable_claims'][i]:6d}"
        )
    lines.append(
        f"flagged = unobserved tile types the Laplace flag calls identifiable; false = of those, error > {FALSE_CLAIM_ERROR} TV (needs the truth)"
    )
    lines.append(f"chosen by held-out log-likelihood (no ground truth): {summary['chosen_strength']}")
    return "\n".join(lines)
