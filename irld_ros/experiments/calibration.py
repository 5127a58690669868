"""Can a planner trust the flags and intervals?  A calibration study on generated people.

A generated family of scenarios (:func:`calibration_scenario`) covers what the built-in
maps do not: 3-4 tile types, a partially capable type that the person avoids (``mud``:
the intended move happens with 0.3), a type that no route needs (``stairs``), a
surface that slips a lot (``ice``), sometimes a "bad side" on land (one move that
fails half the time), people with beta in {1, 2, 5, 10} and gamma in {0.8, 0.9, 0.95},
maps with and without wrap-around, several sizes.  Each seed is fitted by every
*variant* of the estimator:

- ``ed``: the defaults, as a user without knowledge of the person runs them (beta
  estimated from 5, gamma estimated from 0.9, partial pooling of the moves, ``identifiable_std``);
- ``ed-thesis``: the thesis's settings (beta 5 and gamma 0.9 given, no pooling);
- ``ed-unpooled``: the defaults without partial pooling (``pooling_strength`` 0);
- ``ed-oracle``: the defaults told the person's true beta and gamma (the correctly
  specified fit).

and every (tile type, action) pair is scored against the truth
(:func:`score_pairs`).  A pair's *class* is ``taken`` (its tile type is in the data and
the person pressed that action there), ``untaken`` (tile type in the data, action never
pressed on it), ``avoided`` (tile type never entered, in the map's ``avoid`` list) or
``unneeded`` (never entered, not avoided: no route needs it).  The summary
(:func:`summarize`) reports per variant

- the identified share of pairs and the **false-identifiable rate**: pairs flagged
  identifiable whose TV error exceeds :data:`FALSE_IDENTIFIABLE_TV` (of all pairs);
- the **coverage** of the Laplace intervals
  (:meth:`~irld_ros.core.estimators.base.Estimate.interval`): the share of the true
  probabilities of the identified pairs inside the interval of each nominal level q (0.9
  is the headline; all levels make the reliability diagram);
- the mean TV error per class, and the MLE's on the untaken pairs (the "no free lunch"
  baseline: the MLE leaves an untaken action at its prior);
- the relative error of the estimated beta.

Validation seeds (:data:`VALIDATION_FIRST_SEED` ...) are for choosing; test seeds
(:data:`TEST_FIRST_SEED` ...) are only for reporting, as in the prior study.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import EstimatorConfig
from ..core.demos import Simulation, Transitions, simulate_demos
from ..core.dynamics import slip_table, stuck_table, true_dynamics
from ..core.errors import IRLDError, ParameterError
from ..core.estimators import Estimate, IRLDProblem, make_estimator
from ..core.estimators.uncertainty import identifiability, rule_std
from ..core.gridworld import N_ACTIONS, STAY, TileMap
from ..core.json_file import write_json
from ..core.maps.checks import build_map
from ..core.metrics import tv_distance
from ..node.capability import intended_move_probability, tile_capability
from .provenance import code_stamp
from .tracker_inputs import TrackerInput, fit_input, fit_with_goals

VARIANTS = ("ed", "ed-thesis", "ed-unpooled", "ed-oracle")
"""Estimator variants of the study (module docstring)."""
CLASSES = ("taken", "untaken", "avoided", "unneeded")
"""Classes of (tile type, action) pairs (module docstring)."""
FALSE_IDENTIFIABLE_TV = 0.2
"""A pair flagged identifiable is a false claim when its TV error exceeds this."""
CAPABILITY_TOLERANCE = 20
"""A published capability value (0-100) off the true one by more than this is wrong."""
LEVELS = (0.5, 0.68, 0.8, 0.9, 0.95, 0.99)
"""Nominal interval levels of the reliability diagram."""
HEADLINE_LEVEL = 0.9
VALIDATION_FIRST_SEED = 3000
TEST_FIRST_SEED = 5000
PERSON_BETAS = (1.0, 2.0, 5.0, 10.0)
PERSON_GAMMAS = (0.8, 0.9, 0.95)
SIZES = ((6, 7), (7, 9), (9, 11))
QUICK_SIZES = ((5, 6), (6, 6))
MUD_MOVE = 0.3
"""P(intended move) on mud, the partially capable type the person avoids (the rest stays)."""
MAX_DRAWS = 30
"""Scenario draws per seed before giving up (a draw fails when the person cannot avoid what it must)."""
MAX_REJECTIONS = 400
"""Redrawn episodes per scenario draw before the draw is given up."""


@dataclass
class CalibrationSettings:
    """Which seeds, which variants, how much data per seed."""

    validation_seeds: int = 20
    test_seeds: int = 20
    variants: tuple[str, ...] = VARIANTS
    demos: int = 30
    length: int = 15
    quick: bool = False
    inputs: tuple[str, ...] = ("exact",)

    def validate(self) -> CalibrationSettings:
        """Check the settings; one ParameterError naming the first bad one."""
        for name in ("validation_seeds", "test_seeds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ParameterError(f"{name.replace('_', ' ')} must be an integer >= 0, got {value!r}")
        if self.validation_seeds + self.test_seeds == 0:
            raise ParameterError("give at least one validation or test seed")
        for name in ("demos", "length"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ParameterError(f"{name} must be an integer >= 1, got {value!r}")
        if not self.variants:
            raise ParameterError(f"give at least one variant of {', '.join(VARIANTS)}")
        for v in self.variants:
            if v not in VARIANTS:
                raise ParameterError(f"variant must be one of {', '.join(VARIANTS)}, got {v!r}")
        for name in self.inputs:
            TrackerInput.parse(name)
        return self

    def fit_keys(self) -> list[str]:
        """The fits of a seed: every variant on exact input, and the defaults (``ed``) on
        each other input class as ``ed:<input>``."""
        keys = list(self.variants) if "exact" in self.inputs else []
        return keys + [input_key(name) for name in self.inputs if name != "exact"]

    def splits(self) -> dict[str, list[int]]:
        """Seeds of each split: validation (for choosing) and test (for reporting)."""
        return {
            "validation": list(range(VALIDATION_FIRST_SEED, VALIDATION_FIRST_SEED + self.validation_seeds)),
            "test": list(range(TEST_FIRST_SEED, TEST_FIRST_SEED + self.test_seeds)),
        }


@dataclass
class CalibrationScenario:
    """One generated person: map, true dynamics, the person's beta and gamma, the data."""

    tile_map: TileMap
    true_probs: np.ndarray
    beta: float
    gamma: float
    simulation: Simulation
    description: str


