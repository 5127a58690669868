"""Grid worlds of the thesis (Chapter 2, "Model Description") and the YAML map format.

A :class:`TileMap` is an H x W grid; each cell has one of K tile types (land, pit, mud,
...) and a known reward (the thesis's "texture map").  States are cells in row-major
order, ``s = row * W + col``.  There are five actions and five relative outcomes in the
same order, :data:`ACTIONS` = (up, right, down, left, stay).  Edges wrap around as in the
thesis; with ``wrap=False`` the edge is a wall and moving off it means staying.

The YAML map format (all keys but ``tiles`` and ``legend`` optional)::

    tiles: ["LLLLL", "LPPPL", "LPLPL", "LPPPL", "LLLLL"]  # rows, top first
    legend: {L: land, P: pit, M: mud}                      # char -> tile-type name
    rewards: [[0, 0, 0, 0, 0], ...]                        # per-cell reward, H x W
    goals: [{cell: [2, 2], reward: 10}]                    # added to rewards (row, col)
    # a goal with `candidate: true` is a candidate: each episode's goal is one of them, not known which
    starts: [[0, 0], [4, 4]]                               # start cells (row, col)
    wrap: true                                             # false: the edge is a wall
    dynamics:                                              # true dynamics per tile type
      land: {slip: 0.2}
      pit: stuck
      mud: {table: [[...5 outcome probs...], ...5 actions]}
    avoid: [pit]                                           # tile types the simulated person never enters
    cells: [".....", ".###.", ...]                         # optional: '.' world, '#' wall, '?' outside (never entered)
    closed: [[2, 1, right], ...]                           # optional: moves a wall between two cells closes
    name: my_map                                           # optional label

Either ``rewards`` or ``goals`` (or both) must give some cell a reward (candidates count);
candidate goals (:attr:`TileMap.candidates`) are not added to ``rewards``: the task of
candidate g is ``rewards`` plus g's reward at its cell (:func:`~irld_ros.core.tasks.candidate_union`).  A map whose
positive rewards cannot be reached from any start is rejected.  Every map is within the
bounds of :mod:`irld_ros.core.bounds` (at most ``MAX_CELLS`` cells and ``MAX_TILE_TYPES``
tile types, names of at most ``MAX_NAME_CHARS``, a YAML file within the node and alias
bounds), checked before any per-cell work.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .bounds import MAX_TILE_TYPES, check_cells, check_name, load_yaml, read_text, short_repr, shorten
from .errors import MapError

ACTIONS: tuple[str, ...] = ("up", "right", "down", "left", "stay")
"""Action (and relative outcome) names; index ``a`` (or ``o``) into every array."""
N_ACTIONS = len(ACTIONS)
N_OUTCOMES = len(ACTIONS)
STAY = 4
CELL_KINDS: tuple[str, ...] = ("world", "wall", "outside")
"""Kinds of a cell (:attr:`TileMap.kind`): part of the person's world, a wall, outside the map."""
WORLD, WALL, OUTSIDE = 0, 1, 2
MOVES: np.ndarray = np.array([(-1, 0), (0, 1), (1, 0), (0, -1), (0, 0)], dtype=np.int64)
"""``MOVES[o] = (d_row, d_col)`` of relative outcome ``o``; up is toward row 0."""
LAND_SLIP = 0.2
"""The thesis's slip factor of land: the intended move happens with 1 - slip (Chapter 2)."""


