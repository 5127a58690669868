"""The calibration harness's population mode: does a site's population prior help a typical
person without misleading an atypical one?

A *site* is a map and a population of people around a typical person
(:func:`typical_tables`): land slips 0.1-0.3, the pit is stuck, mud lets 0.2-0.4 of the
intended moves happen, stairs slip 0.35-0.45, ice 0.45-0.55 (each person drawn
uniformly), beta in {2, 5, 10}, gamma 0.9.  An *atypical* person differs on one tile type
(:func:`atypical_tables`): they cannot use the stairs most people use (stairs stuck), or,
on a map without stairs, they can cross what most avoid (the pit passable as land with
slip 0.2).  Per site:

1. ``fit_people`` typical people are fitted (the default estimator, ``fit_episodes``
   episodes each) and the population is fitted from their identified pairs
   (:func:`~irld_ros.core.population.fit_population`): what a site would hold.
2. ``typical`` and ``atypical`` other people are fitted at every number of episodes of
   ``episode_counts`` (the first n of one draw of episodes), with the flat prior and with
   the population prior (:func:`~irld_ros.core.population.with_population` of the same
   flat fit) at each claim probability of :data:`CLAIM_PROBABILITIES` (the default, 0.95,
   is the prior's; 0.9 is reported beside it, not chosen).

Scores: for a typical person, the first n at which every stuck tile type and at least one
partially capable one (the true intended-move probability in (0, 1)) are *identified
correctly*: the tile type flagged and its published capability within
:data:`~irld_ros.experiments.calibration.CAPABILITY_TOLERANCE` of the truth.  For an
atypical person, on the atypical tile type at each n: the false-identifiable pairs (flagged
with TV error > :data:`~irld_ros.experiments.calibration.FALSE_IDENTIFIABLE_TV`, of its 5)
and the capability error (|published - true|, 0-100, where published) and the TV error.

Sites: the designed map and the first harness maps
(:func:`~irld_ros.experiments.calibration.draw_map`) of the calibration test seeds on which a
probe typical person is identified correctly with the flat prior at ``max_episodes``
(:func:`attainable`: on most harness maps an avoided type far from every route is never
identified, by either prior, and "how much sooner" has no answer there); people of a site
are seeded from the site's seed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import EstimatorConfig
from ..core.demos import Transitions, simulate_demos
from ..core.dynamics import slip_table, stuck_table
from ..core.errors import IRLDError, ParameterError
from ..core.fit import fit_dynamics
from ..core.gridworld import STAY, TileMap
from ..core.json_file import write_json
from ..core.maps.thesis import designed_map
from ..core.metrics import tv_distance
from ..core.population import CLAIM_PROBABILITY, PersonSummary, PopulationModel, fit_population, row_posteriors, with_population
from ..node.capability import intended_move_probability, tile_capability
from .calibration import CAPABILITY_TOLERANCE, FALSE_IDENTIFIABLE_TV, TEST_FIRST_SEED, draw_map, partial_table, rejected_tile_types
from .provenance import code_stamp

CLAIM_PROBABILITIES = (CLAIM_PROBABILITY, 0.9)
"""The population part's posterior probability a row needs (the default first), each scored."""
BETAS = (2.0, 5.0, 10.0)
GAMMA = 0.9
LENGTH = 15
ATYPICAL_PIT_SLIP = 0.2


@dataclass
class SiteSettings:
    """How many people, how much data, which sites."""

    fit_people: int = 12
    fit_episodes: int = 30
    typical: int = 3
    atypical: int = 3
    max_episodes: int = 50
    episode_counts: tuple[int, ...] = tuple(range(1, 51))
    harness_maps: int = 2
    first_seed: int = TEST_FIRST_SEED

    def validate(self) -> SiteSettings:
        """ParameterError naming the first bad setting."""
        for name in ("fit_people", "fit_episodes", "max_episodes"):
            if getattr(self, name) < 1:
                raise ParameterError(f"{name.replace('_', ' ')} must be >= 1")
        if not self.episode_counts or min(self.episode_counts) < 1 or max(self.episode_counts) > self.max_episodes:
            raise ParameterError(f"episode counts must lie in 1..{self.max_episodes}")
        return self


