"""The tasks of the node's person on one map: the goals their episodes were for.

The dynamics belong to the person, the goal to the episode (:mod:`irld_ros.core.tasks`).
An episode's task is the goal that was active when it began (rule 5 of
:mod:`irld_ros.core.pairing`), so a new ``goal`` message, or a map file whose goal was
edited, adds a task and never resets the person's data: the transition log and the
snapshot are keyed by the map without its goals (:func:`~irld_ros.node.persistence.map_fingerprint`).
A ``goal_candidates`` message makes the goal of the episodes that begin after it hidden
among its candidates: each candidate is a task, the set is a candidate set, and the
episodes carry its code :func:`~irld_ros.core.tasks.candidate_task` (k), marginalised over
the set alone (:mod:`irld_ros.core.estimators.candidates`); a ``goal`` message makes the
goal known again.

:class:`TaskTable` holds the distinct reward maps seen on the map, task 0 first, and the
candidate sets, and is kept beside the log as ``tasks.json`` (written atomically when a
task or set is added, before any transition of it is logged).  An update fits the tasks
the buffered transitions use (:meth:`TaskTable.fit_map`): one known task, the map with that
task's rewards; otherwise their task union, with the candidate sets used.  No rclpy.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.errors import IRLDError
from ..core.gridworld import TileMap
from ..core.observation import episodes_of_transitions
from ..core.tasks import candidate_task, goal_task_rewards, goals_as_candidates, task_union_map
from .persistence.files import _read_regular, atomic_write

if TYPE_CHECKING:
    from .ingest import Ingest

TASKS_NAME = "tasks.json"
"""The task table's file in the state directory."""
MAX_TASKS = 256
"""Distinct goals (and as many candidate sets) one map's table holds; beyond them a new one is refused (one sentence)."""
TASKS_VERSION = 1


def set_of_code(code: int) -> int:
    """The candidate set k of task code ``-(1 + k)`` (:func:`~irld_ros.core.tasks.candidate_task`)."""
    return -1 - int(code)