@dataclass(frozen=True)
class TileMap:
    """A grid world: tile types, the known reward per cell, starts and true dynamics.

    Attributes:
        tiles: ``tiles[r, c]`` = tile-type index in ``tile_names``; int array (H, W).
        tile_names: names of the K tile types, e.g. ``("land", "pit")``.
        rewards: ``rewards[r, c]`` = known reward R(s) per step in that cell; (H, W).
        starts: ``starts[i] = (row, col)`` of the i-th start cell of demonstrations; int array (n_starts, 2).
        wrap: wrap-around edges (thesis) if True, walls if False.
        dynamics_spec: the true dynamics per tile-type name as in the YAML format
            (``"stuck"``, ``{"slip": x}`` or ``{"table": 5x5}``), or None if unknown.
        name: a label for tables and figures.
        legend: tile-type name -> map character, for writing the map back to YAML.
        avoid: tile types the simulated person never enters (episodes that do are
            redrawn, :func:`~irld_ros.core.demos.simulate_demos`), or None if the map
            does not say (:func:`~irld_ros.core.demos.avoided_tile_types` then decides).
        closed: ``closed[r, c, m]``: move m (up, right, down, left) from cell (r, c) is
            impossible (a wall between the cells, or the next cell is not part of the
            person's world): that outcome stays in the cell, like the edge of a map
            without wrap-around; bool (H, W, 4), or None for none (the thesis's maps).
        kind: ``kind[r, c]`` in :data:`CELL_KINDS` order: part of the person's world, a wall,
            outside the map (unknown); int8 (H, W), or None when every cell is in the world.
            A wall or outside cell keeps a tile index but is never entered, started in or rewarded.
        placement: where the grid lies in the map frame and the fine map it was built from
            (:class:`irld_ros.core.maps.building.Placement`), or None (the node's parameters place it).
        candidates: candidate goals ((row, col, reward) each): every episode's goal is one of
            them, which one not known (:func:`~irld_ros.core.tasks.candidate_union`); () = none.
    """

    tiles: np.ndarray
    tile_names: tuple[str, ...]
    rewards: np.ndarray
    starts: np.ndarray
    wrap: bool = True
    dynamics_spec: dict[str, Any] | None = None
    name: str = "map"
    legend: dict[str, str] = field(default_factory=dict)
    avoid: tuple[str, ...] | None = None
    closed: np.ndarray | None = None
    kind: np.ndarray | None = None
    placement: Any = None
    candidates: tuple[tuple[int, int, float], ...] = ()

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the grid."""
        return (int(self.tiles.shape[0]), int(self.tiles.shape[1]))

    @property
    def n_states(self) -> int:
        """Number of states S = H * W."""
        return int(self.tiles.size)

    @property
    def n_tile_types(self) -> int:
        """Number of tile types K."""
        return len(self.tile_names)

    @property
    def tile_of_state(self) -> np.ndarray:
        """``tile_of_state[s]`` = tile-type index of state s; int array (S,)."""
        return self.tiles.reshape(-1)

    @property
    def reward_of_state(self) -> np.ndarray:
        """``reward_of_state[s]`` = R(s); float array (S,)."""
        return self.rewards.reshape(-1).astype(np.float64)

    def state_of(self, row: int, col: int) -> int:
        """State index of cell (row, col)."""
        return int(row) * self.shape[1] + int(col)

    def cell_of(self, state: int) -> tuple[int, int]:
        """Cell (row, col) of a state index."""
        return divmod(int(state), self.shape[1])

    @property
    def start_states(self) -> np.ndarray:
        """State indices of the start cells; int array (n_starts,)."""
        return (self.starts[:, 0] * self.shape[1] + self.starts[:, 1]).astype(np.int64)

    def with_dynamics(self, spec: dict[str, Any] | None) -> TileMap:
        """This map with another true-dynamics specification."""
        return replace(self, dynamics_spec=spec)

    @property
    def in_world(self) -> np.ndarray:
        """``in_world[r, c]``: the cell is part of the person's world; bool (H, W)."""
        return np.ones(self.shape, dtype=bool) if self.kind is None else self.kind == WORLD