PROBE_SEED = 424_242
"""Seed offset of the probe person of :func:`attainable`."""
MAX_MAP_SEEDS = 60


def attainable(tile_map: TileMap, seed: int, episodes: int) -> bool:
    """Whether a probe typical person (seeded apart from every studied one) fitted with the
    flat prior on ``episodes`` episodes is identified correctly (module docstring): a map
    where even that fails cannot show how much sooner the population prior gets there."""
    probe = evaluate_person((tile_map, PROBE_SEED + seed, "typical", "", PopulationModel(0, {}), (episodes,), episodes))
    return bool(probe["rows"][0]["flat"]["success"])


def site_maps(settings: SiteSettings) -> list[tuple[str, int, TileMap]]:
    """(name, seed, map): the designed map, then the first ``harness_maps`` harness maps of
    the seeds from ``first_seed`` on that are :func:`attainable` at ``max_episodes``."""
    sites: list[tuple[str, int, TileMap]] = [("designed", settings.first_seed, designed_map())]
    for seed in range(settings.first_seed, settings.first_seed + MAX_MAP_SEEDS):
        if len(sites) == 1 + settings.harness_maps:
            break
        try:
            tile_map, _, description = draw_map(np.random.default_rng(seed), quick=False)
        except IRLDError:
            continue
        if attainable(tile_map, seed, settings.max_episodes):
            sites.append((f"harness seed {seed} ({description})", seed, tile_map))
    return sites


def typical_tables(tile_map: TileMap, rng: np.random.Generator) -> np.ndarray:
    """True dynamics (K, 5, 5) of one typical person of the site (module docstring)."""
    draw = {
        "land": lambda: slip_table(float(rng.uniform(0.1, 0.3))),
        "pit": stuck_table,
        "mud": lambda: partial_table(float(rng.uniform(0.2, 0.4))),
        "stairs": lambda: slip_table(float(rng.uniform(0.35, 0.45))),
        "ice": lambda: slip_table(float(rng.uniform(0.45, 0.55))),
    }
    return np.stack([draw[name]() for name in tile_map.tile_names])


def atypical_tile(tile_map: TileMap, model: PopulationModel) -> str:
    """The tile type an atypical person differs on: the stairs where the map has them and the
    population covers one of their moves (so it could mislead), else the pit."""
    return "stairs" if "stairs" in tile_map.tile_names and model.rows.get("stairs") else "pit"


def atypical_tables(tile_map: TileMap, name: str, rng: np.random.Generator) -> np.ndarray:
    """A typical person's dynamics but on tile type ``name``: stairs stuck, the pit passable."""
    tables = typical_tables(tile_map, rng)
    tables[tile_map.tile_names.index(name)] = stuck_table() if name == "stairs" else slip_table(ATYPICAL_PIT_SLIP)
    return tables


def person_data(tile_map: TileMap, true_probs: np.ndarray, episodes: int, rng: np.random.Generator) -> Transitions:
    """``episodes`` episodes of a person with ``true_probs`` (the stuck avoided types' episodes redrawn)."""
    return simulate_demos(
        tile_map,
        true_probs,
        beta=float(rng.choice(BETAS)),
        gamma=GAMMA,
        n_demos=episodes,
        length=LENGTH,
        rng=rng,
        reject_tile_types=rejected_tile_types(tile_map, true_probs),
        max_rejections=400,
    ).transitions


def first_episodes(data: Transitions, n: int) -> Transitions:
    """The transitions of the first ``n`` episodes."""
    keep = data.episode < n
    return Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep], data.weight[keep], data.task[keep])


def fit_person(task: tuple[TileMap, int, int]) -> PersonSummary:
    """A population person's flat fit: (map, seed, episodes) -> their summary (the fleet's task)."""
    tile_map, seed, episodes = task
    rng = np.random.default_rng(seed)
    true_probs = typical_tables(tile_map, rng)
    _, est = fit_dynamics(tile_map, EstimatorConfig(), person_data(tile_map, true_probs, episodes, rng))
    return PersonSummary(est.tile_names, est.probs, est.prob_std, np.asarray(est.action_identifiable, dtype=bool))


