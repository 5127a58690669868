"""What a planner asks the node, answered from the current estimate (no rclpy).

- :func:`capability_at` (``~/get_capability``): the capability value of cells named by
  map-frame points or by their grid indices, with its standard deviation, the tile type
  and whether the estimate identifies it (the values of ``~/capability_map``,
  :mod:`irld_ros.node.capability`).
- :func:`evaluate_path` (``~/evaluate_path``): a path of map-frame points as a sequence of
  cells one move apart, each step scored under the estimated dynamics of the tile type the
  person steps from: ``p_i = probs[k_i, a_i, a_i]``, the probability that intended move
  ``a_i`` happens.  Over the path::

      completion = prod_i p_i          (every move happens as intended)
      expected_steps = sum_i 1 / p_i   (time steps, each failed move retried from where
                                        the person is, as if a failed move left them there)

  A step whose (tile type, action) the estimate does not identify is unknown (NaN), and so
  are the path's totals: unknown is never reported as a number.  A move a wall or the map
  edge blocks (:attr:`~irld_ros.core.gridworld.TileMap.closed`) has probability 0.

Cells are given and returned as ``~/capability_map`` indexes them: ``cell_x`` the column
(along +x from the origin), ``cell_y`` the row along +y, i.e. ``data[cell_y * width +
cell_x]``.  Bad queries raise :class:`~irld_ros.core.errors.QueryError` naming the bad
input; the services answer them with ``success: false`` and that sentence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import QueryError
from ..core.estimators import Estimate
from ..core.geometry import GridGeometry
from ..core.gridworld import ACTIONS, MOVES, OUTSIDE, WALL, TileMap
from ..interfaces import CANNOT_MOVE, UNKNOWN
from .capability import tile_capability, tile_capability_std

MAX_QUERY_POINTS = 100_000
"""Most points (or cells) one query may name, and most poses of one path."""
MAX_PATH_CELLS = 1_000_000
"""Most cells a path may cross once its segments are filled in."""


@dataclass(frozen=True)
class CapabilityAnswer:
    """Per queried cell: capability value (-1..100), its std (-1..100), tile type, known, and the cell."""

    value: list[int]
    std: list[int]
    tile_type: list[str]
    known: list[bool]
    cell_x: list[int]
    cell_y: list[int]


@dataclass(frozen=True)
class PathAnswer:
    """A path scored step by step (:func:`evaluate_path`).

    Attributes:
        step_probability: per step, P(intended move happens); NaN where not identified.
        step_known: per step, the estimate identifies it.
        step_action: per step, the move (up, right, down, left).
        cell_x, cell_y: the path's cells (steps + 1).
        completion_probability: product of the steps' probabilities; NaN if any is unknown.
        expected_steps: sum of their inverses (inf when a step is impossible); NaN if any is unknown.
    """

    step_probability: list[float]
    step_known: list[bool]
    step_action: list[str]
    cell_x: list[int]
    cell_y: list[int]
    completion_probability: float
    expected_steps: float

    @property
    def known(self) -> bool:
        """Every step is identified."""
        return all(self.step_known)


def check_frame(frame_id: str, geometry: GridGeometry, what: str) -> None:
    """Raise unless ``frame_id`` is the map frame ('' stands for it)."""
    if frame_id not in ("", geometry.frame_id):
        raise QueryError(f"{what} is in frame {frame_id!r}, the map is in {geometry.frame_id!r}: transform it first")


def cells_of_points(points: np.ndarray, geometry: GridGeometry, what: str) -> np.ndarray:
    """TileMap cells ``(row, col)`` of map-frame points ``points[i] = (x, y)``; int (N, 2).

    Raises:
        QueryError: a point is not finite or off the map (naming the first).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise QueryError(f"{what} {i} is ({float(pts[i, 0])!r}, {float(pts[i, 1])!r}): coordinates must be finite numbers")
    u = np.floor((pts[:, 0] - geometry.origin_x) / geometry.resolution).astype(np.int64)
    v = np.floor((pts[:, 1] - geometry.origin_y) / geometry.resolution).astype(np.int64)
    off = (u < 0) | (u >= geometry.width) | (v < 0) | (v >= geometry.height)
    if off.any():
        i = int(np.argmax(off))
        x0, y0 = geometry.origin_x, geometry.origin_y
        x1, y1 = x0 + geometry.width * geometry.resolution, y0 + geometry.height * geometry.resolution
        raise QueryError(f"{what} {i} at ({pts[i, 0]:g}, {pts[i, 1]:g}) is off the map, which spans x {x0:g} .. {x1:g}, y {y0:g} .. {y1:g}")
    return np.stack([geometry.height - 1 - v, u], axis=1)


