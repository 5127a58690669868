"""The thesis's Chapter 4 experiments: every neural algorithm, its fault lines measured.

``run_fault_lines`` simulates demonstrations exactly as :mod:`.tabular` does (same
seeds, same maps, same scoring), fits the baselines (mle, ed), the thesis algorithms
(A.0 ... B.LQ, through :class:`ThesisEstimator`) and the bilevel ``neural`` method, and
writes ``results.json`` with the tabular keys plus per-algorithm training curves.  With
``fault_lines`` it also runs the figure experiments on seed 0 and measures each effect:

- Fig. 4.1 / 4.2: A.0 for a sweep of rho -> the final (L_T, L_pi, BR) of each rho;
- Fig. 4.3: action NLL vs transition NLL over A.0's training (peak ratio);
- Fig. 4.4: B.0, TV distance between observed and unobserved dynamics per phase;
- Fig. 4.8: B.1 on the unreachable map, how far the unobserved dynamics move;
- Fig. 4.9: BR_theta alone from theta <- MLE, phi <- converged Q: mass on "stay".
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ..core.config import EstimatorConfig
from ..core.errors import ParameterError
from ..core.estimators import IRLDProblem, SufficientStats, make_estimator
from ..core.estimators.neural.bilevel import NeuralEstimator
from ..core.estimators.neural.names import CHAPTER4_PRIOR_STRENGTH, FAULT_LINE_ALGORITHMS
from ..core.gridworld import STAY
from ..core.json_file import write_json
from ..core.metrics import dynamics_error, prior_shift, score, tv_distance
from ..core.scenarios import PersonModel
from .neural_thesis import THESIS_ALGORITHMS, ThesisEstimator, ThesisSettings, algorithm_settings
from .provenance import code_stamp
from .tabular import summarize

ALGORITHMS = FAULT_LINE_ALGORITHMS
"""Names accepted by ``--algorithms`` (BR_theta alone is a figure experiment)."""


@dataclass
class FaultLineSettings(PersonModel):
    """One fault-line experiment: a map, the person's model, algorithms and seeds."""

    algorithms: tuple[str, ...] = ALGORITHMS
    seeds: int = 10
    """seeds of mle, ed and bilevel"""
    thesis_seeds: int = 3
    """seeds of the (slow) thesis algorithms A.0 ... B.LQ (at most ``seeds``)"""
    prior_strength: float = CHAPTER4_PRIOR_STRENGTH
    """pseudo-counts of the Dirichlet prior; the stored Chapter 4 results (docs/neural_results) use this setting"""
    multi_start: bool = False
    """ED's alternative starts (EstimatorConfig.multi_start); off in the stored Chapter 4 results"""
    fault_lines: bool = True
    """also run the figure experiments (rho sweep, BR_theta alone) on seed 0"""
    rhos: tuple[float, ...] = (0.01, 0.1, 1.0, 10.0, 100.0)
    scale: float = 1.0
    """multiplies every step count of the thesis algorithms (0.05 for smoke tests)"""
    thesis_overrides: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> FaultLineSettings:
        """One ParameterError naming the first bad setting."""
        for a in self.algorithms:
            if a not in ALGORITHMS:
                raise ParameterError(f"unknown algorithm {a!r}; expected one of {', '.join(ALGORITHMS)}")
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise ParameterError(f"seeds must be an integer >= 1, got {self.seeds!r}")
        if not 0 < self.scale <= 10:
            raise ParameterError(f"scale must be in (0, 10], got {self.scale!r}")
        self.config()
        return self

    def config(self) -> EstimatorConfig:
        """Estimator settings shared by every algorithm."""
        return EstimatorConfig(
            beta=self.beta, gamma=self.gamma, backup=self.backup, prior_strength=self.prior_strength, multi_start=self.multi_start
        ).validate()

    def thesis_settings(self, algorithm: str, **extra: Any) -> ThesisSettings:
        """The algorithm's defaults with the step counts scaled."""
        base = algorithm_settings(algorithm, **(self.thesis_overrides | extra))
        keys = ("steps", "phase_steps", "mle_steps", "bellman_steps")
        return replace(
            base, **{k: max(2, int(getattr(base, k) * self.scale)) for k in keys}, log_every=max(1, int(base.log_every * self.scale))
        )


