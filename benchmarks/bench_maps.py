"""Building-scale cost: nav2 maps coarsened to person grids, and ED on them.

Rows, each in a fresh (spawned) process so its peak RSS is its own:

1. ``warehouse load``: the nav2 warehouse map (1006 x 1674 px at 0.03 m) as a building
   YAML at ``cell_size`` 0.5 m: reading the nav2 map (Pillow), coarsening it to the person
   grid, and the whole ``load_map`` (nav2 read + regions + coarsening + TileMap + default
   starts), best of 3;
2. ``warehouse cold fit``: ED (the node's defaults: Laplace uncertainty) on that person grid
   from ``--episodes`` simulated demonstrations (floor slip 0.1, the default person), no
   warm start;
3. ``warehouse warm update``: a warm-started ED update after appending 5 episodes to those,
   median of 3 rounds;
4. ``campus``: a synthetic campus, 500 m x 500 m drawn at 0.1 m (5000 x 5000 px: 10 m rooms
   behind 0.2 m walls with 1.2 m doors), coarsened to a 1000 x 1000 person grid at 0.5 m,
   and a cold ED fit from ``--campus-episodes`` demonstrations, with its peak RSS.

Run (inside ``source scripts/env.sh``)::

    python benchmarks/bench_maps.py            # every row, several minutes
    python benchmarks/bench_maps.py --no-campus

Prints a table and writes ``benchmarks/results/maps.json`` (``--out PATH``: there).  The
nav2 fixtures are read from ``test/fixtures/nav2`` (in the repository), or
``--fixtures``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_core import isolated, machine_info, peak_rss_mb, timed  # noqa: E402

TARGETS = {"warehouse load": 2.0, "warehouse cold fit": 10.0, "warehouse warm update": 0.5}
"""The targets (seconds) per row; the campus row's target is peak RSS <= 24 GiB."""
CAMPUS_RSS_LIMIT_MB = 24 * 1024
CELL_SIZE = 0.5


def warehouse_yaml(fixtures: Path, directory: Path) -> Path:
    """A building YAML over the warehouse nav2 map with one goal at a world cell near its middle."""
    from irld_ros.core.gridworld import WORLD
    from irld_ros.core.maps.building import coarsen
    from irld_ros.core.maps.nav2 import load_nav2_map

    nav2 = load_nav2_map(fixtures / "warehouse.yaml")
    grid = coarsen(nav2.values, nav2.resolution, nav2.origin[:2], cell_size=CELL_SIZE)
    rows, cols = np.nonzero(grid.kind == WORLD)
    H, W = grid.shape
    i = int(np.argmin((rows - H / 2) ** 2 + (cols - W / 2) ** 2))
    x = grid.origin[0] + (cols[i] + 0.5) * CELL_SIZE
    y = grid.origin[1] + (H - 1 - rows[i] + 0.5) * CELL_SIZE
    path = directory / "warehouse_building.yaml"
    path.write_text(
        f"name: warehouse\nmap: {(fixtures / 'warehouse.yaml').resolve()}\ncell_size: {CELL_SIZE}\n"
        f"goals: [{{position: [{x:.3f}, {y:.3f}], reward: 10}}]\ndynamics: {{floor: {{slip: 0.1}}}}\n"
    )
    return path


def demos(tile_map: Any, episodes: int, length: int, seed: int) -> Any:
    """Demonstrations of the default person (beta, gamma, backup of EstimatorConfig) on the map's true dynamics."""
    from irld_ros.core.config import EstimatorConfig
    from irld_ros.core.demos import simulate_demos
    from irld_ros.core.dynamics import true_dynamics

    c = EstimatorConfig()
    return simulate_demos(
        tile_map,
        true_dynamics(tile_map),
        beta=c.beta,
        gamma=c.gamma,
        backup=c.backup,
        n_demos=episodes,
        length=length,
        rng=np.random.default_rng(seed),
    ).transitions


