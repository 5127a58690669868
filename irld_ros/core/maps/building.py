"""A building map at person scale: a nav2 map plus region layers, coarsened to the cells a
person crosses in one step.

The building YAML format (keys other than ``map`` optional)::

    map: depot.yaml                    # a nav2 map_server YAML (occupied = walls, unknown = outside)
    cell_size: 0.5                     # person-scale cell edge (m); default 0.5
    default_tile: floor                # tile type of free cells no region covers; default "floor"
    regions:                           # label images on the map's pixel grid, applied in order
      - image: depot_speed.pgm         # any image Pillow reads, same width and height as the map
        legend: {127: slow, 191: slow, 0: ~, 205: ~, 254: ~}  # grey level (or "#rrggbb") -> tile type; ~ = no region
    goals: [{position: [12.5, 7.0], reward: 10}]   # map-frame metres; none: a goal is given from outside;
                                                   # candidate: true marks a candidate goal (each episode is toward one of them)
    starts: [[2.0, 2.0], [25.0, 12.0]]             # map-frame metres; default: every free cell without reward
    dynamics: {floor: {slip: 0.1}, slow: {slip: 0.6}}  # optional true dynamics (simulation)
    name: depot

Coarsening (:func:`coarsen`).  Person cell ``(row, col)`` (row 0 at the top, like the
image) covers the pixels whose centres lie in it; the grid starts at the map's origin
(its bottom-left corner), and cells at the top and right edges may cover fewer pixels
or reach past the image (pixels past it count as unknown).  A pixel is a *wall* if its
value is 100, *unknown* if -1 and *free* otherwise.

- A cell is in the person's world when at least ``min_free_share`` of the pixels it
  covers are free; otherwise it is a wall if it covers any wall pixel, else outside.
- Its tile type is the most frequent region label among its free pixels (the first label
  in the legend's order on ties), ``default_tile`` where no free pixel is labelled.
- A move between two neighbouring world cells is closed when the straight line between
  their centres crosses a wall pixel (so a wall thinner than a cell still separates the
  cells on its two sides); a move into a wall or outside cell is closed too.
- Doorways: a doorway at least one cell wide always keeps a centre line through it; a
  narrower one stays open only if a line between centres passes through it and the cells
  on both sides keep ``min_free_share`` free pixels, so at 0.5 m cells a 0.8 m door may
  close.  Use a smaller ``cell_size`` where that matters, and check the figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..bounds import load_yaml, read_text, short_repr, shorten
from ..errors import MapError, MissingGoalError, ParameterError
from ..gridworld import OUTSIDE, WALL, WORLD, TileMap, successors
from .checks import build_map, with_candidates
from .nav2 import OCCUPIED, UNKNOWN, Nav2Map, load_nav2_map, read_image

DEFAULT_CELL_SIZE = 0.5
"""Person-scale cell edge (m): about one step."""
MIN_FREE_SHARE = 0.5
"""Share of free pixels that makes a person cell part of the world."""
NO_REGION = -1


@dataclass(frozen=True)
class PersonGrid:
    """The coarse grid of a building map.

    Attributes:
        kind: ``kind[row, col]`` in {WORLD, WALL, OUTSIDE}; int8 (H, W), row 0 at the top.
        label: region label index per cell (into the region names), NO_REGION where none; int (H, W).
        closed: ``closed[row, col, m]``: move m (up, right, down, left) from that cell is impossible; bool (H, W, 4).
        cell_size: cell edge (m); origin: map-frame (x, y) of the grid's bottom-left corner (m).
        rows, cols: person row of every image row, person column of every image column (for the fine map).
    """

    kind: np.ndarray
    label: np.ndarray
    closed: np.ndarray
    cell_size: float
    origin: tuple[float, float]
    rows: np.ndarray
    cols: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the person grid."""
        return (int(self.kind.shape[0]), int(self.kind.shape[1]))

    def cell_of_point(self, x: float, y: float) -> tuple[int, int] | None:
        """Person cell (row, col) of a map-frame point, None off the grid."""
        col = math.floor((x - self.origin[0]) / self.cell_size)
        from_bottom = math.floor((y - self.origin[1]) / self.cell_size)
        H, W = self.shape
        if not (0 <= col < W and 0 <= from_bottom < H):
            return None
        return (H - 1 - from_bottom, col)