def score_type(estimate: Any, true_probs: np.ndarray, k: int) -> dict[str, Any]:
    """One tile type of one fit: flagged, capability published and true, TV error, false pairs."""
    K = true_probs.shape[0]
    capability = int(tile_capability(estimate, K)[k])
    truth = int(np.rint(100.0 * (1.0 - intended_move_probability(true_probs)[k])))
    tv = tv_distance(estimate.probs, true_probs)[k]
    flags = np.asarray(estimate.action_identifiable, dtype=bool)[k]
    return {
        "capability": capability,
        "true_capability": truth,
        "correct": bool(capability >= 0 and abs(capability - truth) <= CAPABILITY_TOLERANCE),
        "tv": float(np.mean(tv)),
        "false_pairs": int(np.sum(flags & (tv > FALSE_IDENTIFIABLE_TV))),
    }


def evaluate_person(task: tuple[TileMap, int, str, str, PopulationModel, tuple[int, ...], int]) -> dict[str, Any]:
    """A test person ``(map, seed, kind, atypical tile type, population, episode counts, episodes
    drawn)`` (``kind`` typical or atypical) at every episode count, flat and with the
    population prior at each of :data:`CLAIM_PROBABILITIES`."""
    tile_map, seed, kind, atypical, model, counts, max_episodes = task
    rng = np.random.default_rng(seed)
    true_probs = typical_tables(tile_map, rng) if kind == "typical" else atypical_tables(tile_map, atypical, rng)
    data = person_data(tile_map, true_probs, max_episodes, rng)
    stuck = np.all(np.isclose(true_probs[:, :, STAY], 1.0), axis=1)
    intended = intended_move_probability(true_probs)
    partial_types = [k for k in range(tile_map.n_tile_types) if not stuck[k] and 0.0 < intended[k] < 1.0]
    rows = []
    for n in counts:
        problem, flat = fit_dynamics(tile_map, EstimatorConfig(), first_episodes(data, n))
        posteriors = row_posteriors(problem, flat, first_episodes(data, n), model)
        row: dict[str, Any] = {"episodes": n}
        fits = [("flat", flat)] + [(prior_key(q), with_population(problem, flat, posteriors, q)) for q in CLAIM_PROBABILITIES]
        for name, est in fits:
            types = [score_type(est, true_probs, k) for k in range(tile_map.n_tile_types)]
            row[name] = {
                "types": types,
                "success": all(types[k]["correct"] for k in np.flatnonzero(stuck)) and any(types[k]["correct"] for k in partial_types),
            }
        rows.append(row)
    return {"seed": seed, "kind": kind, "true_probs": true_probs.tolist(), "rows": rows}


def prior_key(claim_probability: float) -> str:
    """The key of the population prior's fit at ``claim_probability`` ("population" at the default)."""
    return "population" if claim_probability == CLAIM_PROBABILITY else f"population@{claim_probability:g}"


PRIORS = ("flat", *map(prior_key, CLAIM_PROBABILITIES))


def first_success(person: dict[str, Any], prior: str) -> int | None:
    """The first episode count at which the typical person's fit succeeds (module docstring); None if never."""
    return next((r["episodes"] for r in person["rows"] if r[prior]["success"]), None)