def make_monitor(true_probs: np.ndarray, prior_mean: np.ndarray, observed: np.ndarray) -> Any:
    """Metrics of a (K, 5, 5) estimate logged along the training curves."""

    def monitor(probs: np.ndarray) -> dict[str, float]:
        err = dynamics_error(probs, true_probs, observed)
        shift = prior_shift(probs, prior_mean, observed)
        out = {"dyn_err_observed": err["observed"], "dyn_err_unobserved": err["unobserved"], "prior_shift_unobserved": shift["unobserved"]}
        if np.any(observed) and np.any(~observed):
            out["tv_observed_unobserved"] = float(tv_distance(probs[observed].mean(axis=0), probs[~observed].mean(axis=0)).mean())
        moves = [a for a in range(5) if a != STAY]
        out["stay_mass"] = float(probs[:, moves, STAY].mean())
        return {k: float(v) for k, v in out.items() if v is not None}

    return monitor


def thin_curves(rows: list[dict[str, float]], n: int = 120) -> list[dict[str, float]]:
    """At most ``n`` evenly spaced curve rows (always the last), values to 5 significant digits."""
    if len(rows) > n:
        idx = np.unique(np.linspace(0, len(rows) - 1, n).round().astype(int))
        rows = [rows[i] for i in idx]
    return [{k: float(f"{v:.5g}") for k, v in r.items()} for r in rows]


@dataclass
class SeedContext:
    """A seed's map, truth and demonstrations."""

    seed: int
    tile_map: Any
    true_probs: np.ndarray
    truth: Any
    transitions: Any
    observed: np.ndarray
    prior_mean: np.ndarray
    rejected: int


def seed_context(settings: FaultLineSettings, seed: int) -> SeedContext:
    """Map and demonstrations of one seed, drawn exactly as the tabular experiments do."""
    scenario = settings.scenario(seed)
    tile_map, true_probs, sim = scenario.tile_map, scenario.true_probs, scenario.simulation
    problem = IRLDProblem.create(tile_map, settings.config())
    observed = SufficientStats.from_transitions(tile_map, sim.transitions).observed
    return SeedContext(
        seed, tile_map, true_probs, problem.solve(true_probs), sim.transitions, observed, problem.prior.mean, sim.rejected_episodes
    )


def fit_algorithm(settings: FaultLineSettings, ctx: SeedContext, algorithm: str, **thesis_extra: Any) -> tuple[dict[str, Any], Any]:
    """Fit one algorithm on one seed; return its run record and the Estimate."""
    config = settings.config().with_updates(seed=ctx.seed)
    problem = IRLDProblem.create(ctx.tile_map, config.with_updates(method=algorithm if algorithm in ("mle", "ed") else "neural"))
    if algorithm in ("mle", "ed"):
        estimator: Any = make_estimator(algorithm)
    elif algorithm == "bilevel":
        estimator = NeuralEstimator()
    else:
        estimator = ThesisEstimator(
            algorithm,
            settings.thesis_settings(algorithm, **thesis_extra),
            monitor=make_monitor(ctx.true_probs, ctx.prior_mean, ctx.observed),
        )
    estimate = estimator.fit(problem, ctx.transitions)
    rec = score(
        estimate, problem=problem, true_probs=ctx.true_probs, observed=ctx.observed, Q_true=ctx.truth.Q, pi_true=ctx.truth.pi, seed=ctx.seed
    )
    rec["method"] = algorithm
    rec["rejected_episodes"] = ctx.rejected
    if "curves" in estimate.extra:
        rec["curves"] = thin_curves(estimate.extra["curves"])
        rec["phases"] = [[int(s), str(label)] for s, label in estimate.extra["phases"]]
    return rec, estimate


def phase_of(step: float, phases: list[list[Any]]) -> str:
    """The phase label active at ``step``."""
    label = phases[0][1] if phases else ""
    for start, name in phases:
        if step >= start:
            label = name
    return str(label)