def coarse_axes(fine_shape: tuple[int, int], resolution: float, cell_size: float) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Person row of every image row and person column of every image column, and the person grid's shape.

    Pixel centres are measured from the map's bottom-left corner: column j at
    ``(j + 0.5) resolution``, image row i at ``(H - i - 0.5) resolution``.
    """
    H, W = fine_shape
    ratio = resolution / cell_size
    width = max(1, math.ceil(W * ratio - 1e-9))
    height = max(1, math.ceil(H * ratio - 1e-9))
    cols = np.minimum(np.floor((np.arange(W) + 0.5) * ratio).astype(np.int64), width - 1)
    from_bottom = np.minimum(np.floor((H - np.arange(H) - 0.5) * ratio).astype(np.int64), height - 1)
    return height - 1 - from_bottom, cols, (height, width)


def _per_cell_counts(mask: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Number of True pixels per person cell; int (H, W)."""
    index = rows[:, None] * shape[1] + cols[None, :]
    return np.bincount(index[mask], minlength=shape[0] * shape[1]).reshape(shape)


def _majority(labels: np.ndarray, free: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], n: int) -> np.ndarray:
    """Most frequent label >= 0 among the free pixels of each cell (lowest index on ties), NO_REGION if none."""
    if n == 0:
        return np.full(shape, NO_REGION, dtype=np.int64)
    index = rows[:, None] * shape[1] + cols[None, :]
    use = free & (labels >= 0)
    counts = np.bincount(index[use] * n + labels[use], minlength=shape[0] * shape[1] * n).reshape(shape[0], shape[1], n)
    best = counts.argmax(axis=2)
    return np.where(counts.max(axis=2) > 0, best, NO_REGION)


def _centre_pixels(n_cells: int, cell_size: float, resolution: float, n_pixels: int) -> np.ndarray:
    """Image index (along one axis, from the origin side) of the pixel under each cell centre, clipped to the image."""
    centre = (np.arange(n_cells) + 0.5) * cell_size
    return np.clip(np.floor(centre / resolution).astype(np.int64), 0, n_pixels - 1)


def _closed_between_centres(wall: np.ndarray, kind: np.ndarray, cell_size: float, resolution: float) -> np.ndarray:
    """``closed[r, c, m]`` for moves up, right, down, left (see the module docstring); bool (H, W, 4)."""
    Hf, Wf = wall.shape
    H, W = kind.shape
    wall_up = wall[::-1]  # rows counted from the bottom, like the centres
    cx = _centre_pixels(W, cell_size, resolution, Wf)
    cy = _centre_pixels(H, cell_size, resolution, Hf)  # from the bottom
    along_x = np.concatenate([np.zeros((Hf, 1), dtype=np.int64), np.cumsum(wall_up, axis=1)], axis=1)
    along_y = np.concatenate([np.zeros((1, Wf), dtype=np.int64), np.cumsum(wall_up, axis=0)], axis=0)
    # right move of cell (from-bottom row b, col c): pixels cx[c]..cx[c+1] on pixel row cy[b]
    right = np.ones((H, W), dtype=bool)
    if W > 1:
        crossing = along_x[cy][:, cx[1:] + 1] - along_x[cy][:, cx[:-1]]
        right[:, :-1] = crossing > 0
    # up move (toward larger y) of cell (b, c): pixels cy[b]..cy[b+1] on pixel column cx[c]
    up = np.ones((H, W), dtype=bool)
    if H > 1:
        crossing = along_y[cy[1:] + 1][:, cx] - along_y[cy[:-1]][:, cx]
        up[:-1, :] = crossing > 0
    right, up = right[::-1], up[::-1]  # back to rows from the top
    closed = np.zeros((H, W, 4), dtype=bool)
    closed[:, :, 0] = up
    closed[:, :, 1] = right
    closed[:-1, :, 2] = up[1:, :]  # down from row r = up from row r + 1 (the row below)
    closed[-1, :, 2] = True
    closed[:, 1:, 3] = right[:, :-1]
    closed[:, 0, 3] = True
    blocked = kind != WORLD
    closed[blocked] = True
    closed[1:, :, 0] |= blocked[:-1, :]
    closed[:-1, :, 2] |= blocked[1:, :]
    closed[:, :-1, 1] |= blocked[:, 1:]
    closed[:, 1:, 3] |= blocked[:, :-1]
    return closed


