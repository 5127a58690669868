"""The grid world of the thesis (Chapter 2, "Model Description"): the map type.

A :class:`TileMap` is an H x W grid; each cell has one of K tile types (land, pit, mud,
...) and a known reward (the thesis's "texture map").  States are cells in row-major
order, ``s = row * W + col``.  There are five actions and five relative outcomes in the
same order, :data:`ACTIONS` = (up, right, down, left, stay).  Edges wrap around as in the
thesis; with ``wrap=False`` the edge is a wall and moving off it means staying.  A cell is
part of the person's world, a wall or outside the map (:data:`CELL_KINDS`), and a move
between two cells may be closed (:func:`closed_into`).

This module imports no map format: the YAML grid format is :mod:`irld_ros.core.maps.grid_yaml`,
the checked constructor every format ends in :func:`irld_ros.core.maps.checks.build_map`,
the loader of map files :func:`irld_ros.core.maps.load.load_map` and the thesis's own maps
:mod:`irld_ros.core.maps.thesis`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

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
        goals: the goals the map lists ((row, col, reward) each), already added to ``rewards``:
            an episode's own goal replaces them (:func:`~irld_ros.core.tasks.goal_task_rewards`),
            and of several, with no goal per episode, each episode's goal is one of them, which
            one not known (:func:`~irld_ros.core.tasks.goals_as_candidates`); () = the map does not list them.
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
    goals: tuple[tuple[int, int, float], ...] = ()

    def __getstate__(self) -> dict[str, Any]:
        """The fields only: what :func:`derived` built for this object is not pickled (a
        fleet task ships the map, not its solver structure)."""
        return {k: v for k, v in self.__dict__.items() if k != DERIVED}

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


_T = TypeVar("_T")
DERIVED = "_derived"
"""Where :func:`derived` keeps what it built, in the map object's own ``__dict__``."""


def derived(tile_map: TileMap, key: str, build: Callable[[], _T]) -> _T:
    """``build()``, built once per map object and ``key`` and kept with the object: the
    structure every fit of the same map needs (its successor table, the solver's state
    layout) is then built by the first fit only, as a node's updates all fit one map.  A
    map is immutable (frozen; :func:`~dataclasses.replace` makes a new object, with nothing
    built), so what is kept holds as long as the object does."""
    cache: dict[str, Any] = tile_map.__dict__.setdefault(DERIVED, {})
    if key not in cache:
        cache[key] = build()
    return cache[key]  # type: ignore[no-any-return]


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
