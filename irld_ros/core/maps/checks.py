"""The checks every map passes, whatever its source, and :func:`build_map`, the checked
constructor each source ends in (the YAML grid format, a building map, the node's map
messages).

Every map is within the bounds of :mod:`irld_ros.core.bounds` (at most ``MAX_CELLS``
cells and ``MAX_TILE_TYPES`` tile types, names of at most ``MAX_NAME_CHARS``), checked
before any per-cell work; a start or a reward outside the person's world is refused, and
so is a map whose positive rewards cannot be reached from any start.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..bounds import MAX_TILE_TYPES, check_cells, check_name, short_repr, shorten
from ..errors import MapError
from ..gridworld import CELL_KINDS, OUTSIDE, WORLD, TileMap


def _fail(source: str, message: str) -> MapError:
    return MapError(f"{source}: {message}")


def check_tile_type_name(name: str, source: str) -> None:
    """Refuse a tile-type name that is too long or holds a comma (the separator of message layouts)."""
    check_name(name, f"{source}: tile-type name", MapError)
    if "," in name:
        raise _fail(source, f"tile-type name {short_repr(name)} contains a comma, which separates names in the node's messages")


def with_candidates(rewards: np.ndarray, candidates: list[tuple[int, int, float]]) -> np.ndarray:
    """``rewards`` with each candidate goal's reward added at its cell (a map's checks and default starts)."""
    out = np.array(rewards, dtype=np.float64)
    for r, c, reward in candidates:
        out[r, c] += reward
    return out


def build_map(
    tiles: np.ndarray,
    tile_names: list[str] | tuple[str, ...],
    rewards: np.ndarray,
    *,
    starts: np.ndarray | None = None,
    wrap: bool = True,
    dynamics_spec: dict[str, Any] | None = None,
    name: str = "map",
    legend: dict[str, str] | None = None,
    source: str = "map",
    closed: np.ndarray | None = None,
    kind: np.ndarray | None = None,
    placement: Any = None,
) -> TileMap:
    """A :class:`~irld_ros.core.gridworld.TileMap` from arrays, checked: the bounds first, then tile indices, rewards,
    starts (default :func:`default_starts`) and a reachable goal.

    Args:
        tiles: tile-type index per cell, int (H, W); rewards: R per cell, float (H, W).
        starts: (n, 2) start cells (row, col); None = every cell with reward <= 0 (in the world).
        closed, kind, placement: as :class:`~irld_ros.core.gridworld.TileMap`'s; a start or a reward outside the
            person's world is refused.

    Raises:
        MapError: naming ``source`` and the first problem.
    """
    source = shorten(source)
    tiles = np.asarray(tiles)
    if tiles.ndim != 2:
        raise _fail(source, f"tiles must be a 2-D grid, got {tiles.ndim} dimensions")
    check_cells(int(tiles.shape[0]), int(tiles.shape[1]), f"{source}: the grid", MapError)
    if not 1 <= len(tile_names) <= MAX_TILE_TYPES:
        raise _fail(source, f"a map has 1 to {MAX_TILE_TYPES} tile types, got {len(tile_names)}")
    for tile_name in tile_names:
        check_tile_type_name(tile_name, source)
    check_name(name, f"{source}: map name", MapError)
    tiles = tiles.astype(np.int64, copy=False)
    if tiles.min() < 0 or tiles.max() >= len(tile_names):
        raise _fail(source, f"tile indices must be in [0, {len(tile_names)}), got {int(tiles.min())} .. {int(tiles.max())}")
    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.shape != tiles.shape:
        raise _fail(source, f"rewards have shape {list(rewards.shape)}, the tiles have {list(tiles.shape)}")
    in_world = np.ones(tiles.shape, dtype=bool)
    if kind is not None:
        kind = np.asarray(kind, dtype=np.int8)
        if kind.shape != tiles.shape or kind.min() < WORLD or kind.max() > OUTSIDE:
            raise _fail(source, f"cell kinds must be {list(tiles.shape)} values in 0..{OUTSIDE}")
        in_world = kind == WORLD
        if not in_world.any():
            raise _fail(source, "no cell is part of the person's world (every cell is a wall or unknown)")
        bad = np.argwhere((rewards != 0) & ~in_world)
        if len(bad):
            r, c = (int(v) for v in bad[0])
            raise _fail(
                source, f"cell ({r}, {c}) has reward {rewards[r, c]:g} but is a {CELL_KINDS[kind[r, c]]}, not part of the person's world"
            )
    if closed is not None:
        closed = np.asarray(closed, dtype=bool)
        if closed.shape != (*tiles.shape, 4):
            raise _fail(source, f"closed moves must have shape {[*tiles.shape, 4]}, got {list(closed.shape)}")
    starts = default_starts(rewards, in_world) if starts is None else np.asarray(starts, dtype=np.int64).reshape(-1, 2)
    if not starts.size:
        raise _fail(source, "no 'starts' given and every cell is rewarded; give 'starts'")
    if kind is not None and not in_world[starts[:, 0], starts[:, 1]].all():
        r, c = (int(v) for v in starts[~in_world[starts[:, 0], starts[:, 1]]][0])
        raise _fail(source, f"start ({r}, {c}) is a {CELL_KINDS[kind[r, c]]}, not part of the person's world")
    tile_map = TileMap(
        tiles=tiles,
        tile_names=tuple(tile_names),
        rewards=rewards,
        starts=starts,
        wrap=wrap,
        dynamics_spec=dynamics_spec,
        name=name,
        legend=dict(legend or {}),
        closed=closed,
        kind=kind,
        placement=placement,
    )
    check_goal_reachable(tile_map, source)
    return tile_map


def default_starts(rewards: np.ndarray, in_world: np.ndarray | None = None) -> np.ndarray:
    """The start cells of a map that names none: every cell of the world with ``reward <= 0``,
    row-major; int (n, 2) of (row, col)."""
    free = rewards <= 0 if in_world is None else (rewards <= 0) & in_world
    cells = np.flatnonzero(free.reshape(-1))
    return np.stack(np.divmod(cells, rewards.shape[1]), axis=1).astype(np.int64, copy=False)


def check_goal_reachable(tile_map: TileMap, source: str = "map") -> None:
    """Raise MapError unless some rewarded cell can be reached from some start.

    Reachability ignores tile types (the true dynamics may be unknown), and the
    4-neighbourhood grid is connected with or without wrap-around, so every cell can be
    reached from every start: the check fails exactly when every cell has the same
    reward, so that behaviour says nothing.
    """
    rewards = tile_map.rewards
    best = float(rewards.max())
    if best <= float(rewards.min()):
        raise _fail(source, f"no reachable goal: every cell has the same reward {best:g}, so behaviour says nothing")