def coarsen(
    values: np.ndarray,
    resolution: float,
    origin: tuple[float, float],
    *,
    cell_size: float = DEFAULT_CELL_SIZE,
    labels: np.ndarray | None = None,
    n_labels: int = 0,
    min_free_share: float = MIN_FREE_SHARE,
) -> PersonGrid:
    """The person grid of a fine occupancy map (module docstring).

    Args:
        values: occupancy per pixel, -1..100, row 0 at the top; (Hf, Wf).
        labels: region label per pixel (0..n_labels-1, NO_REGION for none); int (Hf, Wf).
    """
    if not cell_size >= resolution:
        raise MapError(f"cell_size {cell_size!r} m must be at least the map's resolution {resolution!r} m")
    rows, cols, shape = coarse_axes(values.shape, resolution, cell_size)
    wall = values == OCCUPIED
    free = (values != OCCUPIED) & (values != UNKNOWN)
    n_free = _per_cell_counts(free, rows, cols, shape)
    n_wall = _per_cell_counts(wall, rows, cols, shape)
    pixels_per_cell = (cell_size / resolution) ** 2
    kind = np.where(n_free >= min_free_share * pixels_per_cell, WORLD, np.where(n_wall > 0, WALL, OUTSIDE)).astype(np.int8)
    label = _majority(labels if labels is not None else np.full(values.shape, NO_REGION), free, rows, cols, shape, n_labels)
    closed = _closed_between_centres(wall, kind, cell_size, resolution)
    return PersonGrid(kind, label, closed, float(cell_size), (float(origin[0]), float(origin[1])), rows, cols)


def _legend_key(key: Any, source: str) -> tuple[int, ...]:
    """A legend key as a grey level (g,) or an RGB triple."""
    if isinstance(key, int) and not isinstance(key, bool) and 0 <= key <= 255:
        return (key,)
    if isinstance(key, str) and len(key) == 7 and key.startswith("#"):
        try:
            return (int(key[1:3], 16), int(key[3:5], 16), int(key[5:7], 16))
        except ValueError:
            pass
    raise MapError(f"{source}: region legend key {key!r} must be a grey level 0..255 or a colour '#rrggbb'")