def partial_table(move: float) -> np.ndarray:
    """Every move happens with ``move``, else the person stays; stay stays."""
    table = np.zeros((N_ACTIONS, N_ACTIONS))
    for a in range(4):
        table[a, a] = move
        table[a, STAY] = 1.0 - move
    table[STAY, STAY] = 1.0
    return table


def _blob(rng: np.random.Generator, tiles: np.ndarray, value: int, cells: int) -> None:
    """Paint a random connected blob of about ``cells`` cells with tile index ``value`` (in place)."""
    H, W = tiles.shape
    r, c = int(rng.integers(H)), int(rng.integers(W))
    for _ in range(cells):
        tiles[r, c] = value
        dr, dc = ((-1, 0), (0, 1), (1, 0), (0, -1))[int(rng.integers(4))]
        r, c = min(max(r + dr, 0), H - 1), min(max(c + dc, 0), W - 1)


def draw_map(rng: np.random.Generator, *, quick: bool) -> tuple[TileMap, np.ndarray, str]:
    """One map of the family, its true dynamics (K, 5, 5) and a description."""
    H, W = (QUICK_SIZES if quick else SIZES)[int(rng.integers(len(QUICK_SIZES if quick else SIZES)))]
    wrap = bool(rng.integers(2))
    extras = [name for name in ("mud", "stairs", "ice") if rng.random() < 0.6][: 2 if rng.random() < 0.5 else 1]
    if not extras:
        extras = ["mud"]
    names = ["land", "pit", *extras]
    tiles = np.zeros((H, W), dtype=np.int64)
    n = H * W
    _blob(rng, tiles, 1, max(2, n // 10))
    for k, _ in enumerate(extras, start=2):
        _blob(rng, tiles, k, max(2, n // 8))
    land = np.flatnonzero(tiles.reshape(-1) == 0)
    if land.size < 4:
        raise IRLDError("too little land")
    picks = rng.choice(land, size=min(land.size, 6), replace=False)
    rewards = np.zeros((H, W))
    rewards[divmod(int(picks[0]), W)] = 10.0
    starts = np.stack(np.divmod(picks[1:].astype(np.int64), W), axis=1)
    land_table = slip_table(float(rng.choice([0.1, 0.2, 0.3])))
    bad_side = rng.random() < 0.3
    if bad_side:
        a = int(rng.integers(4))
        land_table[a] = 0.0
        land_table[a, a] = 0.5
        land_table[a, STAY] = 0.5
    tables = {"land": land_table, "pit": stuck_table(), "mud": partial_table(MUD_MOVE), "stairs": slip_table(0.4), "ice": slip_table(0.5)}
    spec = {name: {"table": tables[name].tolist()} for name in names}
    avoid = [name for name in names if name in ("pit", "mud")]
    tile_map = build_map(tiles, names, rewards, starts=starts, wrap=wrap, dynamics_spec=spec, name="calibration")
    tile_map = replace(tile_map, avoid=tuple(avoid))
    description = f"{H}x{W} {'wrap' if wrap else 'walls'} {'+'.join(names)}{' bad-side' if bad_side else ''}"
    return tile_map, true_dynamics(tile_map), description


def rejected_tile_types(tile_map: TileMap, true_probs: np.ndarray) -> tuple[str, ...]:
    """The avoided tile types whose episodes the simulator redraws: the stuck ones (a pit,
    as the thesis's demonstrations never enter one).  A partially passable type the person
    avoids (mud) is avoided by the person's own policy, never by discarding the episodes that
    enter it: discarded episodes would make the data show stronger avoidance than the true
    dynamics explain, and the truth the flags are scored against would not be the data's."""
    stuck = np.all(np.isclose(np.asarray(true_probs)[:, :, STAY], 1.0), axis=1)
    return tuple(n for n in (tile_map.avoid or ()) if stuck[tile_map.tile_names.index(n)])


def calibration_scenario(seed: int, *, demos: int, length: int, quick: bool = False) -> CalibrationScenario:
    """The generated scenario of one seed (``np.random.default_rng(seed)``; draws that fail are redrawn)."""
    rng = np.random.default_rng(seed)
    for _ in range(MAX_DRAWS):
        try:
            tile_map, true_probs, description = draw_map(rng, quick=quick)
            beta = float(rng.choice(PERSON_BETAS))
            gamma = float(rng.choice(PERSON_GAMMAS))
            simulation = simulate_demos(
                tile_map,
                true_probs,
                beta=beta,
                gamma=gamma,
                n_demos=demos,
                length=length,
                rng=rng,
                reject_tile_types=rejected_tile_types(tile_map, true_probs),
                max_rejections=MAX_REJECTIONS,
            )
        except IRLDError:
            continue
        return CalibrationScenario(tile_map, true_probs, beta, gamma, simulation, f"{description} beta={beta:g} gamma={gamma:g}")
    raise ParameterError(f"no calibration scenario for seed {seed} in {MAX_DRAWS} draws")


def variant_config(variant: str, scenario: CalibrationScenario) -> EstimatorConfig:
    """The estimator settings of a variant (module docstring)."""
    if variant == "ed":
        return EstimatorConfig()
    if variant == "ed-thesis":
        return EstimatorConfig(estimate_beta=False, estimate_gamma=False, pooling_strength=0.0)
    if variant == "ed-unpooled":
        return EstimatorConfig(pooling_strength=0.0)
    if variant == "ed-oracle":
        return EstimatorConfig(beta=scenario.beta, gamma=scenario.gamma, estimate_beta=False, estimate_gamma=False)
    raise ParameterError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")


def input_key(name: str) -> str:
    """The key of the defaults' fit of input class ``name`` in a seed's fits."""
    return f"ed:{name}"


def pair_classes(scenario: CalibrationScenario, data: Transitions | None = None) -> np.ndarray:
    """Class (index into :data:`CLASSES`) of every (tile type, action) in ``data`` (default
    the scenario's demonstrations); (K, A)."""
    tm = scenario.tile_map
    data = scenario.simulation.transitions if data is None else data
    K = tm.n_tile_types
    taken = np.zeros((K, N_ACTIONS))
    np.add.at(taken, (tm.tile_of_state[data.s], data.a), data.weight)
    observed = taken.sum(axis=1) > 0
    avoided = np.array([name in (tm.avoid or ()) for name in tm.tile_names])
    cls = np.where(observed[:, None], np.where(taken > 0, 0, 1), np.where(avoided[:, None], 2, 3))
    return np.asarray(cls, dtype=np.int64)


def score_pairs(estimate: Estimate, scenario: CalibrationScenario, classes: np.ndarray) -> dict[str, Any]:
    """Per-(tile type, action) arrays of one fit: the information share, the largest
    outcome std (what the identifiability rule reads), the flag the fit reported, the TV
    error, and for each nominal level whether each true probability lies inside its
    interval (K, A, O)."""
    tv = tv_distance(estimate.probs, scenario.true_probs)
    std = np.asarray(estimate.prob_std, dtype=np.float64)
    K = scenario.tile_map.n_tile_types
    true_capability = np.rint(100.0 * (1.0 - intended_move_probability(scenario.true_probs)))
    cells = np.bincount(scenario.tile_map.tile_of_state, minlength=K)
    inside = {}
    for q in LEVELS:
        lower, upper = estimate.interval(q)
        truth = scenario.true_probs
        inside[str(q)] = (np.isfinite(lower) & (lower - 1e-9 <= truth) & (truth <= upper + 1e-9)).tolist()
    return {
        "identifiable": np.asarray(estimate.action_identifiable, dtype=bool).tolist(),
        "ambiguity_gap": estimate.extra.get("ambiguity_gap") or np.zeros(tv.shape).tolist(),
        "withheld": withheld_pairs(estimate, tv.shape).tolist(),
        "share": np.nan_to_num(np.asarray(estimate.action_information_share, dtype=np.float64), nan=-1.0).tolist(),
        "max_std": rule_std(std, "all").clip(max=1e3).tolist(),
        "intended_std": rule_std(std, "intended").clip(max=1e3).tolist(),
        "tv": tv.tolist(),
        "capability": tile_capability(estimate, K).tolist(),
        "true_capability": true_capability.tolist(),
        "cells": cells.tolist(),
        "classes": classes.tolist(),
        "inside": inside,
        "beta": estimate.beta,
        "beta_std": estimate.beta_std if np.isfinite(estimate.beta_std) else None,
        "gamma": estimate.gamma if np.isfinite(estimate.gamma) else None,
        "gamma_std": estimate.gamma_std if np.isfinite(estimate.gamma_std) else None,
        "wall_time_s": estimate.wall_time_s,
    }


def study_seed(settings: CalibrationSettings, seed: int) -> dict[str, Any]:
    """Fit every variant and the MLE on one seed and score them."""
    scenario = calibration_scenario(seed, demos=settings.demos, length=settings.length, quick=settings.quick)
    data = scenario.simulation.transitions
    classes = pair_classes(scenario)
    mle = make_estimator("mle").fit(IRLDProblem.create(scenario.tile_map, EstimatorConfig(method="mle")), data)
    fits = {}
    if "exact" in settings.inputs:
        for variant in settings.variants:
            config = variant_config(variant, scenario)
            fits[variant] = score_pairs(fit_input(scenario.tile_map, config, data, "exact", seed), scenario, classes)
    for name in settings.inputs:
        config = variant_config("ed", scenario)
        if TrackerInput.parse(name).goals:
            estimate, own = fit_with_goals(
                scenario.tile_map,
                config,
                scenario.true_probs,
                TrackerInput.parse(name),
                seed,
                person=(scenario.beta, scenario.gamma),
                demos=settings.demos,
                length=settings.length,
                reject=rejected_tile_types(scenario.tile_map, scenario.true_probs),
            )
            fits[input_key(name)] = score_pairs(estimate, scenario, pair_classes(scenario, own))
        elif name != "exact":
            recorded = (scenario.true_probs, scenario.simulation)
            fits[input_key(name)] = score_pairs(
                fit_input(scenario.tile_map, config, data, name, seed, simulation=recorded), scenario, classes
            )
    return {
        "seed": seed,
        "scenario": scenario.description,
        "tile_names": list(scenario.tile_map.tile_names),
        "person_beta": scenario.beta,
        "person_gamma": scenario.gamma,
        "rejected_episodes": scenario.simulation.rejected_episodes,
        "mle_tv": tv_distance(mle.probs, scenario.true_probs).tolist(),
        "fits": fits,
    }


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def withheld_pairs(estimate: Estimate, shape: tuple[int, ...]) -> np.ndarray:
    """(K, A) bool: the pairs a fit's likelihood-ratio checks at 0 and 1 did not claim (J's,
    ``extra["boundary_withheld"]``, and the pose evidence's, ``extra["evidence_withheld"]``)."""
    out = np.zeros(shape, dtype=bool)
    for key in ("boundary_withheld", "evidence_withheld"):
        found = estimate.extra.get(key)
        if found is not None and np.shape(found) == shape:
            out |= np.asarray(found, dtype=bool)
    return out


def flags_at(fit: dict[str, Any], std_limit: float) -> np.ndarray:
    """(K, A) identifiable flags of a scored fit under ``identifiable_std = std_limit``,
    by the one rule (:func:`~irld_ros.core.estimators.uncertainty.identifiability`) at
    the default ``identifiable_share`` and ``identifiable_outcomes``, its ambiguity clause
    included (the other starts' optima further than ``2 * std_limit``,
    :func:`~irld_ros.core.estimators.uncertainty.ambiguous_pairs`).  At the fit's own limit
    these are the flags it published (a test holds it to that).  The pairs its checks at 0
    and 1 withheld stay withheld (those checks probe ``2 * identifiable_std`` of the fit's
    own limit, so at another limit this is an approximation)."""
    c = EstimatorConfig()
    share = np.asarray(fit["share"], dtype=np.float64)
    share = np.where(share < 0, np.nan, share)
    limited = np.asarray(fit["max_std" if c.identifiable_outcomes == "all" else "intended_std"], dtype=np.float64)
    ambiguous = np.asarray(fit["ambiguity_gap"], dtype=np.float64) > 2.0 * std_limit if std_limit < 1.0 else None
    flags = identifiability(share, c.identifiable_share, limited_std=limited, std_limit=std_limit, ambiguous=ambiguous).actions
    return flags & ~np.asarray(fit.get("withheld", np.zeros(flags.shape)), dtype=bool)


def summarize(runs: list[dict[str, Any]], variant: str, std_limit: float | None = None) -> dict[str, Any]:
    """The module docstring's numbers for one variant over ``runs``: with ``std_limit`` None
    the flags each fit published; else its pairs flagged by the one rule with
    ``identifiable_std = std_limit`` (:func:`flags_at`, for choosing the limit)."""
    published = std_limit is None  # the flags each fit published, not re-derived
    std_limit = EstimatorConfig().identifiable_std if std_limit is None else std_limit
    ident, tv, cls, mle_tv = [], [], [], []
    inside: dict[str, list[bool]] = {str(q): [] for q in LEVELS}
    beta_rel = []
    wrong_people, published_cells, wrong_cells = 0, 0, 0
    for r in runs:
        fit = r["fits"][variant]
        flags = np.asarray(fit["identifiable"], dtype=bool) if published else flags_at(fit, std_limit)
        wrong_people += bool(np.any(flags & (np.asarray(fit["tv"]) > FALSE_IDENTIFIABLE_TV)))
        if published and "capability" in fit:
            capability, cells = np.asarray(fit["capability"]), np.asarray(fit["cells"])
            shown = capability >= 0
            published_cells += int(cells[shown].sum())
            wrong_cells += int(cells[shown & (np.abs(capability - np.asarray(fit["true_capability"])) > CAPABILITY_TOLERANCE)].sum())
        ident.append(np.ravel(flags))
        tv.append(np.ravel(fit["tv"]))
        cls.append(np.ravel(fit["classes"]))
        mle_tv.append(np.ravel(r["mle_tv"]))
        for q in inside:
            inside[q] += np.asarray(fit["inside"][q], dtype=bool)[flags].reshape(-1).tolist()
        beta_rel.append(abs(fit["beta"] - r["person_beta"]) / r["person_beta"])
    if not runs:
        return {}
    I, E, C, M = (np.concatenate(x) for x in (ident, tv, cls, mle_tv))
    I = I.astype(bool)
    false = I & (E > FALSE_IDENTIFIABLE_TV)
    by_class: dict[str, Any] = {}
    for c, name in enumerate(CLASSES):
        sel = C == c
        by_class[name] = {
            "pairs": int(sel.sum()),
            "identified": int((I & sel).sum()),
            "false_identifiable": int((false & sel).sum()),
            "mean_error": _mean(E[sel].tolist()),
            "mean_error_identified": _mean(E[sel & I].tolist()),
        }
    untaken = C == CLASSES.index("untaken")
    return {
        "std_limit": std_limit,
        "pairs": int(I.size),
        "identified_share": float(I.mean()),
        "false_identifiable_rate": float(false.mean()),
        "false_identifiable_share_of_identified": float(false.sum() / max(I.sum(), 1)),
        "people": len(runs),
        "people_with_false_claim": wrong_people / len(runs),
        "capability_cells_published": published_cells if published else None,
        "capability_off_share": wrong_cells / published_cells if published and published_cells else None,
        "coverage": {q: (float(np.mean(v)) if v else None) for q, v in inside.items()},
        "classes": by_class,
        "untaken_error": _mean(E[untaken].tolist()),
        "untaken_error_mle": _mean(M[untaken].tolist()),
        "avoided_error": _mean(E[(C == CLASSES.index("avoided"))].tolist()),
        "beta_relative_error_median": float(np.median(beta_rel)),
        "beta_relative_error_mean": float(np.mean(beta_rel)),
        "mean_wall_time_s": float(np.mean([r["fits"][variant]["wall_time_s"] for r in runs])),
    }


STD_LIMITS = (1.0, 0.3, 0.2, 0.15, 0.1, 0.07, 0.05)
"""Candidate ``identifiable_std`` limits scored on the validation seeds (1 = no limit)."""
TARGET_FALSE_RATE = 0.02
"""The chosen limit is the loosest whose validation false-identifiable rate is at most this."""


def choose_std_limit(runs: list[dict[str, Any]], variant: str) -> dict[str, Any]:
    """Score every :data:`STD_LIMITS` on ``runs`` (validation) and choose the loosest with a
    false-identifiable rate of at most :data:`TARGET_FALSE_RATE` (the tightest if none)."""
    sweep = {str(limit): summarize(runs, variant, limit) for limit in STD_LIMITS}
    ok = [limit for limit in STD_LIMITS if sweep[str(limit)]["false_identifiable_rate"] <= TARGET_FALSE_RATE]
    chosen = ok[0] if ok else STD_LIMITS[-1]
    return {
        "chosen": chosen,
        "sweep": {
            k: {"identified_share": v["identified_share"], "false_identifiable_rate": v["false_identifiable_rate"]}
            for k, v in sweep.items()
        },
    }


def run_calibration(
    settings: CalibrationSettings,
    out: Path | None = None,
    *,
    progress: bool = True,
    figures: bool = True,
    scheduler: str | None = None,
    workers: int | None = 0,
) -> dict[str, Any]:
    """Every split's seeds; results.json and reliability.png to ``out``.

    The seeds run on :func:`~irld_ros.experiments.fleet.fleet_map` (``scheduler``,
    ``workers``; the default 0 = in this process); a failed seed is named after the others finish.

    Each split is summarised with the configured flags (the default ``identifiable_std``)
    and, where there are validation seeds, with the limit chosen on them
    (:func:`choose_std_limit`, rows ``<variant>@std<limit>``): the test split's numbers
    for that row are the held-out measure of the chosen rule.
    """
    settings.validate()
    results: dict[str, Any] = {"code": code_stamp(), "settings": asdict(settings), "splits": {}}
    from functools import partial

    from .fleet import fleet_map

    splits = settings.splits()
    label = lambda seed: f"seed {seed}"  # noqa: E731
    fleet = fleet_map(
        partial(study_seed, settings),
        [s for seeds in splits.values() for s in seeds],
        scheduler=scheduler,
        workers=workers,
        progress=progress,
        desc="calibration",
        label=label,
    )
    runs = iter(fleet.values(label=label))
    runs_of = {split: [next(runs) for _ in seeds] for split, seeds in splits.items()}
    exact = settings.variants if "exact" in settings.inputs else ()
    chosen = {v: choose_std_limit(runs_of["validation"], v) for v in exact} if runs_of["validation"] else {}
    results["std_limit"] = chosen
    for split, runs in runs_of.items():
        summary: dict[str, Any] = {}
        for v in settings.fit_keys() if runs else ():
            summary[v] = summarize(runs, v)
            if v in chosen and chosen[v]["chosen"] != EstimatorConfig().identifiable_std:
                summary[f"{v}@std{chosen[v]['chosen']:g}"] = summarize(runs, v, chosen[v]["chosen"])
        results["splits"][split] = {"seeds": settings.splits()[split], "runs": runs, "summary": summary}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "results.json", results)
        if figures:
            plot_reliability(results, out / "reliability.png")
    return results


def plot_reliability(results: dict[str, Any], path: Path) -> None:
    """Reliability diagram (empirical vs nominal coverage of the intervals of identified
    probabilities) and the false-identifiable rate per class, one line / bar per variant,
    on the test split (the validation split where there are no test seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    split = "test" if results["splits"]["test"]["summary"] else "validation"
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax.plot([0, 1], [0, 1], "k:", lw=1, label="calibrated")
    bars = []
    for variant, s in results["splits"][split]["summary"].items():
        levels = [float(q) for q in s["coverage"]]
        values = [np.nan if v is None else v for v in s["coverage"].values()]
        ax.plot(levels, values, "o-" if "@" in variant else "s--", label=variant)
        bars.append((variant, [s["classes"][c]["false_identifiable"] / max(s["pairs"], 1) for c in CLASSES]))
    ax.set_xlabel("nominal level of the Laplace interval")
    ax.set_ylabel("share of true probabilities inside")
    ax.set_title(f"reliability of the intervals (identified pairs, {split} seeds)", fontsize=9)
    ax.legend(fontsize=7)
    bottom = np.zeros(len(bars))
    for c, name in enumerate(CLASSES):
        heights = np.array([b[1][c] for b in bars])
        bx.bar(range(len(bars)), heights, bottom=bottom, label=name)
        bottom += heights
    bx.axhline(0.02, color="k", ls=":", lw=1, label="2 % target")
    bx.set_xticks(range(len(bars)), [b[0] for b in bars], fontsize=7, rotation=30, ha="right")
    bx.set_ylabel(f"share of pairs identifiable with TV > {FALSE_IDENTIFIABLE_TV}")
    bx.set_title(f"false-identifiable rate by class ({split} seeds)", fontsize=9)
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_table(results: dict[str, Any]) -> str:
    """One row per (split, variant): the numbers of :func:`summarize`."""

    def f(x: float | None, w: int = 6) -> str:
        return f"{'-':>{w}}" if x is None else f"{x:{w}.3f}"

    head = (
        f"{'split':<10} {'variant':<24} {'pairs':>5} {'ident':>6} {'false':>6} {'f/flag':>6} {'people':>6} {'cap>20':>6} {'cov90':>6} "
        + " ".join(f"{'err ' + c[:6]:>11}" for c in CLASSES)
        + f" {'untaken MLE':>11} {'beta rel':>8} {'fit s':>6}"
    )
    lines = [head]
    for split, part in results["splits"].items():
        for variant, s in part["summary"].items():
            if not s:
                continue
            errors = " ".join(f"{f(s['classes'][c]['mean_error'], 11)}" for c in CLASSES)
            lines.append(
                f"{split:<10} {variant:<24} {s['pairs']:5d} {s['identified_share']:6.3f} {s['false_identifiable_rate']:6.3f} "
                f"{s['false_identifiable_share_of_identified']:6.3f} {s['people_with_false_claim']:6.3f} {f(s['capability_off_share'])} "
                f"{f(s['coverage'][str(HEADLINE_LEVEL)])} {errors} {f(s['untaken_error_mle'], 11)} "
                f"{s['beta_relative_error_median']:8.3f} {s['mean_wall_time_s']:6.2f}"
            )
    lines.append(
        f"ident = identified share of (tile type, action) pairs; false = identifiable with TV > {FALSE_IDENTIFIABLE_TV} (share of all pairs; "
        "f/flag: of the flagged pairs); people = share of people with at least one such claim; "
        f"cap>20 = published capability cells off by more than {CAPABILITY_TOLERANCE}; "
        f"cov90 = true probabilities of identified pairs inside the 90 % interval; err = mean TV per class ({', '.join(CLASSES)}); "
        "beta rel = median |beta_hat - beta| / beta"
    )
    for variant, choice in results.get("std_limit", {}).items():
        sweep = ", ".join(f"{k}: {v['identified_share']:.2f}/{v['false_identifiable_rate']:.3f}" for k, v in choice["sweep"].items())
        lines.append(f"{variant}: identifiable_std chosen on validation = {choice['chosen']:g}  (limit: identified/false {sweep})")
    return "\n".join(lines)