def measure_fault_lines(
    settings: FaultLineSettings, ctx: SeedContext, runs: list[dict[str, Any]], extra_runs: dict[str, Any]
) -> dict[str, Any]:
    """Numbers behind Fig. 4.1-4.4, 4.8, 4.9 from the seed-0 curves (see module docstring)."""
    out: dict[str, Any] = {}
    seed0 = {r["method"]: r for r in runs if r["seed"] == ctx.seed}
    if "rho_sweep" in extra_runs:
        sweep = extra_runs["rho_sweep"]
        out["fig4_1_rho_sweep"] = [
            {
                "rho": rho,
                "L_T": -r["log_likelihood_terms"]["transition"],
                "L_pi": -r["log_likelihood_terms"]["action"],
                "BR": r["log_likelihood_terms"]["bellman_residual"],
                "dyn_err": r["dynamics_error"],
                "q_error": r["q_error"],
            }
            for rho, r in sweep
        ]
        finals = np.array([[d["L_T"], d["L_pi"], d["BR"]] for d in out["fig4_1_rho_sweep"]])
        dominated = [bool(np.any(np.all(finals <= f, axis=1) & np.any(finals < f, axis=1))) for f in finals]
        out["fig4_1_distinct_minima"] = {
            "n_rho": len(sweep),
            "n_dominated": int(sum(dominated)),
            "spread_L_pi": float(np.ptp(finals[:, 1])),
            "spread_BR": float(np.ptp(finals[:, 2])),
            "spread_L_T": float(np.ptp(finals[:, 0])),
        }
    a0 = seed0.get("A.0")
    if a0 is not None:
        curves = a0["curves"]
        joint = [r for r in curves if phase_of(r["step"], a0["phases"]) == "A.0"] or curves
        ratio_first = joint[0]["losses/L_pi"] / max(joint[0]["losses/L_T_only"], 1e-12)
        peak = max(r["losses/L_pi"] for r in curves) / max(max(r["losses/L_T_only"] for r in curves), 1e-12)
        out["fig4_3_likelihood_scales"] = {
            "L_pi_over_L_T_at_start_of_joint_phase": ratio_first,
            "peak_L_pi_over_peak_L_T": peak,
            "beta": settings.beta,
            "reproduced_100x": bool(max(ratio_first, peak) >= 100),
        }
    b0 = seed0.get("B.0")
    if b0 is not None and "charts/tv_observed_unobserved" in b0["curves"][0]:
        changes: dict[str, list[float]] = {}
        rows = b0["curves"]
        for prev, cur in zip(rows, rows[1:]):
            label = phase_of(cur["step"], b0["phases"])
            changes.setdefault(label, []).append(cur["charts/tv_observed_unobserved"] - prev["charts/tv_observed_unobserved"])
        out["fig4_4_pull_together"] = {
            label: {"mean_change_per_log_step": float(np.mean(v)), "total_change": float(np.sum(v))} for label, v in changes.items()
        }
        lt = out["fig4_4_pull_together"].get("[L_T, BR_phi]")
        out["fig4_4_reproduced"] = bool(lt is not None and lt["total_change"] < 0)
    b1 = seed0.get("B.1")
    if b1 is not None:
        after_init = next((r for r in b1["curves"] if phase_of(r["step"], b1["phases"]) == "[L_pi]"), b1["curves"][0])
        end = b1["curves"][-1]
        key = "charts/prior_shift_unobserved"
        if key in end:
            out["fig4_8_unobserved_learning"] = {
                "map": settings.map,
                "prior_shift_unobserved_after_init": after_init[key],
                "prior_shift_unobserved_end": end[key],
                "dyn_err_unobserved_end": end.get("charts/dyn_err_unobserved"),
                "bilevel_prior_shift_unobserved": seed0.get("bilevel", {}).get("prior_shift", {}).get("unobserved"),
            }
    if "br_theta_only" in extra_runs:
        r = extra_runs["br_theta_only"]
        start = next((c for c in r["curves"] if phase_of(c["step"], r["phases"]) == "[BR_theta]"), r["curves"][0])
        out["fig4_9_stay_mass"] = {
            "before": start["charts/stay_mass"],
            "after": r["curves"][-1]["charts/stay_mass"],
            "true": float(ctx.true_probs[:, :4, STAY].mean()),
            "reproduced": bool(r["curves"][-1]["charts/stay_mass"] > start["charts/stay_mass"] + 0.1),
        }
    return out