def region_labels(path: Path, legend: dict[Any, Any], names: list[str], shape: tuple[int, int], source: str) -> np.ndarray:
    """Label index (into ``names``, extended in place with new tile types) per pixel of one region image.

    Every grey level (or colour) in the image must be in the legend; a legend value of None
    means "no region here".
    """
    channels, _ = read_image(path, source)
    if channels.shape[:2] != shape:
        raise MapError(
            f"{source}: region image {path.name!r} is {channels.shape[1]} x {channels.shape[0]} pixels, the map is {shape[1]} x {shape[0]}"
        )
    pixels = np.rint(channels * 255.0).astype(np.int64)
    grey = pixels.shape[2] == 1 or bool(np.all(pixels == pixels[:, :, :1]))
    code = pixels[:, :, 0] if grey else (pixels[:, :, 0] << 16) | (pixels[:, :, 1] << 8) | pixels[:, :, 2]
    table: dict[int, int] = {}
    for key, name in legend.items():
        parts = _legend_key(key, source)
        value = parts[0] if len(parts) == 1 else (parts[0] << 16) | (parts[1] << 8) | parts[2]
        if len(parts) == 1 and not grey:
            value = (value << 16) | (value << 8) | value
        if name is None:
            table[value] = NO_REGION
            continue
        if not isinstance(name, str) or not name:
            raise MapError(f"{source}: region legend value for {key!r} must be a tile-type name or ~, got {name!r}")
        if name not in names:
            names.append(name)
        table[value] = names.index(name)
    present = np.unique(code)
    missing = [int(v) for v in present if int(v) not in table]
    if missing:
        shown = missing[0] if grey else f"#{missing[0]:06x}"
        raise MapError(f"{source}: region image {path.name!r} has label {shown!r}, which its legend does not list")
    lookup_keys = np.array(sorted(table), dtype=np.int64)
    lookup_values = np.array([table[k] for k in lookup_keys], dtype=np.int64)
    return lookup_values[np.searchsorted(lookup_keys, code)]


def region_layers(nav2: Nav2Map, regions: list[tuple[Path, dict[Any, Any]]], source: str) -> tuple[np.ndarray, list[str]]:
    """Region label per pixel of a nav2 map (a later layer's label wins; NO_REGION where none;
    int (Hf, Wf)) and the region tile-type names in label order."""
    names: list[str] = []
    labels: np.ndarray = np.full(nav2.shape, NO_REGION, dtype=np.int64)
    for path, legend in regions:
        layer = region_labels(path, legend, names, nav2.shape, source)
        labels = np.where(layer >= 0, layer, labels)
    return labels, names


def person_grid_of(
    nav2: Nav2Map, *, cell_size: float, regions: list[tuple[Path, dict[Any, Any]]], source: str
) -> tuple[PersonGrid, list[str]]:
    """The person grid of a nav2 map with region layers; the region tile-type names in label order."""
    labels, names = region_layers(nav2, regions, source)
    grid = coarsen(nav2.values, nav2.resolution, nav2.origin[:2], cell_size=cell_size, labels=labels, n_labels=len(names))
    return grid, names


BUILDING_KEYS = ("map", "cell_size", "default_tile", "regions", "goals", "starts", "dynamics", "avoid", "name")


