"""One person, many tasks: episodes toward different goals on one map.

The dynamics belong to the person, the reward to the task.  Task t of a map is a
reward map ``R_t`` (S,); every episode carries its task (``Transitions.task``).  The
likelihood (eq. 2.10) then sums each episode's action terms under its own task's
soft-optimal policy, while the transition terms do not depend on the task:

    J(theta) = sum_t sum_{(s,a) in task t} log pi_theta^{R_t}(a | s)
             + sum_{(s,a,s')} log T_theta(s' | s, a) + log p(theta).

This is the single-task likelihood of a *task union* map: T disjoint copies of the
map, copy t rewarded by ``R_t``, state ``t * S + s`` being cell s under task t, and
transition (s, a, s') of task t read as ``(t S + s, a, t S + s')``.  The copies share
the tile types and hence theta, and no move leaves a copy, so the union's soft Bellman
fixed point is the T tasks' fixed points side by side, solved in one kernel (the
layout of :func:`~irld_ros.core.planning.task_union_kernel`: one gather and GEMM per
tile type and one sparse solve for all tasks); its exact adjoint is the sum of the
per-task adjoints.  :class:`TaskUnionMap` is that map, so every estimator, its exact
gradient and its Laplace step apply unchanged; with one task the union is the map.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import DemonstrationError, MapError, ParameterError
from .gridworld import TileMap, derived, successors

UNKNOWN_TASK = -1
"""The task of an episode whose goal is known only to be one of the map's tasks (the
candidates): the likelihood marginalises it (:mod:`irld_ros.core.estimators.candidates`).
On a map with :attr:`TaskUnionMap.candidate_sets`, task ``-(1 + k)`` is an episode for one
of the tasks of set k (:func:`candidate_task`)."""


def candidate_task(k: int) -> int:
    """The task code of an episode whose goal is one of candidate set ``k``: ``-(1 + k)`` (set 0 is :data:`UNKNOWN_TASK`)."""
    return -(1 + int(k))


@dataclass(frozen=True)
class TaskUnionMap(TileMap):
    """T copies of a map, copy t rewarded by ``task_rewards[t]`` (module docstring).

    The grid attributes (``tiles``, ``rewards``, ``starts``, ``shape``, ...) are the
    map's; the state attributes (``n_states``, ``tile_of_state``, ``reward_of_state``)
    are the union's, T * S states.

    Attributes:
        task_rewards: (T, S) reward map of each task.
        candidate_sets: the candidates of the episodes whose goal is hidden: an episode of
            task :func:`candidate_task` (k) is, with equal prior probability, for one of the
            tasks ``candidate_sets[k]``; () = every task is a candidate of task -1.
    """

    task_rewards: np.ndarray = field(default_factory=lambda: np.zeros((1, 0)))
    candidate_sets: tuple[tuple[int, ...], ...] = ()

    @property
    def n_tasks(self) -> int:
        """Number of tasks T."""
        return int(self.task_rewards.shape[0])

    @property
    def cells(self) -> int:
        """States S of one copy (the map's cells)."""
        return int(self.tiles.size)

    @property
    def n_states(self) -> int:
        """States of the union, T * S."""
        return self.n_tasks * self.cells

    @property
    def tile_of_state(self) -> np.ndarray:
        """Tile type of each union state; int array (T * S,)."""
        return np.tile(self.tiles.reshape(-1), self.n_tasks)

    @property
    def reward_of_state(self) -> np.ndarray:
        """``R_t(s)`` at union state ``t * S + s``; float array (T * S,)."""
        return np.asarray(self.task_rewards, dtype=np.float64).reshape(-1)

    def base(self) -> TileMap:
        """The map itself (one copy, its own rewards)."""
        fields = {name: getattr(self, name) for name in TileMap.__dataclass_fields__}
        return TileMap(**fields)


def task_union_map(tile_map: TileMap, task_rewards: np.ndarray, candidate_sets: tuple[tuple[int, ...], ...] = ()) -> TaskUnionMap:
    """The task union of ``tile_map`` with reward maps ``task_rewards`` (T, S) or (T, H, W)
    and the ``candidate_sets`` of its hidden-goal episodes (:class:`TaskUnionMap`).

    Raises:
        MapError: the reward maps do not fit the map, or are not finite, or a candidate set
            is empty or names a task the map does not have.
    """
    if isinstance(tile_map, TaskUnionMap):
        tile_map = tile_map.base()
    R = np.asarray(task_rewards, dtype=np.float64)
    S = tile_map.n_states
    if R.ndim == 3 and R.shape[1:] == tile_map.shape:
        R = R.reshape(R.shape[0], S)
    if R.ndim != 2 or R.shape[1] != S or R.shape[0] < 1:
        raise MapError(
            f"task reward maps must be (T, {S}) or (T, {tile_map.shape[0]}, {tile_map.shape[1]}) for this map, got shape {R.shape}"
        )
    if not np.all(np.isfinite(R)):
        raise MapError("task reward maps must be finite")
    sets = tuple(tuple(int(t) for t in c) for c in candidate_sets)
    for k, c in enumerate(sets):
        if not c or min(c) < 0 or max(c) >= R.shape[0]:
            raise MapError(f"candidate set {k} {list(c)} must name one or more of the {R.shape[0]} tasks")
    fields = {name: getattr(tile_map, name) for name in TileMap.__dataclass_fields__}
    return TaskUnionMap(**fields, task_rewards=R, candidate_sets=sets)


def goal_free_rewards(tile_map: TileMap) -> np.ndarray:
    """The map's rewards without the goals it lists (:attr:`~.gridworld.TileMap.goals`); (H, W)."""
    rewards = np.array(tile_map.rewards, dtype=np.float64)
    for r, c, reward in tile_map.goals:
        rewards[r, c] -= reward
    return rewards


def goal_task_rewards(tile_map: TileMap, goals: list[tuple[int, int, float]]) -> np.ndarray:
    """One reward map per goal: the map's rewards, the goals it lists replaced by ``reward``
    at the goal cell (:func:`goal_free_rewards`; a map that lists none keeps all its rewards);
    ``goals`` = [(row, col, reward)]; (T, S).

    Raises:
        MapError: a goal cell outside the grid, or a non-finite reward.
    """
    if not goals:
        raise MapError("a set of goals needs at least one goal")
    H, W = tile_map.shape
    base = goal_free_rewards(tile_map).reshape(-1)
    out = np.repeat(base[None], len(goals), axis=0)
    for t, (r, c, reward) in enumerate(goals):
        if not (0 <= int(r) < H and 0 <= int(c) < W):
            raise MapError(f"goal cell ({r}, {c}) is outside the {H} x {W} map")
        if not np.isfinite(reward):
            raise MapError(f"goal reward must be a finite number, got {reward!r}")
        out[t, int(r) * W + int(c)] += float(reward)
    return out


def goals_as_candidates(tile_map: TileMap) -> TileMap:
    """A map that lists several goals (:attr:`~.gridworld.TileMap.goals`), read where no
    episode says its own: every episode's goal is one of them, which one not known, so they
    become its candidates (after any it has) and leave its rewards; any other map unchanged."""
    if len(tile_map.goals) < 2:
        return tile_map
    goals = tuple(g for g in tile_map.goals if g not in tile_map.candidates)
    return replace(tile_map, rewards=goal_free_rewards(tile_map), goals=(), candidates=tile_map.candidates + goals)


def several_goals_note(tile_map: TileMap) -> str:
    """The one line that says a map's listed goals are taken as candidates (:func:`goals_as_candidates`); '' if they are not."""
    if len(tile_map.goals) < 2:
        return ""
    return (
        f"{tile_map.name}: the map lists {len(tile_map.goals)} goals and no episode says which it is for: each episode's"
        " goal is taken as hidden among them (candidates), not as one reward; mark them 'candidate: true' or record a goal per episode"
    )


def candidate_union(tile_map: TileMap) -> TaskUnionMap:
    """The task union of a map's candidate goals (:attr:`~.gridworld.TileMap.candidates`):
    task g is the map's rewards plus candidate g's reward at its cell
    (:func:`goal_task_rewards`), and one candidate set holds them all, so an episode of task
    :data:`UNKNOWN_TASK` is for one of them.

    Raises:
        MapError: the map has no candidates.
    """
    if not tile_map.candidates:
        raise MapError(f"{tile_map.name}: the map has no candidate goals")
    G = len(tile_map.candidates)
    return task_union_map(tile_map, goal_task_rewards(tile_map, list(tile_map.candidates)), (tuple(range(G)),))


def successor_table(tile_map: TileMap) -> np.ndarray:
    """``succ[s, o]`` of the map's states: :func:`~.gridworld.successors`, or for a
    :class:`TaskUnionMap` the map's table in each copy, offset by ``t * S``; (n_states, 5),
    read-only, built once per map object (:func:`~.gridworld.derived`)."""
    return derived(tile_map, "successor_table", lambda: read_only(_successor_table(tile_map)))


def _successor_table(tile_map: TileMap) -> np.ndarray:
    if not isinstance(tile_map, TaskUnionMap):
        return successors(tile_map)
    succ = successors(tile_map.base())
    offsets = (tile_map.cells * np.arange(tile_map.n_tasks, dtype=np.int64))[:, None, None]
    return (succ[None] + offsets).reshape(tile_map.n_states, -1)


def read_only(a: np.ndarray) -> np.ndarray:
    """``a``, no longer writeable (an array :func:`~.gridworld.derived` keeps for every fit of a map)."""
    a.flags.writeable = False
    return a


def task_of_transitions(task: np.ndarray, n_tasks: int) -> np.ndarray:
    """Validated task indices; (N,) int64.

    Raises:
        DemonstrationError: naming the first transition whose task is not 0..n_tasks-1.
    """
    task = np.asarray(task, dtype=np.int64)
    bad = np.flatnonzero((task < 0) | (task >= n_tasks))
    if bad.size:
        i = int(bad[0])
        if task[i] < 0:
            raise DemonstrationError(
                f"transition {i}: its goal is hidden among candidates (task {int(task[i])}), which only method ed marginalises"
            )
        what = "the map has one task (0)" if n_tasks == 1 else f"the map has {n_tasks} tasks (0..{n_tasks - 1})"
        raise DemonstrationError(f"transition {i}: task {int(task[i])} is out of range; {what}")
    return task


def in_union(tile_map: TileMap, s: np.ndarray, task: np.ndarray) -> np.ndarray:
    """Union state ``task * S + s`` of cell states ``s`` (states of a plain map unchanged)."""
    if not isinstance(tile_map, TaskUnionMap):
        task_of_transitions(task, 1)
        return np.asarray(s, dtype=np.int64)
    task = task_of_transitions(task, tile_map.n_tasks)
    return np.asarray(s, dtype=np.int64) + tile_map.cells * task


def split_tasks(tile_map: TaskUnionMap, X: np.ndarray) -> np.ndarray:
    """A per-union-state array (T * S, ...) as (T, S, ...): e.g. an estimate's Q, V or pi per task."""
    X = np.asarray(X)
    return X.reshape(tile_map.n_tasks, tile_map.cells, *X.shape[1:])


GOAL_REWARD = 10.0
"""Reward of a goal given without one (:func:`parse_goals`), the designed map's goal reward."""


def parse_goals(text: str) -> tuple[tuple[int, int, float], ...]:
    """``"3,3;0,3:5"`` -> ``((3, 3, GOAL_REWARD), (0, 3, 5.0))``: goals ``row,col[:reward]``
    separated by ``;`` (the cells are checked against a map by :func:`goal_task_rewards`).

    Raises:
        ParameterError: naming the first bad goal.
    """
    goals = []
    for item in str(text).split(";"):
        cell, _, reward_text = item.strip().partition(":")
        parts = cell.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            r, c = int(parts[0]), int(parts[1])
            reward = float(reward_text) if reward_text.strip() else GOAL_REWARD
            if r < 0 or c < 0 or not np.isfinite(reward):
                raise ValueError
        except ValueError:
            raise ParameterError(
                f"goal {item.strip()!r} must be row,col or row,col:reward (non-negative integers, a finite reward)"
            ) from None
        goals.append((r, c, reward))
    return tuple(goals)