def run_fault_lines(settings: FaultLineSettings, out: Path | None = None, *, progress: bool = True, figures: bool = True) -> dict[str, Any]:
    """Every algorithm on every seed, the figure experiments, results.json and PNGs."""
    settings.validate()
    torch.set_num_threads(1)
    runs: list[dict[str, Any]] = []
    extra_runs: dict[str, Any] = {}
    estimates0: dict[str, Any] = {}
    thesis = [a for a in settings.algorithms if a in THESIS_ALGORITHMS]
    n_fits = sum(settings.seeds if a not in THESIS_ALGORITHMS else min(settings.seeds, settings.thesis_seeds) for a in settings.algorithms)
    fig_runs = (len(settings.rhos) + 1) if settings.fault_lines else 0
    ctx0 = None
    with tqdm(total=n_fits + fig_runs, desc=f"fault-lines {settings.map}", disable=not progress, unit="fit") as bar:
        for seed in range(settings.seeds):
            ctx = seed_context(settings, seed)
            ctx0 = ctx0 or ctx
            for algorithm in settings.algorithms:
                if algorithm in thesis and seed >= settings.thesis_seeds:
                    continue
                rec, est = fit_algorithm(settings, ctx, algorithm)
                runs.append(rec)
                if seed == 0:
                    estimates0[algorithm] = est
                bar.update(1)
                bar.set_postfix(seed=seed, alg=algorithm, unobs=rec["dynamics_error"]["unobserved"])
            if out is not None:  # partial results survive an interrupted run
                out.mkdir(parents=True, exist_ok=True)
                (out / "results.partial.json").write_text(json.dumps({"settings": asdict(settings), "runs": runs}, separators=(",", ":")))
        assert ctx0 is not None
        if settings.fault_lines:
            sweep = []
            for rho in settings.rhos:
                rec, est = fit_algorithm(settings, ctx0, "A.0", rho=rho)
                sweep.append((rho, rec))
                estimates0[f"A.0 rho={rho:g}"] = est
                bar.update(1)
            extra_runs["rho_sweep"] = sweep
            rec, est = fit_algorithm(settings, ctx0, "BR_theta")
            extra_runs["br_theta_only"] = rec
            estimates0["BR_theta only"] = est
            bar.update(1)
    results: dict[str, Any] = {"code": code_stamp(), "settings": asdict(settings), "runs": runs, "summary": summarize(runs)}
    results["fault_lines"] = measure_fault_lines(settings, ctx0, runs, extra_runs)
    if "rho_sweep" in extra_runs:
        results["rho_sweep_runs"] = [dict(rec, rho=rho) for rho, rec in extra_runs["rho_sweep"]]
        results["br_theta_only_run"] = extra_runs["br_theta_only"]
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "results.json", results, compact=True)
        if figures:
            from .neural_plots import plot_all

            plot_all(results, ctx0, estimates0, out)
    return results


def format_table(results: dict[str, Any]) -> str:
    """Plain-text table: one row per algorithm (means over its seeds)."""

    def f(x: Any) -> str:
        return "   -  " if x is None else f"{x:6.3f}"

    s = results["settings"]
    lines = [
        f"map={s['map']}  seeds={s['seeds']} (thesis algorithms: {min(s['seeds'], s['thesis_seeds'])})  demos={s['demos']}",
        f"{'algorithm':<9} {'n':>3} {'dyn err obs':>11} {'dyn err unobs':>13} {'prior shift unobs':>17} {'Q error':>8} {'policy KL':>9} {'time s':>7}",
    ]
    for method, v in results["summary"].items():
        lines.append(
            f"{method:<9} {v['n_runs']:>3} {f(v['dynamics_error']['observed']):>11} {f(v['dynamics_error']['unobserved']):>13} {f(v['prior_shift']['unobserved']):>17} {f(v['q_error']):>8} {f(v['policy_kl']):>9} {v['wall_time_s']:7.2f}"
        )
    return "\n".join(lines)


def side_by_side(results_by_map: dict[str, dict[str, Any]]) -> str:
    """One markdown table: every algorithm (rows) on every map (column groups).

    Cells are ``mean (n seeds)`` of the unobserved dynamics TV error, the unobserved
    prior shift and the observed TV error.
    """
    maps = list(results_by_map)
    methods: list[str] = []
    for res in results_by_map.values():
        methods += [m for m in res["summary"] if m not in methods]

    def cell(v: Any) -> str:
        return "-" if v is None else f"{v:.3f}"

    head = (
        "| algorithm | "
        + " | ".join(f"{m}: n | {m}: unobs. TV | {m}: unobs. prior shift | {m}: obs. TV | {m}: Q err | {m}: s/fit" for m in maps)
        + " |"
    )
    rule = "|---|" + "---|" * (6 * len(maps))
    rows = [head, rule]
    for method in methods:
        cells = []
        for m in maps:
            s = results_by_map[m]["summary"].get(method)
            if s is None:
                cells += ["-"] * 6
                continue
            cells += [
                str(s["n_runs"]),
                cell(s["dynamics_error"]["unobserved"]),
                cell(s["prior_shift"]["unobserved"]),
                cell(s["dynamics_error"]["observed"]),
                cell(s["q_error"]),
                f"{s['wall_time_s']:.1f}",
            ]
        rows.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(rows)