@dataclass(frozen=True)
class Placement:
    """Where a person grid lies in the map frame, and the fine map it was built from.

    Attributes:
        cell_size: person cell edge (m); origin: map-frame (x, y) of the grid's bottom-left corner.
        fine: the building's nav2 map (occupancy per pixel, its resolution and origin).
        rows, cols: person row of every image row, person column of every image column.
        fine_tiles: the tile type of every free pixel's own region where its person cell is
            in the world, -1 elsewhere; int16 (Hf, Wf), or None (every pixel takes its cell's value).
        cell_tiles: the tile type of every person cell in the world, -1 elsewhere; int16 (H, W), or None.
    """

    cell_size: float
    origin: tuple[float, float]
    fine: Nav2Map
    rows: np.ndarray
    cols: np.ndarray
    fine_tiles: np.ndarray | None = None
    cell_tiles: np.ndarray | None = None

    def fine_values(self, coarse: np.ndarray) -> np.ndarray:
        """A per-person-cell array spread onto the fine map's pixels (image order); (Hf, Wf)."""
        return coarse[self.rows[:, None], self.cols[None, :]]

    def tile_values(self, coarse: np.ndarray) -> np.ndarray:
        """The value of each tile type in a per-person-cell grid of per-tile-type values (a
        capability map): the value of its world cells (the largest, the most restrictive, if
        they differ), -1 where one of them is -1 or no world cell has the type (no data are
        about it); int (K,) for the K tile types of :attr:`fine_tiles` and :attr:`cell_tiles`."""
        assert self.fine_tiles is not None and self.cell_tiles is not None
        K = int(max(self.fine_tiles.max(initial=-1), self.cell_tiles.max(initial=-1))) + 1
        t, v = self.cell_tiles.reshape(-1).astype(np.int64), np.asarray(coarse, dtype=np.int64).reshape(-1)
        world = t >= 0
        largest = np.full(K, UNKNOWN - 1, dtype=np.int64)
        np.maximum.at(largest, t[world], v[world])
        unknown = np.zeros(K, dtype=bool)
        np.logical_or.at(unknown, t[world], v[world] < 0)
        return np.where(unknown | (largest < 0), UNKNOWN, largest)

    def fine_capability(self, coarse: np.ndarray) -> np.ndarray:
        """A person-grid capability map on the fine map's pixels (image order), as a nav2
        costmap reads it: every occupied pixel 100 and every unknown pixel -1 (the fine
        map's own, so a wall thinner than a person cell stays a wall), every free pixel of a
        world cell the value of its own region's tile type (:meth:`tile_values`; -1 where
        that type is unknown), so a stairs strip thinner than a person cell never shows the
        floor's value, and any other free pixel the value of the person cell it lies in
        (a wall cell's 100, an outside cell's -1); int (Hf, Wf)."""
        coarse = np.asarray(coarse, dtype=np.int64)
        spread = self.fine_values(coarse)
        if self.fine_tiles is not None and self.cell_tiles is not None:
            own = self.tile_values(coarse)[np.maximum(self.fine_tiles, 0)]
            spread = np.where(self.fine_tiles >= 0, own, spread)
        values = self.fine.values
        return np.where(values == OCCUPIED, OCCUPIED, np.where(values == UNKNOWN, UNKNOWN, spread))


def _metres(value: Any, what: str, source: str) -> tuple[float, float]:
    ok = isinstance(value, (list, tuple)) and len(value) == 2
    if ok:
        ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not ok:
        raise MapError(f"{source}: {what} must be a map-frame point [x, y] in metres, got {short_repr(value)}")
    return float(value[0]), float(value[1])


def _cell_at(grid: PersonGrid, point: tuple[float, float], what: str, source: str) -> tuple[int, int]:
    cell = grid.cell_of_point(*point)
    if cell is None:
        raise MapError(f"{source}: {what} ({point[0]:g}, {point[1]:g}) m is off the map")
    if grid.kind[cell] != WORLD:
        kind = "a wall" if grid.kind[cell] == WALL else "unknown space"
        raise MapError(f"{source}: {what} ({point[0]:g}, {point[1]:g}) m is in {kind} (person cell {cell[0]}, {cell[1]})")
    return cell


MapGoal = tuple[float, float, float]
"""A goal given from outside a map: map-frame (x, y) in metres and its reward per step."""


def parse_map_goal(text: str, *, reward: float) -> MapGoal:
    """``"12.5,7"`` -> ``(12.5, 7.0, reward)``, ``"12.5,7:5"`` -> ``(12.5, 7.0, 5.0)``: a goal
    ``x,y[:reward]`` in map-frame metres (the CLI's ``--goal``), ``reward`` where none is given.

    Raises:
        ParameterError: naming the text.
    """
    point, _, reward_text = str(text).strip().partition(":")
    try:
        x, y = (float(v) for v in point.split(","))
        r = float(reward_text) if reward_text.strip() else float(reward)
        if not all(math.isfinite(v) for v in (x, y, r)) or r <= 0:
            raise ValueError
    except ValueError:
        raise ParameterError(f"goal {shorten(str(text))!r} must be x,y or x,y:reward (map-frame metres, a finite reward > 0)") from None
    return (x, y, r)