class TaskTable:
    """The reward maps (S,) of one map's tasks, task t = ``rewards[t]``, and its candidate
    sets, set k = ``candidate_sets[k]`` (task indices, in the order the candidates came)."""

    def __init__(self, rewards: list[np.ndarray] | None = None, candidate_sets: list[tuple[int, ...]] | None = None) -> None:
        self.rewards: list[np.ndarray] = [np.asarray(r, dtype=np.float64).reshape(-1) for r in rewards or []]
        self.candidate_sets: list[tuple[int, ...]] = [tuple(c) for c in candidate_sets or []]

    def __len__(self) -> int:
        return len(self.rewards)

    def find(self, rewards: np.ndarray) -> int | None:
        """The task with exactly these rewards, or None."""
        r = np.asarray(rewards, dtype=np.float64).reshape(-1)
        return next((t for t, known in enumerate(self.rewards) if known.shape == r.shape and np.array_equal(known, r)), None)

    def add(self, rewards: np.ndarray) -> int:
        """The task of ``rewards``, added at the end if new; IRLDError beyond :data:`MAX_TASKS`."""
        found = self.find(rewards)
        if found is not None:
            return found
        if len(self.rewards) >= MAX_TASKS:
            raise IRLDError(f"this map already has {MAX_TASKS} goals (tasks), the most one person's state keeps; reset to start over")
        self.rewards.append(np.asarray(rewards, dtype=np.float64).reshape(-1).copy())
        return len(self.rewards) - 1

    def add_candidates(self, rewards: list[np.ndarray]) -> int:
        """The task code of candidate goals ``rewards`` (each a task, added if new; the set
        added if new); IRLDError beyond :data:`MAX_TASKS` tasks or sets."""
        members = tuple(dict.fromkeys(self.add(r) for r in rewards))
        if members not in self.candidate_sets:
            if len(self.candidate_sets) >= MAX_TASKS:
                raise IRLDError(f"this map already has {MAX_TASKS} candidate sets, the most one person's state keeps; reset to start over")
            self.candidate_sets.append(members)
        return candidate_task(self.candidate_sets.index(members))

    def fit_map(self, tile_map: TileMap, task: np.ndarray) -> tuple[TileMap, dict[int, int]]:
        """The map an update fits for transitions of task codes ``task`` (N,), and each code's
        code in that map (tasks >= 0 and candidate sets' codes < 0): the known tasks and the
        members of the sets used, in table order.  One known task and no hidden goal gives
        ``tile_map`` with that task's rewards; otherwise their task union
        (:func:`~irld_ros.core.tasks.task_union_map`) with the sets used, renumbered."""
        codes = np.unique(task) if len(task) else np.zeros(1, dtype=np.int64)
        sets = [set_of_code(c) for c in codes if c < 0]
        if any(k >= len(self.candidate_sets) for k in sets) or (codes[-1] >= len(self.rewards)):
            raise IRLDError(
                f"transitions of task codes {codes.tolist()} but the task table has {len(self.rewards)} tasks and {len(self.candidate_sets)} candidate sets"
            )
        used = sorted({int(c) for c in codes if c >= 0} | {t for k in sets for t in self.candidate_sets[k]})
        renumber = {t: i for i, t in enumerate(used)}
        out = renumber | {candidate_task(k): candidate_task(i) for i, k in enumerate(sets)}
        if len(used) == 1 and not sets:
            rewards = self.rewards[used[0]].reshape(tile_map.shape)
            return (tile_map if np.array_equal(rewards, tile_map.rewards) else replace(tile_map, rewards=rewards, goals=())), out
        candidate_sets = tuple(tuple(renumber[t] for t in self.candidate_sets[k]) for k in sets)
        return task_union_map(tile_map, np.stack([self.rewards[t] for t in used]), candidate_sets), out

    # ------------------------------------------------------------ the file

    def to_dict(self, fingerprint: bytes) -> dict[str, Any]:
        """``tasks.json``: each task's non-zero rewards as flat state indices and values, and the candidate sets."""
        tasks = [{"states": np.flatnonzero(r).tolist(), "rewards": r[r != 0].tolist()} for r in self.rewards]
        sets = [list(c) for c in self.candidate_sets]
        return {"version": TASKS_VERSION, "map_sha256": fingerprint.hex(), "tasks": tasks, "candidate_sets": sets}

    def save(self, directory: str | Path, fingerprint: bytes) -> Path:
        """Atomically write ``tasks.json``; returns its path (``OSError`` if it cannot)."""
        path = Path(directory) / TASKS_NAME
        atomic_write(path, json.dumps(self.to_dict(fingerprint)).encode())
        return path

    @classmethod
    def load(cls, directory: str | Path, fingerprint: bytes, n_states: int) -> TaskTable:
        """The table of this map in ``directory``; empty if there is none, or it is for another
        map, or it does not read as one."""
        try:
            d = json.loads(_read_regular(Path(directory) / TASKS_NAME))
        except (OSError, ValueError):
            return cls()
        if not isinstance(d, dict) or d.get("version") != TASKS_VERSION or d.get("map_sha256") != fingerprint.hex():
            return cls()
        rewards = []
        try:
            for task in d["tasks"][:MAX_TASKS]:
                r = np.zeros(n_states)
                r[np.asarray(task["states"], dtype=np.int64)] = np.asarray(task["rewards"], dtype=np.float64)
                if not np.all(np.isfinite(r)):
                    return cls()
                rewards.append(r)
            sets = [tuple(int(t) for t in c) for c in d.get("candidate_sets", [])[:MAX_TASKS]]
        except (KeyError, TypeError, ValueError, IndexError):
            return cls()
        if any(not c or min(c) < 0 or max(c) >= len(rewards) for c in sets):
            return cls()
        return cls(rewards, sets)


