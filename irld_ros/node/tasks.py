"""The tasks of the node's person on one map: the goals their episodes were for.

The dynamics belong to the person, the goal to the episode (:mod:`irld_ros.core.tasks`).
An episode's task is the goal that was active when it began (rule 5 of
:mod:`irld_ros.core.pairing`), so a new ``goal`` message, or a map file whose goal was
edited, adds a task and never resets the person's data: the transition log and the
snapshot are keyed by the map without its goals (:func:`~irld_ros.node.persistence.map_fingerprint`).

:class:`TaskTable` holds the distinct reward maps seen on the map, task 0 first, and is
kept beside the log as ``tasks.json`` (written atomically when a task is added, before any
transition of it is logged).  An update fits the tasks the buffered transitions use
(:meth:`TaskTable.fit_map`): one task, the map with that task's rewards; several, their
task union.  No rclpy.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.errors import IRLDError
from ..core.gridworld import TileMap
from ..core.observation import episodes_of_transitions
from ..core.tasks import task_union_map
from .persistence.files import _read_regular, atomic_write

if TYPE_CHECKING:
    from .ingest import Ingest

TASKS_NAME = "tasks.json"
"""The task table's file in the state directory."""
MAX_TASKS = 256
"""Distinct goals one map's table holds; a goal beyond them is refused (one sentence)."""
TASKS_VERSION = 1


class TaskTable:
    """The reward maps (S,) of one map's tasks, task t = ``rewards[t]``."""

    def __init__(self, rewards: list[np.ndarray] | None = None) -> None:
        self.rewards: list[np.ndarray] = [np.asarray(r, dtype=np.float64).reshape(-1) for r in rewards or []]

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

    def fit_map(self, tile_map: TileMap, task: np.ndarray) -> tuple[TileMap, np.ndarray]:
        """The map an update fits for transitions of tasks ``task`` (N,), and the renumbering
        (len(self),) of the table's tasks into that map's: the tasks used, in table order; one
        task gives ``tile_map`` with that task's rewards, several their task union
        (:func:`~irld_ros.core.tasks.task_union_map`)."""
        used = np.unique(task) if len(task) else np.zeros(1, dtype=np.int64)
        if used[0] < 0 or used[-1] >= len(self.rewards):
            raise IRLDError(f"transitions of task {int(used[-1])} but the task table has {len(self.rewards)} tasks")
        renumber = np.zeros(len(self.rewards), dtype=np.int64)
        renumber[used] = np.arange(used.size)
        if used.size == 1:
            rewards = self.rewards[int(used[0])].reshape(tile_map.shape)
            return (tile_map if np.array_equal(rewards, tile_map.rewards) else replace(tile_map, rewards=rewards)), renumber
        return task_union_map(tile_map, np.stack([self.rewards[int(t)] for t in used])), renumber

    # ------------------------------------------------------------ the file

    def to_dict(self, fingerprint: bytes) -> dict[str, Any]:
        """``tasks.json``: each task's non-zero rewards as flat state indices and values."""
        tasks = [{"states": np.flatnonzero(r).tolist(), "rewards": r[r != 0].tolist()} for r in self.rewards]
        return {"version": TASKS_VERSION, "map_sha256": fingerprint.hex(), "tasks": tasks}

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
        except (KeyError, TypeError, ValueError, IndexError):
            return cls()
        return cls(rewards)


def update_inputs(ingest: Ingest, tasks: TaskTable) -> dict[str, Any]:
    """What an update fits (:class:`~irld_ros.node.worker.UpdateJob`'s ``tile_map`` and
    ``data``, and with the observation model on ``pose_episodes``, ``geometry`` and
    ``pose_noise_std``): the buffer's transitions, weighted by the forgetting factor, on the
    map of the tasks they use (:meth:`TaskTable.fit_map`), tasks renumbered to match; the
    observation model's episodes are the buffer's poses
    (:func:`~irld_ros.core.observation.episodes_of_transitions`)."""
    assert ingest.tile_map is not None
    data = ingest.transitions()
    tile_map, renumber = tasks.fit_map(ingest.tile_map, data.task)
    out: dict[str, Any] = {"tile_map": tile_map, "data": replace(data, task=renumber[data.task])}
    s = ingest.settings
    if s.observation_model:
        episodes = episodes_of_transitions(ingest.buffer.records(), weights=data.weight)
        for ep in episodes:
            ep.task = int(renumber[ep.task])
        out |= {"pose_episodes": tuple(episodes), "geometry": ingest.geometry, "pose_noise_std": s.pose_noise_std}
    return out