def parse_building(data: Any, source: str, base: Path, *, goal: MapGoal | None = None) -> TileMap:
    """A :class:`~irld_ros.core.gridworld.TileMap` from the building YAML structure (module
    docstring); relative image and map paths are relative to ``base``.

    ``goal`` (map-frame x, y and reward) replaces the YAML's ``goals``; a map with neither
    raises :class:`~irld_ros.core.errors.MissingGoalError` once everything else is checked."""
    if not isinstance(data, dict) or "map" not in data:
        raise MapError(f"{source}: a building map is a mapping with 'map' (a nav2 map YAML), got {short_repr(data)}")
    unknown = set(data) - set(BUILDING_KEYS)
    if unknown:
        raise MapError(f"{source}: unknown keys {short_repr(sorted(unknown, key=str))}; expected {', '.join(BUILDING_KEYS)}")
    if not isinstance(data["map"], str):
        raise MapError(f"{source}: 'map' must name a nav2 map YAML file, got {short_repr(data['map'])}")
    try:
        nav2 = load_nav2_map(base / data["map"])
    except MapError as exc:
        raise MapError(f"{source}: map {short_repr(data['map'])}: {exc}") from None
    cell_size = data.get("cell_size", DEFAULT_CELL_SIZE)
    if isinstance(cell_size, bool) or not isinstance(cell_size, (int, float)) or not math.isfinite(cell_size) or cell_size <= 0:
        raise MapError(f"{source}: cell_size must be a number of metres > 0, got {short_repr(cell_size)}")
    default_tile = data.get("default_tile", "floor")
    if not isinstance(default_tile, str) or not default_tile:
        raise MapError(f"{source}: default_tile must be a tile-type name, got {short_repr(default_tile)}")
    regions = data.get("regions", [])
    if not isinstance(regions, list) or not all(isinstance(r, dict) and set(r) == {"image", "legend"} for r in regions):
        raise MapError(f"{source}: 'regions' must be a list of {{image: file, legend: {{level: tile type}}}}, got {short_repr(regions)}")
    for r in regions:
        if not isinstance(r["image"], str) or not isinstance(r["legend"], dict):
            raise MapError(f"{source}: region {short_repr(r)} needs an image file name and a legend mapping")
    labels, region_names = region_layers(nav2, [(base / r["image"], r["legend"]) for r in regions], source)
    goals, candidates = _goals(data["goals"], source) if "goals" in data else (None, [])
    if goal is not None:
        goals, candidates = [goal], []
    starts = None
    if "starts" in data:
        if not isinstance(data["starts"], list) or not data["starts"]:
            raise MapError(f"{source}: 'starts' must be a non-empty list of [x, y] in metres, got {short_repr(data['starts'])}")
        starts = [_metres(p, "start", source) for p in data["starts"]]
    avoid = data.get("avoid")
    if avoid is not None and not (isinstance(avoid, list) and all(isinstance(n, str) for n in avoid)):
        raise MapError(f"{source}: 'avoid' must list tile types of the map, got {short_repr(avoid)}")
    return building_tile_map(
        nav2,
        labels,
        region_names,
        cell_size=float(cell_size),
        default_tile=default_tile,
        goals=goals,
        candidates=candidates,
        starts=starts,
        dynamics=data.get("dynamics"),
        avoid=avoid,
        name=str(data.get("name", base.joinpath(source).stem if source.endswith((".yaml", ".yml")) else "building")),
        source=source,
    )


def _goals(goals: Any, source: str) -> tuple[list[MapGoal] | None, list[MapGoal]]:
    """The YAML's ``goals`` as (x, y, reward) in map-frame metres: the goals (None if every one
    is a candidate) and the candidate goals (``candidate: true``)."""
    if not isinstance(goals, list) or not goals:
        raise MapError(f"{source}: 'goals' must list at least one {{position: [x, y], reward: r}} (IRLD needs the goal)")
    out: list[MapGoal] = []
    candidates: list[MapGoal] = []
    for g in goals:
        if not isinstance(g, dict) or not {"position", "reward"} <= set(g) <= {"position", "reward", "candidate"}:
            raise MapError(f"{source}: goal {short_repr(g)} must have exactly 'position' and 'reward' (and may have 'candidate')")
        reward = g["reward"]
        if isinstance(reward, bool) or not isinstance(reward, (int, float)) or not math.isfinite(reward):
            raise MapError(f"{source}: goal reward must be a finite number, got {short_repr(reward)}")
        if not isinstance(g.get("candidate", False), bool):
            raise MapError(f"{source}: goal 'candidate' must be true or false, got {short_repr(g['candidate'])}")
        (candidates if g.get("candidate", False) else out).append((*_metres(g["position"], "goal", source), float(reward)))
    return out or (None if candidates else out), candidates