def load_child(fixtures: str) -> dict:
    """Row 1: nav2 read, coarsening and the whole load_map of the warehouse building, best of 3."""
    from irld_ros.core.maps.building import coarsen
    from irld_ros.core.maps.load import load_map
    from irld_ros.core.maps.nav2 import load_nav2_map

    with tempfile.TemporaryDirectory() as tmp:
        path = warehouse_yaml(Path(fixtures), Path(tmp))
        read = min(timed(lambda: load_nav2_map(Path(fixtures) / "warehouse.yaml"))[1] for _ in range(3))
        nav2 = load_nav2_map(Path(fixtures) / "warehouse.yaml")
        grid = min(timed(lambda: coarsen(nav2.values, nav2.resolution, nav2.origin[:2], cell_size=CELL_SIZE))[1] for _ in range(3))
        runs = [timed(lambda: load_map(path)) for _ in range(3)]
    tile_map = runs[0][0]
    return {
        "row": "warehouse load",
        "fine_px": list(nav2.shape[::-1]),
        "person_cells": list(tile_map.shape[::-1]),
        "world_cells": int((tile_map.kind == 0).sum()),
        "nav2_read_s": read,
        "coarsen_s": grid,
        "seconds": min(r[1] for r in runs),
        "cpu_seconds": min(r[2] for r in runs),
        "peak_rss_mb": peak_rss_mb(),
    }


def fit_child(fixtures: str, episodes: int, length: int) -> list[dict]:
    """Rows 2 and 3: a cold ED fit on the warehouse person grid, then warm updates after 5 more episodes."""
    from irld_ros.core.config import EstimatorConfig
    from irld_ros.core.demos import Transitions
    from irld_ros.core.estimators import IRLDProblem
    from irld_ros.core.estimators.ed import EDEstimator
    from irld_ros.core.maps.load import load_map

    with tempfile.TemporaryDirectory() as tmp:
        tile_map = load_map(warehouse_yaml(Path(fixtures), Path(tmp)))
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    data = demos(tile_map, episodes, length, seed=1)
    est, wall, cpu = timed(lambda: EDEstimator().fit(problem, data))
    cold = {
        "row": "warehouse cold fit",
        "person_cells": list(tile_map.shape[::-1]),
        "episodes": episodes,
        "transitions": len(data),
        "seconds": wall,
        "cpu_seconds": cpu,
        "iterations": est.iterations,
        "converged": est.converged,
        "peak_rss_mb": peak_rss_mb(),
    }
    updates = []
    for r in range(3):
        new = demos(tile_map, 5, length, seed=100 + r)
        shift = int(data.episode.max()) + 1
        data = Transitions.concatenate([data, Transitions(new.s, new.a, new.s_next, new.episode + shift, new.weight)])
        est, wall, cpu = timed(lambda data=data, est=est: EDEstimator().fit(problem, data, warm_start=est))
        updates.append({"seconds": wall, "cpu_seconds": cpu, "iterations": est.iterations, "transitions": len(data)})
    warm = {
        "row": "warehouse warm update",
        "person_cells": cold["person_cells"],
        "appended_episodes": 5,
        "updates": updates,
        "seconds": float(np.median([u["seconds"] for u in updates])),
        "cpu_seconds": float(np.median([u["cpu_seconds"] for u in updates])),
        "peak_rss_mb": peak_rss_mb(),
    }
    return [cold, warm]


CAMPUS_PX = 5000
CAMPUS_RESOLUTION = 0.1
ROOM_PX, WALL_PX, DOOR_PX = 100, 2, 12


