"""A building map end to end: simulate a person on it, fit ED, score the avoided region, draw the figure.

``python -m irld_ros.experiments.building --map maps/depot_building.yaml`` runs
:func:`run_building` over seeds and writes ``results.json`` and, for the first seed, the
figure of :func:`plot_building` (the building map with its regions, the person grid and
the capability map the node publishes for that estimate; docs/figures/depot_capability.png
is made this way, docs/maps.md).

Per seed (:func:`score_region`), for the tile type the person avoids:

- ``error``: the mean total-variation distance of its estimated outcome distributions to
  the truth (:func:`~irld_ros.core.metrics.tile_tv`), and whether the estimate flags it
  identifiable;
- ``walls_kept``: every wall cell of the person grid is 100 on the capability map and every
  occupied pixel of the nav2 map is 100 on the fine map;
- what the data say about the region: ``episodes_beside`` (episodes with a step from a cell
  that has a move into the region) and ``steps_beside``; ``J_gap``: J at the estimate minus J
  at the estimate with the region's dynamics replaced by the truth (floored at 1e-6), both
  at the estimate's beta, i.e.
  how many nats of evidence separate the estimate from the truth; ``start_values``: J at the
  optimum of each start of ED's multi-start.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..core.dynamics import logits_from_probs  # noqa: E402
from ..core.estimators import Estimate, IRLDProblem, SufficientStats, make_estimator  # noqa: E402
from ..core.estimators.objective import EDObjective  # noqa: E402
from ..core.gridworld import OUTSIDE, WALL, TileMap, successors  # noqa: E402
from ..core.maps.nav2 import OCCUPIED  # noqa: E402
from ..core.metrics import tile_tv  # noqa: E402
from ..node.capability import capability_grid  # noqa: E402
from .plots import save_figure  # noqa: E402
from .provenance import code_stamp
from .tabular import ExperimentSettings  # noqa: E402

TRUTH_FLOOR = 1e-6
"""Probability floor of the true dynamics when J is evaluated at them (a stuck tile's moves have probability 0)."""


def avoided_type(tile_map: TileMap) -> str:
    """The tile type the person avoids (the map's first ``avoid`` entry)."""
    if not tile_map.avoid:
        raise ValueError(f"map {tile_map.name!r} has no avoided tile type ('avoid' in its YAML)")
    return tile_map.avoid[0]


def score_region(tile_map: TileMap, true_probs: np.ndarray, transitions: Any, estimate: Estimate, problem: IRLDProblem) -> dict[str, Any]:
    """The avoided region's error and what the data say about it (module docstring)."""
    name = avoided_type(tile_map)
    k = tile_map.tile_names.index(name)
    stats = SufficientStats.from_transitions(tile_map, transitions)
    objective = EDObjective(problem, stats)
    if np.isfinite(estimate.beta):  # J at the estimate's own beta and gamma (estimate_beta, estimate_gamma fit them)
        objective.beta = float(estimate.beta)
    if np.isfinite(estimate.gamma):
        objective.gamma = float(estimate.gamma)
    at_truth = np.array(estimate.theta, copy=True)
    at_truth[k] = logits_from_probs(np.maximum(true_probs, TRUTH_FLOOR))[k]
    J_estimate = objective(estimate.theta, need_grad=False).value
    J_region_true = objective(at_truth, need_grad=False).value
    region = np.flatnonzero(tile_map.tile_of_state == k)
    beside = np.isin(successors(tile_map), region).any(axis=1)[transitions.s]
    grid = capability_grid(tile_map, estimate)
    walls_kept = bool((grid[tile_map.kind == WALL] == 100).all()) if tile_map.kind is not None else True
    if tile_map.placement is not None:
        fine = tile_map.placement.fine_capability(grid)
        walls_kept &= bool((fine[tile_map.placement.fine.values == OCCUPIED] == 100).all())
    return {
        "region": name,
        "error": float(tile_tv(estimate.probs, true_probs)[k]),
        "identifiable": bool(estimate.identifiable[k]),
        "stay_probability": [float(v) for v in estimate.probs[k, :4, 4]],
        "errors": {n: float(e) for n, e in zip(tile_map.tile_names, tile_tv(estimate.probs, true_probs))},
        "walls_kept": walls_kept,
        "episodes": int(np.unique(transitions.episode).size),
        "episodes_beside": int(np.unique(transitions.episode[beside]).size),
        "steps_beside": int(beside.sum()),
        "J_gap": float(J_estimate - J_region_true),
        "start_values": [float(v) for v in estimate.extra.get("start_values", [])],
        "wall_time_s": float(estimate.wall_time_s),
    }


def run_seed(settings: ExperimentSettings, seed: int, **config: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """ED on one seed of a building map: the record of :func:`score_region` and what the figure needs.

    ``config``: estimator settings over the experiment's (e.g. ``identifiable_std``)."""
    scenario = settings.scenario(seed)
    tile_map, true_probs, sim = scenario.tile_map, scenario.true_probs, scenario.simulation
    problem = IRLDProblem.create(tile_map, settings.config().with_updates(method="ed", seed=seed, **config))
    estimate = make_estimator("ed").fit(problem, sim.transitions)
    record = {"seed": seed, "rejected_episodes": sim.rejected_episodes} | score_region(
        tile_map, true_probs, sim.transitions, estimate, problem
    )
    return record, {"tile_map": tile_map, "estimate": estimate, "transitions": sim.transitions}


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Worst and mean region error over seeds, how many within 0.10, flags and walls."""
    errors = np.array([r["error"] for r in records])
    return {
        "seeds": len(records),
        "error_mean": float(errors.mean()),
        "error_max": float(errors.max()),
        "within_0.10": int((errors <= 0.10).sum()),
        "identifiable": int(sum(r["identifiable"] for r in records)),
        "identifiable_with_error_over_0.2": int(sum(r["identifiable"] and r["error"] > 0.2 for r in records)),
        "walls_kept": all(r["walls_kept"] for r in records),
        "episodes_beside_mean": float(np.mean([r["episodes_beside"] for r in records])),
        "J_gap_mean": float(np.mean([r["J_gap"] for r in records])),
    }


def run_building(settings: ExperimentSettings, out: Path | None = None, *, figure: Path | None = None, **config: Any) -> dict[str, Any]:
    """Every seed of ``settings`` (ED only); ``results.json`` in ``out``, the first seed's figure at ``figure``."""
    records, first = [], None
    for seed in range(settings.seeds):
        record, context = run_seed(settings, seed, **config)
        records.append(record)
        first = first or context
    results = {"code": code_stamp(), "settings": asdict(settings) | {"estimator": config}, "runs": records, "summary": summarize(records)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(json.dumps(results, indent=1))
    if figure is not None and first is not None:
        figure.parent.mkdir(parents=True, exist_ok=True)
        plot_building(first["tile_map"], first["estimate"], figure, transitions=first["transitions"])
    return results


TILE_COLOURS = ("#f2f2f2", "#f4c26b", "#5b8fd6", "#8fcf7a", "#c58fd6")
"""Colours of the tile types in map order (floor, then the regions)."""


def _extent(tile_map: TileMap) -> tuple[float, float, float, float]:
    """Map-frame (left, right, bottom, top) of the person grid (m)."""
    p = tile_map.placement
    H, W = tile_map.shape
    x0, y0, c = (p.origin[0], p.origin[1], p.cell_size) if p is not None else (0.0, 0.0, 1.0)
    return (x0, x0 + W * c, y0, y0 + H * c)


def _person_grid_rgb(tile_map: TileMap) -> np.ndarray:
    """RGB image of the person grid: tile-type colours, walls black, outside grey."""
    colours = np.array([matplotlib.colors.to_rgb(TILE_COLOURS[k % len(TILE_COLOURS)]) for k in range(tile_map.n_tile_types)])
    rgb = colours[tile_map.tiles]
    if tile_map.kind is not None:
        rgb[tile_map.kind == WALL] = 0.0
        rgb[tile_map.kind == OUTSIDE] = 0.6
    return rgb


def plot_building(tile_map: TileMap, estimate: Estimate | None, path: Path, *, transitions: Any = None) -> None:
    """The building map with its regions, the person grid (with goal, starts and, if given,
    the demonstrations' visits) and the capability map of ``estimate``, side by side in the map frame."""
    p = tile_map.placement
    panels = 3 if p is not None else 2
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 3.4), squeeze=False)
    axes = axes[0]
    extent = _extent(tile_map)
    i = 0
    if p is not None:
        fine = p.fine
        Hf, Wf = fine.shape
        fine_extent = (fine.origin[0], fine.origin[0] + Wf * fine.resolution, fine.origin[1], fine.origin[1] + Hf * fine.resolution)
        shade = np.where(fine.values == OCCUPIED, 0.0, np.where(fine.values < 0, 0.6, 1.0))
        axes[0].imshow(shade, cmap="gray", vmin=0, vmax=1, extent=fine_extent, interpolation="nearest")
        tiles_fine = p.fine_values(tile_map.tiles)
        free = (fine.values != OCCUPIED) & (fine.values >= 0)
        overlay = _person_grid_rgb(tile_map)[p.rows[:, None], p.cols[None, :]]
        alpha = np.where(free & (tiles_fine > 0), 0.55, 0.0)
        axes[0].imshow(np.dstack([overlay, alpha]), extent=fine_extent, interpolation="nearest")
        axes[0].set_title(f"nav2 map {Wf} x {Hf} px at {fine.resolution:g} m, regions shaded", fontsize=8)
        i = 1
    ax = axes[i]
    ax.imshow(_person_grid_rgb(tile_map), extent=extent, interpolation="nearest")
    c = p.cell_size if p is not None else 1.0
    x0, _, _, y_top = extent
    if transitions is not None:
        visits = np.bincount(transitions.s, minlength=tile_map.n_states).reshape(tile_map.shape)
        r, col = np.nonzero(visits)
        ax.scatter(x0 + (col + 0.5) * c, y_top - (r + 0.5) * c, s=2, c="k", alpha=0.35, linewidths=0)
    for segment in closed_segments(tile_map):
        ax.plot(*segment, color="k", linewidth=0.8)
    r, col = np.nonzero(tile_map.rewards > 0)
    ax.scatter(x0 + (col + 0.5) * c, y_top - (r + 0.5) * c, marker="*", s=90, c="#d62728", label="goal")
    starts = np.asarray(tile_map.starts)
    if len(starts) <= 200:
        ax.scatter(
            x0 + (starts[:, 1] + 0.5) * c,
            y_top - (starts[:, 0] + 0.5) * c,
            marker="o",
            s=14,
            facecolors="none",
            edgecolors="#2ca02c",
            label="starts",
        )
    handles = [matplotlib.patches.Patch(color=TILE_COLOURS[k % len(TILE_COLOURS)], label=n) for k, n in enumerate(tile_map.tile_names)]
    handles.append(matplotlib.patches.Patch(color="k", label="wall"))
    ax.legend(handles=handles + ax.get_legend_handles_labels()[0], fontsize=6, loc="lower left", framealpha=0.8)
    ax.set_title(f"person grid {tile_map.shape[1]} x {tile_map.shape[0]} cells at {c:g} m (dots: visited, lines: closed moves)", fontsize=8)
    ax = axes[i + 1]
    grid = capability_grid(tile_map, estimate)
    cmap = matplotlib.colormaps["Reds"].copy()
    cmap.set_bad("0.75")
    im = ax.imshow(np.ma.masked_less(grid.astype(float), 0), cmap=cmap, vmin=0, vmax=100, extent=extent, interpolation="nearest")
    values = ", ".join(f"{n} {v}" if v >= 0 else f"{n} ?" for n, v in zip(tile_map.tile_names, grid_values_per_type(tile_map, grid)))
    ax.set_title(f"capability map (0 reliable .. 100 cannot move, grey unknown)\n{values}", fontsize=8)
    fig.colorbar(im, ax=ax, fraction=0.03)
    for a in axes:
        a.set_xlabel("x (m)", fontsize=7)
        a.set_ylabel("y (m)", fontsize=7)
        a.tick_params(labelsize=6)
    save_figure(fig, path)


def closed_segments(tile_map: TileMap) -> list[tuple[list[float], list[float]]]:
    """Map-frame ([x0, x1], [y0, y1]) of every cell edge between two world cells that a
    closed move separates (a wall thinner than a cell)."""
    if tile_map.closed is None or tile_map.kind is None:
        return []
    x0, _, _, y_top = _extent(tile_map)
    c = tile_map.placement.cell_size if tile_map.placement is not None else 1.0
    world = tile_map.kind == 0
    out = []
    right = tile_map.closed[:, :-1, 1] & world[:, :-1] & world[:, 1:]
    for r, col in zip(*np.nonzero(right)):
        x = x0 + (col + 1) * c
        out.append(([x, x], [y_top - r * c, y_top - (r + 1) * c]))
    down = tile_map.closed[:-1, :, 2] & world[:-1, :] & world[1:, :]
    for r, col in zip(*np.nonzero(down)):
        y = y_top - (r + 1) * c
        out.append(([x0 + col * c, x0 + (col + 1) * c], [y, y]))
    return out


def grid_values_per_type(tile_map: TileMap, grid: np.ndarray) -> list[int]:
    """The capability value of each tile type as the grid shows it (its first world cell; -1 if none)."""
    world = tile_map.kind == 0 if tile_map.kind is not None else np.ones(tile_map.shape, dtype=bool)
    out = []
    for k in range(tile_map.n_tile_types):
        cells = grid[(tile_map.tiles == k) & world]
        out.append(int(cells[0]) if cells.size else -1)
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m irld_ros.experiments.building``: seeds of a building map, a table, results.json and the figure."""
    p = argparse.ArgumentParser(prog="python -m irld_ros.experiments.building", description=__doc__.split("\n\n")[0])
    p.add_argument("--map", default="maps/depot_building.yaml", help="building YAML (default: %(default)s)")
    p.add_argument("--demos", type=int, default=50, help="demonstrations per seed (default: %(default)s)")
    p.add_argument("--length", type=int, default=40, help="steps per demonstration (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=10, help="seeds (default: %(default)s)")
    p.add_argument("--identifiable-std", type=float, default=None, help="the estimator's identifiable_std (default: the estimator's)")
    p.add_argument(
        "--estimate-beta", choices=("true", "false"), default=None, help="the estimator's estimate_beta (default: the estimator's)"
    )
    p.add_argument("--out", type=Path, default=Path("out/building"), help="output directory for results.json (default: %(default)s)")
    p.add_argument("--figure", type=Path, default=None, help="write the first seed's figure here (e.g. docs/figures/depot_capability.png)")
    args = p.parse_args(argv)
    settings = ExperimentSettings(map=args.map, demos=args.demos, length=args.length, seeds=args.seeds, methods=("ed",)).validate()
    config: dict[str, Any] = {} if args.identifiable_std is None else {"identifiable_std": args.identifiable_std}
    if args.estimate_beta is not None:
        config["estimate_beta"] = args.estimate_beta == "true"
    results = run_building(settings, args.out, figure=args.figure, **config)
    print(f"{'seed':>4} {'error':>6} {'ident':>5} {'walls':>5} {'beside':>6} {'J gap':>7}  region {results['runs'][0]['region']}")
    for r in results["runs"]:
        print(
            f"{r['seed']:4d} {r['error']:6.3f} {str(r['identifiable']):>5} {str(r['walls_kept']):>5} {r['episodes_beside']:6d} {r['J_gap']:7.2f}"
        )
    s = results["summary"]
    print(
        f"error mean {s['error_mean']:.3f} max {s['error_max']:.3f}; {s['within_0.10']}/{s['seeds']} within 0.10; "
        f"{s['identifiable']} flagged identifiable ({s['identifiable_with_error_over_0.2']} with error > 0.2); walls kept: {s['walls_kept']}"
    )
    print(f"wrote {args.out / 'results.json'}" + (f" and {args.figure}" if args.figure else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