def building_tile_map(
    nav2: Nav2Map,
    labels: np.ndarray,
    region_names: list[str],
    *,
    cell_size: float,
    default_tile: str,
    goals: list[MapGoal] | None,
    candidates: list[MapGoal] | tuple[()] = (),
    starts: list[tuple[float, float]] | None = None,
    dynamics: Any = None,
    avoid: list[str] | None = None,
    name: str,
    source: str,
) -> TileMap:
    """The person-scale :class:`~irld_ros.core.gridworld.TileMap` of a fine occupancy map and its
    region labels: :func:`coarsen` (module docstring), each cell's tile type its majority region
    label (``default_tile`` where none), goals and starts in map-frame metres, placed on the fine
    map (:class:`Placement`).  A building YAML and the node's ``map`` + ``regions`` topics both
    make their maps here.

    Args:
        nav2: the fine map (occupancy -1..100 per pixel, resolution, origin).
        labels: region label per pixel (index into ``region_names``, NO_REGION for none); int (Hf, Wf).
        goals: (x, y, reward) each; None: the map has none, and once the grid is built
            :class:`~irld_ros.core.errors.MissingGoalError` says so (unless it has candidates).
        candidates: candidate goals (x, y, reward) each (:attr:`~irld_ros.core.gridworld.TileMap.candidates`).
        starts: (x, y) each, None = :func:`reaching_starts`.
        dynamics, avoid, name: as in the building YAML.

    Raises:
        MapError: naming ``source`` and the first problem (a goal or start in a wall, in
            unknown space or off the map, an ``avoid`` not among the tile types, ...).
    """
    try:
        grid = coarsen(nav2.values, nav2.resolution, nav2.origin[:2], cell_size=cell_size, labels=labels, n_labels=len(region_names))
    except MapError as exc:
        raise MapError(f"{source}: {exc}") from None
    names = [default_tile] + [n for n in region_names if n != default_tile]
    to_name = np.array([names.index(n) for n in region_names] + [0], dtype=np.int64)  # NO_REGION (-1) -> default
    tiles = to_name[grid.label]
    if goals is None and not candidates:
        raise MissingGoalError(
            f"{source}: the map has no goal, and IRLD needs one: give it in map-frame metres"
            " (--goal X,Y on the command line, the goal topic to the node)"
        )
    rewards = np.zeros(grid.shape)
    goal_cells = [(*_cell_at(grid, (x, y), "goal", source), float(w)) for x, y, w in goals or []]
    for r, c, reward in goal_cells:
        rewards[r, c] += reward
    candidate_cells = [(*_cell_at(grid, (x, y), "candidate goal", source), float(w)) for x, y, w in candidates]
    start_cells = None if starts is None else np.array([_cell_at(grid, p, "start", source) for p in starts], dtype=np.int64)
    tile_map = build_map(
        tiles,
        names,
        with_candidates(rewards, candidate_cells),
        starts=start_cells,
        wrap=False,
        dynamics_spec=dynamics,
        name=name,
        source=source,
        closed=grid.closed,
        kind=grid.kind,
        placement=Placement(grid.cell_size, grid.origin, nav2, grid.rows, grid.cols, *_tiles_of_pixels(nav2, grid, to_name[labels], tiles)),
    )
    if avoid is not None:
        if not all(n in names for n in avoid):
            raise MapError(f"{source}: 'avoid' must list tile types of the map {short_repr(names)}, got {short_repr(avoid)}")
        tile_map = replace(tile_map, avoid=tuple(avoid))
    if start_cells is None:
        tile_map = replace(tile_map, starts=reaching_starts(tile_map))
    if candidate_cells:
        tile_map = replace(tile_map, rewards=rewards, candidates=tuple((int(r), int(c), w) for r, c, w in candidate_cells))
    return replace(tile_map, goals=tuple((int(r), int(c), w) for r, c, w in goal_cells))