def successors(tile_map: TileMap) -> np.ndarray:
    """Next state of every (state, relative outcome).

    Returns:
        ``succ[s, o]``: the state reached from s by relative move o; int array (S, 5).
        Without wrap-around a move off the grid stays in s, and so does a move that
        :attr:`TileMap.closed` closes.
    """
    H, W = tile_map.shape
    rows, cols = np.divmod(np.arange(H * W), W)
    r2 = rows[:, None] + MOVES[None, :, 0]
    c2 = cols[:, None] + MOVES[None, :, 1]
    if tile_map.wrap:
        r2 %= H
        c2 %= W
    else:
        off = (r2 < 0) | (r2 >= H) | (c2 < 0) | (c2 >= W)
        r2 = np.where(off, rows[:, None], r2)
        c2 = np.where(off, cols[:, None], c2)
    succ = (r2 * W + c2).astype(np.int64)
    if tile_map.closed is not None:
        here = np.arange(H * W)
        moves = tile_map.closed.reshape(H * W, 4)
        succ[:, :4] = np.where(moves, here[:, None], succ[:, :4])
    return succ


# ---------------------------------------------------------------------------- YAML

MAP_KEYS = ("tiles", "legend", "rewards", "goals", "starts", "wrap", "dynamics", "avoid", "cells", "closed", "name")
GOAL_KEYS = ("cell", "reward", "candidate")
CELL_CHARS = {".": WORLD, "#": WALL, "?": OUTSIDE}
"""``cells`` characters: part of the person's world, a wall, outside the map."""
"""The keys of the YAML map format."""


def _fail(source: str, message: str) -> MapError:
    return MapError(f"{source}: {message}")


def _cell(value: Any, shape: tuple[int, int], source: str, what: str) -> tuple[int, int]:
    if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise _fail(source, f"{what} must be a [row, col] pair of integers, got {short_repr(value)}")
    r, c = int(value[0]), int(value[1])
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise _fail(source, f"{what} {short_repr([r, c])} is outside the {shape[0]} x {shape[1]} grid")
    return r, c


def _tile_names(legend: Any, source: str) -> tuple[list[str], dict[str, int]]:
    """Tile-type names in legend order and char -> tile-type index, within the bounds."""
    if not isinstance(legend, dict) or not legend:
        raise _fail(source, f"'legend' must map characters to tile-type names, got {short_repr(legend)}")
    if len(legend) > MAX_TILE_TYPES:
        raise _fail(source, f"'legend' has {len(legend)} entries, more than the bound of {MAX_TILE_TYPES} tile types")
    names: dict[str, int] = {}
    index: dict[str, int] = {}
    for ch, name in legend.items():
        if not isinstance(ch, str) or len(ch) != 1 or not isinstance(name, str) or not name:
            raise _fail(source, f"legend entry {short_repr(ch)}: {short_repr(name)} must map one character to a name")
        check_tile_type_name(name, source)
        index[ch] = names.setdefault(name, len(names))
    return list(names), index


def check_tile_type_name(name: str, source: str) -> None:
    """Refuse a tile-type name that is too long or holds a comma (the separator of message layouts)."""
    check_name(name, f"{source}: tile-type name", MapError)
    if "," in name:
        raise _fail(source, f"tile-type name {short_repr(name)} contains a comma, which separates names in the node's messages")


def _tile_indices(rows: list[str], index: dict[str, int], source: str, what: str = "the legend") -> np.ndarray:
    """``tiles[r, c]`` = index of character ``rows[r][c]`` in ``index``, by array lookup; int (H, W)."""
    height, width = len(rows), len(rows[0])
    codes = np.array(rows, dtype=f"<U{width}").view(np.uint32).reshape(height, width)
    keys = np.array(sorted(ord(ch) for ch in index), dtype=np.uint32)
    values = np.array([index[chr(k)] for k in keys], dtype=np.int64)
    pos = np.minimum(np.searchsorted(keys, codes), len(keys) - 1)
    known = keys[pos] == codes
    if not known.all():
        i, j = np.unravel_index(int(np.argmin(known)), known.shape)
        raise _fail(source, f"unknown character {rows[i][j]!r} at row {i}, column {j}; {what} has {short_repr(sorted(index))}")
    return values[pos]