def campus_values() -> np.ndarray:
    """The synthetic campus's occupancy (0 free, 100 wall): rooms of ROOM_PX behind WALL_PX walls, a DOOR_PX door in each wall."""
    values = np.zeros((CAMPUS_PX, CAMPUS_PX), dtype=np.int8)
    lines = np.arange(0, CAMPUS_PX, ROOM_PX)
    for start in lines:
        values[start : start + WALL_PX, :] = 100
        values[:, start : start + WALL_PX] = 100
    door = (np.arange(CAMPUS_PX) % ROOM_PX >= ROOM_PX // 2 - DOOR_PX // 2) & (np.arange(CAMPUS_PX) % ROOM_PX < ROOM_PX // 2 + DOOR_PX // 2)
    for start in lines[1:]:
        values[start : start + WALL_PX, door] = 0
        values[door, start : start + WALL_PX] = 0
    return values


def campus_child(episodes: int, length: int) -> dict:
    """Row 4: the synthetic campus coarsened to 1000 x 1000 person cells and a cold ED fit, with peak RSS."""
    from irld_ros.core.config import EstimatorConfig
    from irld_ros.core.estimators import IRLDProblem
    from irld_ros.core.estimators.ed import EDEstimator
    from irld_ros.core.maps.building import coarsen
    from irld_ros.core.maps.checks import build_map

    values = campus_values()
    grid, build_s, _ = timed(lambda: coarsen(values, CAMPUS_RESOLUTION, (0.0, 0.0), cell_size=CELL_SIZE))
    H, W = grid.shape
    rewards = np.zeros(grid.shape)
    rewards[H // 2 + 2, W // 2 + 2] = 10.0
    world = np.argwhere(grid.kind == 0)
    starts = world[np.random.default_rng(0).choice(len(world), size=2000, replace=False)]
    t0 = time.perf_counter()
    tile_map = build_map(
        np.zeros(grid.shape, dtype=np.int64),
        ["floor"],
        rewards,
        starts=starts,
        wrap=False,
        dynamics_spec={"floor": {"slip": 0.1}},
        name="campus",
        source="campus",
        closed=grid.closed,
        kind=grid.kind,
    )
    build_s += time.perf_counter() - t0
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    data = demos(tile_map, episodes, length, seed=2)
    est, wall, cpu = timed(lambda: EDEstimator().fit(problem, data))
    return {
        "row": "campus",
        "fine_px": [CAMPUS_PX, CAMPUS_PX],
        "person_cells": [W, H],
        "world_cells": int((grid.kind == 0).sum()),
        "grid_build_s": build_s,
        "episodes": episodes,
        "transitions": len(data),
        "seconds": wall,
        "cpu_seconds": cpu,
        "iterations": est.iterations,
        "converged": est.converged,
        "peak_rss_mb": peak_rss_mb(),
    }


def print_table(rows: list[dict]) -> None:
    """One line per row: seconds (wall, CPU), the target, peak RSS."""
    print(f"{'row':24} {'grid (cells)':>12} {'seconds':>8} {'cpu s':>8} {'target':>8} {'peak RSS MB':>11}  notes")
    for r in rows:
        target = TARGETS.get(r["row"])
        limit = f"<= {target:g}" if target else f"{CAMPUS_RSS_LIMIT_MB} MB"
        cells = "x".join(str(v) for v in r.get("person_cells", []))
        notes = ", ".join(f"{k} {r[k]:.3f}" if isinstance(r[k], float) else f"{k} {r[k]}" for k in r if k in NOTE_KEYS)
        print(f"{r['row']:24} {cells:>12} {r['seconds']:8.3f} {r['cpu_seconds']:8.3f} {limit:>8} {r['peak_rss_mb']:11.0f}  {notes}")


NOTE_KEYS = ("nav2_read_s", "coarsen_s", "grid_build_s", "episodes", "transitions", "iterations", "converged")


def main(argv: list[str] | None = None) -> int:
    """Run the rows, print the table, write the JSON."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fixtures", type=Path, default=ROOT / "test" / "fixtures" / "nav2", help="nav2 fixture directory")
    p.add_argument("--episodes", type=int, default=100, help="warehouse demonstrations (default: %(default)s)")
    p.add_argument("--length", type=int, default=60, help="steps per demonstration (default: %(default)s)")
    p.add_argument("--campus-episodes", type=int, default=200, help="campus demonstrations (default: %(default)s)")
    p.add_argument("--campus-length", type=int, default=200, help="campus steps per demonstration (default: %(default)s)")
    p.add_argument("--no-campus", action="store_true", help="skip the campus row")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "maps.json", help="JSON output (default: %(default)s)")
    args = p.parse_args(argv)
    rows = [isolated(load_child, str(args.fixtures)), *isolated(fit_child, str(args.fixtures), args.episodes, args.length)]
    if not args.no_campus:
        rows.append(isolated(campus_child, args.campus_episodes, args.campus_length))
    for r in rows:
        target = TARGETS.get(r["row"])
        r["within_target"] = r["seconds"] <= target if target else r["peak_rss_mb"] <= CAMPUS_RSS_LIMIT_MB
    print_table(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine_info(), "cell_size": CELL_SIZE, "rows": rows}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