def cells_of_indices(cell_x: list[int], cell_y: list[int], geometry: GridGeometry) -> np.ndarray:
    """TileMap cells ``(row, col)`` of ``~/capability_map`` indices; int (N, 2).

    Raises:
        QueryError: the two lists differ in length, or a cell is off the grid.
    """
    if len(cell_x) != len(cell_y):
        raise QueryError(f"cell_x has {len(cell_x)} entries and cell_y {len(cell_y)}: give one (x, y) per cell")
    x, y = np.asarray(cell_x, dtype=np.int64), np.asarray(cell_y, dtype=np.int64)
    off = (x < 0) | (x >= geometry.width) | (y < 0) | (y >= geometry.height)
    if off.any():
        i = int(np.argmax(off))
        raise QueryError(f"cell {i} ({int(x[i])}, {int(y[i])}) is off the {geometry.width} x {geometry.height} grid")
    return np.stack([geometry.height - 1 - y, x], axis=1)


def _check_count(n: int, what: str) -> None:
    if n > MAX_QUERY_POINTS:
        raise QueryError(f"a query names at most {MAX_QUERY_POINTS} {what}, got {n}")


def capability_at(
    tile_map: TileMap,
    geometry: GridGeometry,
    estimate: Estimate | None,
    *,
    frame_id: str = "",
    points: np.ndarray | None = None,
    cell_x: list[int] | None = None,
    cell_y: list[int] | None = None,
) -> CapabilityAnswer:
    """The capability of the cells that ``points`` (map frame, (N, 2)) or ``cell_x`` / ``cell_y`` name.

    Raises:
        QueryError: both or neither given, another frame, a point off the map or not finite.
    """
    n_points = 0 if points is None else int(np.asarray(points).size // 2)
    n_cells = max(len(cell_x or ()), len(cell_y or ()))
    if n_points and n_cells:
        raise QueryError(f"give points or cells, not both (got {n_points} points and {n_cells} cells)")
    if not (n_points or n_cells):
        raise QueryError("the query names no points and no cells")
    _check_count(max(n_points, n_cells), "points or cells")
    if n_points:
        check_frame(frame_id, geometry, "the query")
        cells = cells_of_points(np.asarray(points), geometry, "point")
    else:
        cells = cells_of_indices(list(cell_x or ()), list(cell_y or ()), geometry)
    rows, cols = cells[:, 0], cells[:, 1]
    k = tile_map.tiles[rows, cols]
    value = tile_capability(estimate, tile_map.n_tile_types)[k]
    std = tile_capability_std(estimate, tile_map.n_tile_types)[k]
    names = np.asarray(tile_map.tile_names, dtype=object)[k]
    if tile_map.kind is not None:  # as capability_grid: a wall is 100 (std 0), outside -1
        kind = tile_map.kind[rows, cols]
        value = np.where(kind == WALL, CANNOT_MOVE, np.where(kind == OUTSIDE, UNKNOWN, value))
        std = np.where(kind == WALL, 0, np.where(kind == OUTSIDE, UNKNOWN, std))
        names = np.where(kind == WALL, "wall", np.where(kind == OUTSIDE, "outside", names))
    return CapabilityAnswer(
        value=[int(v) for v in value],
        std=[int(v) for v in std],
        tile_type=[str(n) for n in names],
        known=[bool(v >= 0) for v in value],
        cell_x=[int(c) for c in cols],
        cell_y=[int(geometry.height - 1 - r) for r in rows],
    )


def path_cells(points: np.ndarray, geometry: GridGeometry, *, wrap: bool = False) -> np.ndarray:
    """The cells a path of map-frame points crosses, in order, each once per visit; int (N, 2).

    Each segment between two poses is followed through every cell it crosses (grid
    traversal), so a sparse path (waypoints) and a dense one (a planner's poses) give the
    same cells.  ``wrap``: two poses in cells one move apart across the edge of a
    wrap-around map are that one move.

    Raises:
        QueryError: an empty path, a pose not finite or off the map, a segment through the
            corner of a cell (a diagonal move), a path of more than :data:`MAX_PATH_CELLS` cells.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        raise QueryError("the path has no poses")
    _check_count(len(pts), "poses")
    ends = cells_of_points(pts, geometry, "pose")  # names the first bad pose
    uv = (pts - [geometry.origin_x, geometry.origin_y]) / geometry.resolution
    H, W = geometry.height, geometry.width
    cells = [(int(ends[0, 0]), int(ends[0, 1]))]
    for i in range(len(pts) - 1):
        (r0, c0), (r1, c1) = ends[i], ends[i + 1]
        if wrap and (abs(int(r1) - int(r0)), abs(int(c1) - int(c0))) in ((H - 1, 0), (0, W - 1)) and max(H, W) > 2:
            cells.append((int(r1), int(c1)))  # one move across the edge
            continue
        for r, c in _segment_cells(uv[i], uv[i + 1], H, i):
            cells.append((r, c))
        if len(cells) > MAX_PATH_CELLS:
            raise QueryError(f"the path crosses more than {MAX_PATH_CELLS} cells")
    out = np.array(cells, dtype=np.int64).reshape(-1, 2)
    keep = np.ones(len(out), dtype=bool)
    keep[1:] = (out[1:] != out[:-1]).any(axis=1)
    return out[keep]


def _segment_cells(a: np.ndarray, b: np.ndarray, height: int, index: int) -> list[tuple[int, int]]:
    """TileMap cells (row, col) a segment in grid units (u along +x, v along +y) enters after
    its first cell, in order: where it crosses a column line the column changes, where it
    crosses a row line the row does (Amanatides & Woo's traversal)."""
    crossings: list[tuple[float, int, int]] = []  # (t, axis 0 = u / 1 = v, step)
    for axis in (0, 1):
        lo, hi = float(a[axis]), float(b[axis])
        if hi > lo:
            lines = np.arange(math.floor(lo) + 1, math.floor(hi) + 1)
            crossings += [((k - lo) / (hi - lo), axis, 1) for k in lines.tolist()]
        elif hi < lo:
            lines = np.arange(math.floor(lo), math.floor(hi), -1)
            crossings += [((k - lo) / (hi - lo), axis, -1) for k in lines.tolist()]
        if len(crossings) > MAX_PATH_CELLS:
            raise QueryError(f"the path crosses more than {MAX_PATH_CELLS} cells")
    crossings.sort()
    j, i = math.floor(a[0]), math.floor(a[1])
    out = []
    for n, (t, axis, step) in enumerate(crossings):
        if n + 1 < len(crossings) and crossings[n + 1][1] != axis and crossings[n + 1][0] - t < 1e-9:
            x, y = a + t * (b - a)
            raise QueryError(
                f"the path's segment {index} passes through the corner of cells at grid point ({x:g}, {y:g}): "
                "consecutive cells must be one move (up, right, down, left) apart, not diagonal"
            )
        if axis == 0:
            j += step
        else:
            i += step
        out.append((height - 1 - i, j))
    return out


def step_moves(cells: np.ndarray, tile_map: TileMap) -> np.ndarray:
    """The move (0..3: up, right, down, left) between each two consecutive cells; int (N - 1,).

    Raises:
        QueryError: two consecutive cells are not one move apart (diagonal, or a jump).
    """
    H, W = tile_map.shape
    d = cells[1:] - cells[:-1]
    if tile_map.wrap:  # a move across the edge of a wrap-around map
        d = (d + np.array([H // 2, W // 2])) % np.array([H, W]) - np.array([H // 2, W // 2])
    moves = np.full(len(d), -1, dtype=np.int64)
    for m in range(4):
        moves[(d == MOVES[m]).all(axis=1)] = m
    if (moves < 0).any():
        i = int(np.argmax(moves < 0))
        (r0, c0), (r1, c1) = cells[i], cells[i + 1]
        raise QueryError(
            f"the path goes from cell ({c0}, {H - 1 - r0}) to ({c1}, {H - 1 - r1}) at step {i}: "
            "consecutive cells must be one move (up, right, down, left) apart, not diagonal"
        )
    return moves


def evaluate_path(tile_map: TileMap, geometry: GridGeometry, estimate: Estimate | None, *, frame_id: str, points: np.ndarray) -> PathAnswer:
    """Score the path of map-frame ``points`` (N, 2) under ``estimate`` (module docstring).

    Raises:
        QueryError: another frame, an empty path, a pose not finite or off the map, a diagonal step.
    """
    check_frame(frame_id, geometry, "the path")
    cells = path_cells(points, geometry, wrap=tile_map.wrap)
    moves = step_moves(cells, tile_map)
    rows, cols = cells[:-1, 0], cells[:-1, 1]
    k = tile_map.tiles[rows, cols]
    if estimate is None:
        p, known = np.full(len(moves), np.nan), np.zeros(len(moves), dtype=bool)
    else:
        p = np.asarray(estimate.probs, dtype=np.float64)[k, moves, moves]
        known = np.asarray(estimate.action_identifiable, dtype=bool)[k, moves]
    if tile_map.closed is not None:
        blocked = tile_map.closed[rows, cols, moves]
        p, known = np.where(blocked, 0.0, p), known | blocked
    if not tile_map.wrap:
        r1, c1 = rows + MOVES[moves, 0], cols + MOVES[moves, 1]
        off = (r1 < 0) | (r1 >= tile_map.shape[0]) | (c1 < 0) | (c1 >= tile_map.shape[1])
        p, known = np.where(off, 0.0, p), known | off
    p = np.where(known, p, np.nan)
    if known.all():
        completion = float(np.prod(p))
        with np.errstate(divide="ignore"):
            expected = float(np.sum(1.0 / p)) if len(p) else 0.0
    else:
        completion = expected = math.nan
    H = geometry.height
    return PathAnswer(
        step_probability=[float(v) for v in p],
        step_known=[bool(v) for v in known],
        step_action=[ACTIONS[m] for m in moves],
        cell_x=[int(c) for c in cells[:, 1]],
        cell_y=[int(H - 1 - r) for r in cells[:, 0]],
        completion_probability=completion,
        expected_steps=expected,
    )