def _cell_kinds(rows: Any, shape: tuple[int, int], source: str) -> np.ndarray:
    """``cells`` rows ('.' world, '#' wall, '?' outside) as kinds; int8 (H, W)."""
    if not isinstance(rows, list) or len(rows) != shape[0] or not all(isinstance(r, str) and len(r) == shape[1] for r in rows):
        raise _fail(source, f"'cells' must be {shape[0]} strings of {shape[1]} characters like 'tiles', got {short_repr(rows)}")
    return _tile_indices(rows, CELL_CHARS, source, "'cells'").astype(np.int8)


def _closed_moves(entries: Any, shape: tuple[int, int], source: str) -> np.ndarray:
    """``closed`` entries ``[row, col, move]`` as a (H, W, 4) bool array."""
    closed = np.zeros((*shape, 4), dtype=bool)
    if not isinstance(entries, list):
        raise _fail(source, f"'closed' must be a list of [row, col, move], got {short_repr(entries)}")
    for entry in entries:
        if not isinstance(entry, list) or len(entry) != 3 or entry[2] not in ACTIONS[:4]:
            raise _fail(source, f"closed move {short_repr(entry)} must be [row, col, one of {', '.join(ACTIONS[:4])}]")
        r, c = _cell(entry[:2], shape, source, "closed move cell")
        closed[r, c, ACTIONS.index(entry[2])] = True
    return closed


def closed_into(kind: np.ndarray, closed: np.ndarray | None = None) -> np.ndarray:
    """Closed moves with every move into a wall or outside cell (and every move of one) closed; bool (H, W, 4).

    Moves off the grid are left to :func:`successors` (edge or wrap-around)."""
    out = np.zeros((*kind.shape, 4), dtype=bool) if closed is None else closed.copy()
    blocked = kind != WORLD
    out[blocked] = True
    out[1:, :, 0] |= blocked[:-1, :]
    out[:-1, :, 2] |= blocked[1:, :]
    out[:, :-1, 1] |= blocked[:, 1:]
    out[:, 1:, 3] |= blocked[:, :-1]
    return out