def summarize_site(people: list[dict[str, Any]], tile_map: TileMap, atypical_name: str) -> dict[str, Any]:
    """Per site: the typical people's episodes to success (flat, population, ratio) and the
    atypical type's false pairs, capability error and TV error per episode count."""
    typical = [p for p in people if p["kind"] == "typical"]
    atypical = [p for p in people if p["kind"] == "atypical"]
    k = tile_map.tile_names.index(atypical_name)
    cap = max(r["episodes"] for p in people for r in p["rows"]) + 1
    to_success = {prior: [first_success(p, prior) for p in typical] for prior in PRIORS}
    per_n = []
    for i, row in enumerate(atypical[0]["rows"] if atypical else []):
        entry: dict[str, Any] = {"episodes": row["episodes"]}
        for prior in PRIORS:
            scored = [p["rows"][i][prior]["types"][k] for p in atypical]
            errors = [abs(s["capability"] - s["true_capability"]) for s in scored if s["capability"] >= 0]
            entry[prior] = {
                "false_rate": float(np.mean([s["false_pairs"] / 5 for s in scored])),
                "published": len(errors),
                "capability_error": float(np.mean(errors)) if errors else None,
                "tv": float(np.mean([s["tv"] for s in scored])),
            }
        per_n.append(entry)

    def median(xs: list[int | None]) -> float:
        return float(np.median([cap if x is None else x for x in xs])) if xs else float("nan")

    def worse(prior: str) -> dict[str, list[int]]:
        """Episode counts at which ``prior`` is worse than flat on the atypical type, per measure."""
        return {
            "false_rate": [e["episodes"] for e in per_n if e[prior]["false_rate"] > e["flat"]["false_rate"]],
            "capability_error": [
                e["episodes"] for e in per_n if (e[prior]["capability_error"] or 0.0) > (e["flat"]["capability_error"] or 0.0)
            ],
            "tv": [e["episodes"] for e in per_n if e[prior]["tv"] > e["flat"]["tv"] + 1e-9],
        }

    return {
        "typical_episodes_to_success": to_success,
        "median_episodes": {prior: median(to_success[prior]) for prior in PRIORS},
        "atypical_tile": tile_map.tile_names[k],
        "atypical": per_n,
        "atypical_worse_at": {prior: worse(prior) for prior in PRIORS[1:]},
    }


def run_population_study(
    settings: SiteSettings, out: Path | None = None, *, scheduler: str | None = None, workers: int | None = 0, progress: bool = True
) -> dict[str, Any]:
    """Every site of :func:`site_maps` (module docstring); ``results.json`` to ``out``."""
    from .fleet import fleet_map

    settings.validate()
    results: dict[str, Any] = {"code": code_stamp(), "settings": asdict(settings), "sites": []}
    for name, seed, tile_map in site_maps(settings):
        base = 100_000 * (seed - settings.first_seed + 1) + seed
        fits = fleet_map(
            fit_person,
            [(tile_map, base + i, settings.fit_episodes) for i in range(settings.fit_people)],
            scheduler=scheduler,
            workers=workers,
            progress=progress,
            desc=f"population of {name}",
            label=lambda t: f"person seed {t[1]}",
        )
        model = fit_population([f for f in fits.values(label=lambda t: f"person seed {t[1]}")])
        kinds = ["typical"] * settings.typical + ["atypical"] * settings.atypical
        odd = atypical_tile(tile_map, model)
        counts = tuple(settings.episode_counts)
        tasks = [(tile_map, base + 1000 + i, kind, odd, model, counts, settings.max_episodes) for i, kind in enumerate(kinds)]
        people = fleet_map(
            evaluate_person,
            tasks,
            scheduler=scheduler,
            workers=workers,
            progress=progress,
            desc=f"test people of {name}",
            label=lambda t: f"{t[2]} person seed {t[1]}",
        ).values(label=lambda t: f"{t[2]} person seed {t[1]}")
        results["sites"].append(
            {
                "site": name,
                "seed": seed,
                "tile_names": list(tile_map.tile_names),
                "population": model.to_dict(),
                "summary": summarize_site(people, tile_map, odd),
                "people": people,
            }
        )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "results.json", results)
    return results


def format_table(results: dict[str, Any]) -> str:
    """One line per site and population prior: the typical people's median episodes to
    success (flat and with the prior) and the episode counts at which the atypical tile type
    fares worse than with the flat prior."""
    lines = [f"{'site':<52} {'prior':<16} {'typical flat':>12} {'prior':>6} {'ratio':>6}  atypical type: worse than flat at"]
    for site in results["sites"]:
        s = site["summary"]
        flat = s["median_episodes"]["flat"]
        for prior, worse in s["atypical_worse_at"].items():
            value = s["median_episodes"][prior]
            where = "; ".join(f"{m} {','.join(map(str, ns))}" for m, ns in worse.items() if ns) or "none"
            lines.append(
                f"{site['site'][:52]:<52} {prior:<16} {flat:>12.1f} {value:>6.1f} {value / flat:>6.2f}  {s['atypical_tile']}: {where}"
            )
    lines.append(
        "typical flat / prior = median over the typical people of the first episode count at which every stuck type and one partially"
        f" capable type are flagged with capability within {CAPABILITY_TOLERANCE} of the truth (never = max + 1)"
    )
    return "\n".join(lines)