def candidate_maps(tile_map: TileMap) -> list[TileMap]:
    """``tile_map`` with each of its candidate goals (:attr:`~irld_ros.core.gridworld.TileMap.candidates`)
    as its rewards: the tasks of a map file's candidates (:func:`~irld_ros.core.tasks.goal_task_rewards`)."""
    rewards = goal_task_rewards(tile_map, list(tile_map.candidates))
    return [replace(tile_map, rewards=r.reshape(tile_map.shape), candidates=(), goals=()) for r in rewards]


def map_task(tasks: TaskTable, tile_map: TileMap) -> int:
    """The task code of the episodes on ``tile_map`` before any goal message, added to
    ``tasks`` if new, as the node starts a map (:meth:`~irld_ros.node.storage.NodeStorage.start_map_task`):
    the task of its goal; for a map of candidate goals, or one that lists several goals
    (:func:`~irld_ros.core.tasks.goals_as_candidates`), their candidate set's code."""
    tile_map = goals_as_candidates(tile_map)
    if tile_map.candidates:
        return tasks.add_candidates([m.rewards for m in candidate_maps(tile_map)])
    return tasks.add(tile_map.rewards)


def update_inputs(ingest: Ingest, tasks: TaskTable) -> dict[str, Any]:
    """What an update fits (:class:`~irld_ros.node.worker.UpdateJob`'s ``tile_map`` and
    ``data``; with the observation model on ``pose_episodes``, ``geometry`` and
    ``pose_noise_std``; and while the goal is hidden among candidates, ``goal_candidates``:
    the fitted code of the current set and its members in the order they came): the
    buffer's transitions, weighted by the forgetting factor, on the map of the tasks they use
    (:meth:`TaskTable.fit_map`), task codes renumbered to match; the observation model's
    episodes are the buffer's poses (:func:`~irld_ros.core.observation.episodes_of_transitions`)."""
    assert ingest.tile_map is not None
    data = ingest.transitions()
    tile_map, codes = tasks.fit_map(ingest.tile_map, data.task)
    recode = np.vectorize(codes.__getitem__, otypes=[np.int64])
    out: dict[str, Any] = {"tile_map": tile_map, "data": replace(data, task=recode(data.task) if len(data) else data.task)}
    if ingest.task < 0 and ingest.task in codes:
        members = tuple(codes[t] for t in tasks.candidate_sets[set_of_code(ingest.task)])
        out["goal_candidates"] = (codes[ingest.task], members)
    s = ingest.settings
    if s.observation_model:
        assert ingest.geometry is not None
        episodes = episodes_of_transitions(ingest.buffer.records(), geometry=ingest.geometry, weights=data.weight)
        for ep in episodes:
            ep.task = codes[ep.task]
        out |= {
            "pose_episodes": tuple(episodes),
            "geometry": ingest.geometry,
            "pose_noise_std": s.pose_noise_std,
            "estimate_pose_noise": s.noise_estimated,
        }
    return out


def switch_task_file(directory: str | Path, fingerprint: bytes) -> None:
    """Keep another map's ``tasks.json`` under that map's name (``tasks.<16 hex digits>.json``)
    and bring back this map's, as the transition log is kept and brought back
    (:func:`~irld_ros.node.persistence.log.park`); a file that does not read as a table is left."""
    path = Path(directory) / TASKS_NAME
    try:
        owner = json.loads(_read_regular(path)).get("map_sha256")
    except (OSError, ValueError, AttributeError):
        owner = None
    try:
        if isinstance(owner, str) and re.fullmatch(r"[0-9a-f]{64}", owner) and owner != fingerprint.hex():
            kept = path.with_name(f"tasks.{owner[:16]}.json")
            if not os.path.lexists(kept):
                os.rename(path, kept)
        mine = path.with_name(f"tasks.{fingerprint.hex()[:16]}.json")
        if not os.path.lexists(path) and os.path.isfile(mine) and not os.path.islink(mine):
            os.rename(mine, path)
    except OSError:
        pass  # the table is then what TaskTable.load finds: the transitions' tasks are reported as unknown, not lost