def parse_map(data: Any, source: str = "map") -> TileMap:
    """Build a :class:`TileMap` from the documented YAML structure (already loaded).

    The grid's size (:data:`~irld_ros.core.bounds.MAX_CELLS`), the number of tile types
    (:data:`~irld_ros.core.bounds.MAX_TILE_TYPES`) and the names
    (:data:`~irld_ros.core.bounds.MAX_NAME_CHARS`) are checked before any per-cell work;
    the cells are then converted with array operations.

    Raises:
        MapError: naming the first problem found and the offending value.
    """
    source = shorten(source)
    if not isinstance(data, dict):
        raise _fail(source, f"a map must be a mapping with 'tiles' and 'legend', got {type(data).__name__}")
    unknown = set(data) - set(MAP_KEYS)
    if unknown:
        raise _fail(source, f"unknown keys {short_repr(sorted(unknown, key=str))}; expected {', '.join(MAP_KEYS)}")
    rows = data.get("tiles")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, str) and r for r in rows):
        raise _fail(source, f"'tiles' must be a non-empty list of non-empty strings, got {short_repr(rows)}")
    width = len(rows[0])
    check_cells(len(rows), width, f"{source}: 'tiles'", MapError)
    for i, row in enumerate(rows):
        if len(row) != width:
            raise _fail(source, f"ragged rows: row {i} {short_repr(row)} has {len(row)} cells, row 0 has {width}")
    names, index = _tile_names(data.get("legend"), source)
    tiles = _tile_indices(rows, index, source)
    shape = (len(rows), width)

    rewards: np.ndarray = np.zeros(shape, dtype=np.float64)
    if "rewards" in data:
        try:
            given = np.array(data["rewards"], dtype=np.float64)
        except (TypeError, ValueError):
            raise _fail(source, f"'rewards' must be an H x W list of numbers, got {short_repr(data['rewards'])}") from None
        if given.shape != shape:
            raise _fail(source, f"'rewards' has shape {list(given.shape)}, the tiles have {list(shape)}")
        if not np.all(np.isfinite(given)):
            raise _fail(source, "'rewards' contains NaN or infinite values")
        rewards = given
    goals = data.get("goals", [])
    if not isinstance(goals, list):
        raise _fail(source, f"'goals' must be a list of {{cell: [row, col], reward: r}}, got {short_repr(goals)}")
    candidates: list[tuple[int, int, float]] = []
    for g in goals:
        if not isinstance(g, dict) or "cell" not in g or "reward" not in g or set(g) - set(GOAL_KEYS):
            raise _fail(source, f"goal {short_repr(g)} must have 'cell' and 'reward' (and may have 'candidate')")
        r, c = _cell(g["cell"], shape, source, "goal cell")
        reward = g["reward"]
        if isinstance(reward, bool) or not isinstance(reward, (int, float)) or not np.isfinite(reward):
            raise _fail(source, f"goal reward must be a finite number, got {short_repr(reward)}")
        if not isinstance(g.get("candidate", False), bool):
            raise _fail(source, f"goal 'candidate' must be true or false, got {short_repr(g['candidate'])}")
        if g.get("candidate", False):
            candidates.append((r, c, float(reward)))
        else:
            rewards[r, c] += float(reward)
    if "rewards" not in data and not goals:
        raise _fail(source, "missing rewards: give 'rewards' (H x W) or 'goals'; IRLD needs the goal")

    wrap = data.get("wrap", True)
    if not isinstance(wrap, bool):
        raise _fail(source, f"'wrap' must be true or false, got {short_repr(wrap)}")
    starts: np.ndarray | None
    if "starts" in data:
        if not isinstance(data["starts"], list) or not data["starts"]:
            raise _fail(source, f"'starts' must be a non-empty list of [row, col], got {short_repr(data['starts'])}")
        starts = np.array([_cell(s, shape, source, "start") for s in data["starts"]], dtype=np.int64)
    else:
        starts = None
    spec = data.get("dynamics")
    if spec is not None:
        if not isinstance(spec, dict):
            raise _fail(source, f"'dynamics' must map tile-type names to specs, got {short_repr(spec)}")
        extra = set(spec) - set(names)
        if extra:
            raise _fail(
                source, f"'dynamics' names tile types {short_repr(sorted(extra, key=str))} that are not in the legend {short_repr(names)}"
            )
    name = data.get("name", Path(source).stem if source.endswith((".yaml", ".yml")) else "map")
    if isinstance(name, (dict, list)) or name is None:
        raise _fail(source, f"'name' must be a string, got {short_repr(name)}")
    legend = {name: ch for ch, name in reversed(list(data["legend"].items()))}
    avoid = data.get("avoid")
    if avoid is not None:
        if not isinstance(avoid, list) or not all(isinstance(n, str) for n in avoid):
            raise _fail(source, f"'avoid' must be a list of tile-type names, got {short_repr(avoid)}")
        unknown_types = [n for n in avoid if n not in names]
        if unknown_types:
            raise _fail(source, f"'avoid' names tile types {short_repr(unknown_types)} that are not in the legend {short_repr(names)}")
    kind = _cell_kinds(data["cells"], shape, source) if "cells" in data else None
    closed = _closed_moves(data["closed"], shape, source) if "closed" in data else None
    if kind is not None:
        closed = closed_into(kind, closed)
    tile_map = build_map(
        tiles,
        names,
        with_candidates(rewards, candidates),  # checked (and the default starts drawn) with the candidates rewarded
        starts=starts,
        wrap=wrap,
        dynamics_spec=spec,
        name=str(name),
        legend=legend,
        source=source,
        closed=closed,
        kind=kind,
    )
    if candidates:
        tile_map = replace(tile_map, rewards=rewards, candidates=tuple(candidates))
    return tile_map if avoid is None else replace(tile_map, avoid=tuple(avoid))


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
    """A :class:`TileMap` from arrays, checked: the bounds first, then tile indices, rewards,
    starts (default :func:`default_starts`) and a reachable goal.

    Args:
        tiles: tile-type index per cell, int (H, W); rewards: R per cell, float (H, W).
        starts: (n, 2) start cells (row, col); None = every cell with reward <= 0 (in the world).
        closed, kind, placement: as :class:`TileMap`'s; a start or a reward outside the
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


def load_map(path: str | Path, *, goal: Any = None) -> TileMap:
    """Read a map YAML file, within the bounds of :mod:`irld_ros.core.bounds`: the documented
    grid format, a building map that names a nav2 map (:mod:`irld_ros.core.maps.building`), or a
    bare nav2 map_server YAML, read as the building map ``{map: <that file>}`` with the defaults.

    Args:
        goal: map-frame ``(x, y, reward)`` (:data:`~irld_ros.core.maps.building.MapGoal`),
            replacing a building map's goals; a nav2 map has none of its own (without ``goal``:
            :class:`~irld_ros.core.errors.MissingGoalError`).  A grid map refuses it (its goals are cells).
    """
    from .maps.building import bare_nav2_building, is_bare_nav2_yaml, is_building_yaml, parse_building

    text = read_text(path, "map file", MapError)
    data = load_yaml(text, f"map file {shorten(str(path))!r}", MapError)
    if is_bare_nav2_yaml(data):
        data = bare_nav2_building(path)
    if is_building_yaml(data):
        return parse_building(data, str(path), Path(path).parent, goal=goal)
    if goal is not None:
        raise _fail(shorten(str(path)), "a goal in metres needs a nav2 or building map; a grid map's goals are cells in its YAML")
    return parse_map(data, source=str(path))


def _rows_text(tile_map: TileMap, chars: dict[str, str]) -> list[str]:
    """The ``tiles`` rows of a map: one character per cell by array lookup."""
    codes = np.array([ord(chars[n]) for n in tile_map.tile_names], dtype=np.uint32)[tile_map.tiles]
    width = tile_map.shape[1]
    return [str(row) for row in np.ascontiguousarray(codes).view(f"<U{width}").reshape(-1)]


DENSE_REWARD_CELLS = 1_000_000
"""Maps of at most this many cells write ``rewards`` per cell; larger ones write their
non-zero rewards as ``goals``, so that the file stays within
:data:`~irld_ros.core.bounds.MAX_YAML_NODES`."""


def map_to_dict(tile_map: TileMap) -> dict[str, Any]:
    """The documented YAML structure of a map (inverse of :func:`parse_map`).

    ``starts`` is left out when it is the default (every cell with reward <= 0), and a
    map of more than :data:`DENSE_REWARD_CELLS` cells gives its rewards as ``goals``, so
    a map built from an OccupancyGrid stays small.
    """
    chars = dict(tile_map.legend)
    for name in tile_map.tile_names:
        if name not in chars:
            candidate = name[0].upper()
            chars[name] = candidate if candidate not in chars.values() else chr(ord("A") + len(chars))
    data: dict[str, Any] = {
        "name": tile_map.name,
        "tiles": _rows_text(tile_map, chars),
        "legend": {chars[n]: n for n in tile_map.tile_names},
    }
    if tile_map.n_states <= DENSE_REWARD_CELLS:
        data["rewards"] = tile_map.rewards.tolist()
    else:
        cells = np.argwhere(tile_map.rewards != 0)
        data["goals"] = [{"cell": [int(r), int(c)], "reward": float(tile_map.rewards[r, c])} for r, c in cells]
    if tile_map.candidates:
        data.setdefault("goals", []).extend({"cell": [r, c], "reward": w, "candidate": True} for r, c, w in tile_map.candidates)
    if not np.array_equal(tile_map.starts, default_starts(tile_map.rewards, tile_map.in_world)):
        data["starts"] = tile_map.starts.tolist()
    if tile_map.kind is not None:
        kind_chars = np.array(sorted(CELL_CHARS, key=CELL_CHARS.__getitem__))
        data["cells"] = ["".join(row) for row in kind_chars[tile_map.kind]]
    if tile_map.closed is not None:
        implied = closed_into(tile_map.kind) if tile_map.kind is not None else np.zeros_like(tile_map.closed)
        data["closed"] = [[int(r), int(c), ACTIONS[int(m)]] for r, c, m in np.argwhere(tile_map.closed & ~implied)]
    data["wrap"] = tile_map.wrap
    if tile_map.avoid is not None:
        data["avoid"] = list(tile_map.avoid)
    if tile_map.dynamics_spec is not None:
        data["dynamics"] = tile_map.dynamics_spec
    return data


def save_map(tile_map: TileMap, path: str | Path) -> None:
    """Write a map as YAML in the documented format."""
    Path(path).write_text(yaml.dump(map_to_dict(tile_map), Dumper=_DUMPER, sort_keys=False))


_DUMPER: Any = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


# ---------------------------------------------------------------------- generators


def designed_map(*, slip: float = LAND_SLIP) -> TileMap:
    """The thesis's designed map (Fig. 2.1): a high-reward centre ringed by pits.

    7 x 7 with wrap-around.  The centre (3, 3) has reward 10 per step but is enclosed by
    a ring of pits; the four corners, which wrap around into one 2 x 2 block, have
    reward 2.  Starts are the land cells that no single slip can carry into a pit, so a
    person who knows pits are traps heads for the corners.
    """
    rows = ["LLLLLLL", "LLLLLLL", "LLPPPLL", "LLPLPLL", "LLPPPLL", "LLLLLLL", "LLLLLLL"]
    rewards = np.zeros((7, 7))
    rewards[3, 3] = 10.0
    for r, c in [(0, 0), (0, 6), (6, 0), (6, 6)]:
        rewards[r, c] = 2.0
    starts = [
        [r, c]
        for r in range(7)
        for c in range(7)
        if rows[r][c] == "L" and (r, c) != (3, 3) and rewards[r, c] == 0 and not (1 <= r <= 5 and 1 <= c <= 5)
    ]
    return parse_map(
        {
            "name": "designed",
            "tiles": rows,
            "legend": {"L": "land", "P": "pit"},
            "rewards": rewards.tolist(),
            "starts": starts,
            "wrap": True,
            "dynamics": {"land": {"slip": slip}, "pit": "stuck"},
        },
        source="designed",
    )


def unreachable_map(*, slip: float = LAND_SLIP) -> TileMap:
    """A map whose unobserved tile type cannot influence behaviour.

    5 x 16 with walls.  Starts and the goal (reward 10) are in the first five columns;
    the pits fill the last three columns, at least ten moves from any start or goal, so
    with gamma = 0.9 and a far-away, unrewarded pit region nothing the person does depends
    on what pits do.  An estimator must leave the pit dynamics at the prior.
    """
    rows = ["LLLLLLLLLLLLLPPP"] * 5
    rewards = np.zeros((5, 16))
    rewards[2, 1] = 10.0
    starts = [[r, c] for r in range(5) for c in range(5) if (r, c) != (2, 1)]
    return parse_map(
        {
            "name": "unreachable",
            "tiles": rows,
            "legend": {"L": "land", "P": "pit"},
            "rewards": rewards.tolist(),
            "starts": starts,
            "wrap": False,
            "dynamics": {"land": {"slip": slip}, "pit": "stuck"},
        },
        source="unreachable",
    )


def clustered_tiles(
    rng: np.random.Generator,
    shape: tuple[int, int],
    *,
    pit_fraction: float,
    clustering: float,
) -> np.ndarray:
    """Random land (0) / pit (1) tiles where like tiles cluster.

    The thesis's "clustering factor" c in [0, 1]: a white-noise field is mixed with its
    (wrap-around) neighbourhood average, ``field = (1 - c) * noise + c * smooth(noise)``,
    and the ``pit_fraction`` of cells with the highest field values become pits.  c = 0
    gives independent tiles; larger c gives blobs.  The number of pits is exactly
    ``round(pit_fraction * H * W)`` whatever the clustering.
    """
    noise = rng.standard_normal(shape)
    smooth = noise.copy()
    for _ in range(3):
        smooth = (smooth + sum(np.roll(smooth, shift, axis) for shift, axis in [(1, 0), (-1, 0), (1, 1), (-1, 1)])) / 5.0
    field = (1.0 - clustering) * noise / noise.std() + clustering * smooth / max(float(smooth.std()), 1e-12)
    n_pits = int(round(pit_fraction * field.size))
    tiles = np.zeros(field.size, dtype=np.int64)
    if n_pits:
        tiles[np.argsort(field, axis=None)[-n_pits:]] = 1
    return tiles.reshape(shape)


def land_components(tile_map: TileMap, land: int = 0) -> np.ndarray:
    """Connected-component label of each land state (4-neighbourhood); -1 elsewhere."""
    succ = successors(tile_map)
    tile = tile_map.tile_of_state
    label = np.full(tile_map.n_states, -1, dtype=np.int64)
    current = 0
    for s0 in range(tile_map.n_states):
        if tile[s0] != land or label[s0] >= 0:
            continue
        label[s0] = current
        queue = deque([s0])
        while queue:
            s = queue.popleft()
            for s2 in succ[s]:
                if tile[s2] == land and label[s2] < 0:
                    label[s2] = current
                    queue.append(int(s2))
        current += 1
    return label


def random_tile_map(
    rng: np.random.Generator,
    *,
    shape: tuple[int, int] = (8, 8),
    pit_fraction: float = 0.25,
    clustering: float = 0.8,
    n_goals: int = 2,
    goal_reward: float = 10.0,
    n_starts: int = 8,
    slip: float = LAND_SLIP,
    wrap: bool = True,
) -> TileMap:
    """One random clustered map: land/pit tiles, goals and starts on connected land.

    Goals and starts are drawn from the largest land component, so every start can
    reach a goal without entering a pit.  Whether a simulated person would still slip
    into pits is checked by the caller (see :func:`irld_ros.core.scenarios.random_map`).
    """
    if not 0.0 <= pit_fraction < 1.0:
        raise MapError(f"pit_fraction must be in [0, 1), got {pit_fraction!r}")
    if not 0.0 <= clustering <= 1.0:
        raise MapError(f"clustering factor must be in [0, 1], got {clustering!r}")
    tiles = clustered_tiles(rng, shape, pit_fraction=pit_fraction, clustering=clustering)
    base = TileMap(tiles=tiles, tile_names=("land", "pit"), rewards=np.zeros(shape), starts=np.zeros((1, 2), dtype=np.int64), wrap=wrap)
    label = land_components(base)
    counts = np.bincount(label[label >= 0]) if np.any(label >= 0) else np.array([0])
    main = int(np.argmax(counts))
    cells = np.flatnonzero(label == main)
    if cells.size < n_goals + n_starts:
        raise MapError(f"the largest land region has {cells.size} cells; {n_goals + n_starts} are needed")
    chosen = rng.choice(cells, size=n_goals + n_starts, replace=False)
    rewards = np.zeros(shape)
    for s in chosen[:n_goals]:
        rewards[divmod(int(s), shape[1])] = goal_reward
    starts = np.stack(np.divmod(chosen[n_goals:].astype(np.int64), shape[1]), axis=1)
    return TileMap(
        tiles=tiles,
        tile_names=("land", "pit"),
        rewards=rewards,
        starts=starts,
        wrap=wrap,
        dynamics_spec={"land": {"slip": slip}, "pit": "stuck"},
        name="random",
        legend={"land": "L", "pit": "P"},
    )