def _tiles_of_pixels(nav2: Nav2Map, grid: PersonGrid, pixel_tiles: np.ndarray, tiles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:attr:`Placement.fine_tiles` and :attr:`Placement.cell_tiles` of a building's pixel and cell tile types."""
    in_world = grid.kind[grid.rows[:, None], grid.cols[None, :]] == WORLD
    free = (nav2.values != OCCUPIED) & (nav2.values != UNKNOWN)
    fine_tiles = np.where(free & in_world, pixel_tiles, -1).astype(np.int16)
    return fine_tiles, np.where(grid.kind == WORLD, tiles, -1).astype(np.int16)


def reaching_starts(tile_map: TileMap) -> np.ndarray:
    """The default starts of a building: every unrewarded world cell, not of a tile type the
    person avoids, from which a rewarded cell can be reached (so a person never starts inside
    a closed room); int (n, 2) of (row, col)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order

    succ = successors(tile_map)
    S = tile_map.n_states
    # reversed graph: an edge s' -> s for every move s -> s'
    reverse = csr_matrix((np.ones(succ.size, dtype=np.int8), (succ.reshape(-1), np.repeat(np.arange(S), succ.shape[1]))), shape=(S, S))
    goals = np.flatnonzero(tile_map.reward_of_state > 0)
    reached = np.zeros(S, dtype=bool)
    for g in goals:
        if not reached[g]:
            reached[breadth_first_order(reverse, int(g), directed=True, return_predecessors=False)] = True
    free = reached & (tile_map.reward_of_state <= 0) & tile_map.in_world.reshape(-1)
    if tile_map.avoid:
        free &= ~np.isin(tile_map.tile_of_state, [tile_map.tile_names.index(n) for n in tile_map.avoid])
    cells = np.flatnonzero(free)
    if not cells.size:
        raise MapError(f"{tile_map.name}: no unrewarded cell of the world can reach a goal")
    return np.stack(np.divmod(cells, tile_map.shape[1]), axis=1).astype(np.int64)


def load_building_map(path: str | Path, *, goal: MapGoal | None = None) -> TileMap:
    """Read a building YAML file (module docstring) within the bounds of :mod:`irld_ros.core.bounds`;
    ``goal`` as in :func:`parse_building`."""
    p = Path(path)
    source = shorten(str(p))
    data = load_yaml(read_text(p, "building map", MapError), source, MapError)
    return parse_building(data, str(p), p.parent, goal=goal)


def bare_nav2_building(path: str | Path) -> dict[str, Any]:
    """The building map a bare nav2 map_server YAML stands for: ``{map: <that file>}``, every
    default (``cell_size`` 0.5 m, one tile type ``default_tile`` floor; occupied pixels walls,
    unknown pixels outside) and no goal (:func:`parse_building`'s ``goal`` gives it)."""
    return {"map": Path(path).name}


def is_building_yaml(data: Any) -> bool:
    """Whether loaded YAML is a building map (it names a nav2 ``map``) rather than a core grid map."""
    return isinstance(data, dict) and "map" in data and "tiles" not in data


def is_bare_nav2_yaml(data: Any) -> bool:
    """Whether loaded YAML is a nav2 map_server YAML itself (it has an ``image``, no ``map`` or ``tiles``)."""
    return isinstance(data, dict) and "image" in data and "map" not in data and "tiles" not in data
