"""The YAML grid map format: a :class:`~irld_ros.core.gridworld.TileMap` written cell by cell.

The format (all keys but ``tiles`` and ``legend`` optional)::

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
candidate goals (:attr:`~irld_ros.core.gridworld.TileMap.candidates`) are not added to ``rewards``: the task of
candidate g is ``rewards`` plus g's reward at its cell (:func:`~irld_ros.core.tasks.candidate_union`).  The other
goals are added to ``rewards`` and kept as :attr:`~irld_ros.core.gridworld.TileMap.goals`: an episode's own goal
replaces them, and several with no goal per episode are read as candidates
(:func:`~irld_ros.core.tasks.goals_as_candidates`).  A map whose
positive rewards cannot be reached from any start is rejected.  Every map is within the
bounds of :mod:`irld_ros.core.bounds` (at most ``MAX_CELLS`` cells and ``MAX_TILE_TYPES``
tile types, names of at most ``MAX_NAME_CHARS``, a YAML file within the node and alias
bounds), checked before any per-cell work (:mod:`.checks`).  A map file of this format,
a building map or a bare nav2 map is read by :func:`~irld_ros.core.maps.load.load_map`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..bounds import MAX_TILE_TYPES, check_cells, short_repr, shorten
from ..errors import MapError
from ..gridworld import ACTIONS, OUTSIDE, WALL, WORLD, TileMap, closed_into
from .checks import build_map, check_tile_type_name, default_starts, with_candidates

MAP_KEYS = ("tiles", "legend", "rewards", "goals", "starts", "wrap", "dynamics", "avoid", "cells", "closed", "name")
"""The keys of the YAML map format."""
GOAL_KEYS = ("cell", "reward", "candidate")
CELL_CHARS = {".": WORLD, "#": WALL, "?": OUTSIDE}
"""``cells`` characters: part of the person's world, a wall, outside the map."""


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


def parse_map(data: Any, source: str = "map") -> TileMap:
    """Build a :class:`~irld_ros.core.gridworld.TileMap` from the documented YAML structure (already loaded).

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
    listed: list[tuple[int, int, float]] = []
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
            listed.append((r, c, float(reward)))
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
    if listed:
        tile_map = replace(tile_map, goals=tuple(listed))
    return tile_map if avoid is None else replace(tile_map, avoid=tuple(avoid))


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

    ``starts`` is left out when it is the default (every cell with reward <= 0), the goals
    the map lists (:attr:`~irld_ros.core.gridworld.TileMap.goals`) are written as ``goals``
    and the rest of its rewards as ``rewards``, and a map of more than
    :data:`DENSE_REWARD_CELLS` cells gives its rewards as ``goals``, so a map built from an
    OccupancyGrid stays small.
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
    rewards = np.array(tile_map.rewards, dtype=np.float64)
    for r, c, w in tile_map.goals:
        rewards[r, c] -= w
    goals = [{"cell": [int(r), int(c)], "reward": float(w)} for r, c, w in tile_map.goals]
    if tile_map.n_states <= DENSE_REWARD_CELLS:
        data["rewards"] = rewards.tolist()
        if goals:
            data["goals"] = goals
    else:
        goals = [{"cell": [int(r), int(c)], "reward": float(tile_map.rewards[r, c])} for r, c in np.argwhere(tile_map.rewards != 0)]
        data["goals"] = goals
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
