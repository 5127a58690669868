"""A building map at person scale: a nav2 map plus region layers, coarsened to the cells a
person crosses in one step.

The building YAML format (keys other than ``map`` optional)::

    map: depot.yaml                    # a nav2 map_server YAML (occupied = walls, unknown = outside)
    cell_size: 0.5                     # person-scale cell edge (m); default 0.5
    default_tile: floor                # tile type of free cells no region covers; default "floor"
    regions:                           # label images on the map's pixel grid, applied in order
      - image: depot_speed.pgm         # any image Pillow reads, same width and height as the map
        legend: {127: slow, 191: slow, 0: ~, 205: ~, 254: ~}  # grey level (or "#rrggbb") -> tile type; ~ = no region
    goals: [{position: [12.5, 7.0], reward: 10}]   # map-frame metres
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MapError
from .nav2 import OCCUPIED, UNKNOWN, Nav2Map, read_image

WORLD, WALL, OUTSIDE = 0, 1, 2
"""Cell kinds of a person grid: part of the person's world, a wall, outside the map (unknown)."""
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


def person_grid_of(
    nav2: Nav2Map, *, cell_size: float, regions: list[tuple[Path, dict[Any, Any]]], source: str
) -> tuple[PersonGrid, list[str]]:
    """The person grid of a nav2 map with region layers; the region tile-type names in label order."""
    names: list[str] = []
    labels: np.ndarray = np.full(nav2.shape, NO_REGION, dtype=np.int64)
    for path, legend in regions:
        layer = region_labels(path, legend, names, nav2.shape, source)
        labels = np.where(layer >= 0, layer, labels)
    grid = coarsen(nav2.values, nav2.resolution, nav2.origin[:2], cell_size=cell_size, labels=labels, n_labels=len(names))
    return grid, names
