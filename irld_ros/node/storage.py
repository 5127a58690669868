"""What the estimator node keeps on disk for its current map, and how writing it goes.

:class:`NodeStorage` owns the node's locked :class:`~irld_ros.node.persistence.StateDir`
and, per map, the fingerprint its files are tied to: it opens the map's transition log
(logging what opening repaired), restores the estimate snapshot, writes a new snapshot
after each update, answers ``~/save`` and logs when writing starts or stops failing.
The formats and their crash safety are :mod:`irld_ros.node.persistence`'s.  No rclpy:
the logger is anything with ``info`` / ``warning`` / ``error`` (rclpy's or Python's).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..core.config import EstimatorConfig
from ..core.errors import IRLDError
from ..core.gridworld import TileMap
from ..core.tasks import candidate_task, goals_as_candidates, several_goals_note
from .buffers import TransitionRecord
from .persistence import (
    SNAPSHOT_NAME,
    SnapshotDamaged,
    StateDir,
    TransitionLog,
    check_snapshot,
    map_fingerprint,
    read_snapshot,
    remove_snapshot,
    set_aside,
    write_map,
    write_snapshot,
)
from .tasks import TASKS_NAME, TaskTable, candidate_maps, switch_task_file
from .worker import CurrentEstimate

if TYPE_CHECKING:
    from .ingest import Ingest


class Logger(Protocol):
    def info(self, message: str) -> object: ...
    def warning(self, message: str) -> object: ...
    def error(self, message: str) -> object: ...


class NodeStorage:
    """The state directory (acquired, so locked, on construction) and the current map's files in it."""

    def __init__(self, state: StateDir, log: Logger) -> None:
        self.state = state.acquire()
        self.path = state.path
        self.fingerprint = b""
        """SHA-256 of the current map without its goals (:func:`~irld_ros.node.persistence.map_fingerprint`); b"" before one."""
        self.tasks = TaskTable()
        """The current map's tasks (:mod:`irld_ros.node.tasks`)."""
        self.snapshot_error = ""
        """Why the last snapshot could not be written ('' when it was)."""
        self.snapshot_set_aside = ""
        """The untrusted snapshot set aside when the map was opened, and why ('' when none was)."""
        self._log = log
        self._log_error = ""

    def release(self) -> None:
        """Unlock the state directory."""
        self.state.release()

    def is_current(self, tile_map: TileMap) -> bool:
        """``tile_map`` is the map the files are for, whatever its goal."""
        return bool(self.fingerprint) and map_fingerprint(tile_map) == self.fingerprint

    def open_log(self, tile_map: TileMap) -> tuple[TransitionLog, list[TransitionRecord]]:
        """Open ``tile_map``'s transition log and task table: the log and the records it restores
        (records of a task the table lacks, its file lost, are kept as the map's goal's, with a warning)."""
        self.fingerprint = map_fingerprint(tile_map)
        store = TransitionLog(
            self.path, self.fingerprint, v1_fingerprint=map_fingerprint(tile_map, with_rewards=True), n_states=tile_map.n_states
        )
        records = store.open()
        for note in store.notes:  # what opening repaired: a torn tail, damage, a log set aside
            self._log.warning(note)
        switch_task_file(self.path, self.fingerprint)
        self.tasks = TaskTable.load(self.path, self.fingerprint, tile_map.n_states)
        if store.upgraded and not len(self.tasks):
            self.tasks.add(tile_map.rewards)  # an IRLDLOG1 log was for this very goal: its task 0
            self._save_tasks()
        known = set(range(len(self.tasks))) | {candidate_task(k) for k in range(len(self.tasks.candidate_sets))}
        unknown = {r.task for r in records} - known
        if unknown:  # tasks.json lost or damaged: those episodes are taken as the map's goal's
            current = self.task_of(tile_map)
            records = [replace(r, task=current) if r.task in unknown else r for r in records]
            store.rewrite(records)
            self._log.warning(
                f"{self.path / TASKS_NAME} lacks the goals of {len(unknown)} logged task(s); their transitions are kept as task {current}, the goal of this map"
            )
        return store, records

    def task_of(self, tile_map: TileMap) -> int:
        """The task of ``tile_map``'s goal (its rewards), added to the table (and saved) if new;
        IRLDError if the table is full or cannot be written."""
        found = self.tasks.find(tile_map.rewards)
        if found is not None:
            return found
        task = self.tasks.add(tile_map.rewards)
        self._save_tasks()
        return task

    def switch_goal(self, ingest: Ingest, tile_map: TileMap, candidates: list[TileMap] | None = None) -> None:
        """``tile_map`` is the current map with another goal: the episodes that begin from now
        on are of its task (added if new), or with ``candidates`` of their candidate set
        (:meth:`switch_candidates`); every buffered and logged transition is kept."""
        if candidates:
            self.switch_candidates(ingest, candidates)
            return
        if ingest.tile_map is None or (np.array_equal(tile_map.rewards, ingest.tile_map.rewards) and ingest.task >= 0):
            return
        if self.start_task(ingest, tile_map):
            ingest.tile_map = tile_map
            n = len(ingest.buffer)
            self._log.info(
                f"new goal: episodes from now on are task {ingest.task} of {len(self.tasks)}; the {n} buffered transitions are kept"
            )

    def start_map_task(self, ingest: Ingest, tile_map: TileMap) -> None:
        """A map was switched to: its goal's task, or for a map of candidate goals, or one that
        lists several goals (:func:`~irld_ros.core.tasks.goals_as_candidates`, said in one
        warning), their set (:func:`~irld_ros.node.tasks.candidate_maps`), for the episodes
        that begin from now on: the bag reader's rule (:func:`~irld_ros.node.tasks.map_task`)."""
        if note := several_goals_note(tile_map):
            self._log.warning(note)
        tile_map = goals_as_candidates(tile_map)
        if tile_map.candidates:
            self.switch_candidates(ingest, candidate_maps(tile_map))
        else:
            self.start_task(ingest, tile_map)

    def start_task(self, ingest: Ingest, tile_map: TileMap) -> bool:
        """The episodes that begin from now on are of the task of ``tile_map``'s goal (added if
        new); False, logged, if the table cannot take it (then they keep the last task)."""
        try:
            ingest.set_task(self.task_of(tile_map))
        except IRLDError as exc:
            self._log.error(f"the goal is not kept as a task: {exc}")
            return False
        return True

    def switch_candidates(self, ingest: Ingest, candidates: list[TileMap]) -> None:
        """The goal of the episodes that begin from now on is one of ``candidates`` (the
        current map with each candidate goal): their candidate set's code (tasks and set added
        if new); a table that cannot take them is logged and the last task kept."""
        before = TaskTable(list(self.tasks.rewards), list(self.tasks.candidate_sets))
        try:
            code = self.tasks.add_candidates([m.rewards for m in candidates])
            if len(self.tasks) != len(before) or len(self.tasks.candidate_sets) != len(before.candidate_sets):
                self.tasks.save(self.path, self.fingerprint)
        except (IRLDError, OSError) as exc:
            self.tasks = before
            reason = exc if isinstance(exc, IRLDError) else f"cannot write {self.path / TASKS_NAME}: {exc.strerror}"
            self._log.error(f"goal candidates ignored: {reason}")
            return
        ingest.set_task(code)
        self._log.info(f"goal candidates: episodes from now on have a hidden goal among {len(candidates)} candidates (task code {code})")

    def _save_tasks(self) -> None:
        try:
            self.tasks.save(self.path, self.fingerprint)
        except OSError as exc:
            self.tasks.rewards.pop()
            raise IRLDError(f"cannot write {self.path / TASKS_NAME}: {exc.strerror}") from None

    def restore(self, current: CurrentEstimate, tile_map: TileMap) -> None:
        """Take the map's estimate snapshot into ``current``, if there is one it can trust.

        A snapshot that fails its checksum or is no usable estimate of ``tile_map``
        (:func:`~irld_ros.node.persistence.check_snapshot`) is set aside (a copy kept beside
        it, the file removed) with a warning, and :attr:`snapshot_set_aside` says so: the
        estimate is then refitted from the transition log, never published as it was.
        """
        path = self.path / SNAPSHOT_NAME
        try:
            snap = read_snapshot(self.path, self.fingerprint)
            problem = "" if snap is None else check_snapshot(snap, n_tile_types=tile_map.n_tile_types, n_states=tile_map.n_states)
        except SnapshotDamaged as exc:
            snap, problem = None, str(exc)
        if not problem:
            if snap is not None:
                current.restore(snap, str(path))
            return
        try:
            kept = set_aside(path, "untrusted")
            self.snapshot_set_aside = f"{path} set aside as {kept}: {problem}"
        except OSError as exc:
            self.snapshot_set_aside = f"{path} ignored ({problem}) and could not be set aside: {exc.strerror}"
        self._log.warning(f"{self.snapshot_set_aside}; the estimate is refitted from the transition log")

    def write_snapshot(self, current: CurrentEstimate, config: EstimatorConfig) -> None:
        """Write the snapshot of ``current`` (after an update); a failure is logged and kept in :attr:`snapshot_error`."""
        snap = current.snapshot(fingerprint=self.fingerprint, config=config)
        try:
            if snap is not None:
                write_snapshot(self.path, snap)
            self.snapshot_error = ""
        except OSError as exc:
            self.snapshot_error = f"cannot write {self.path / SNAPSHOT_NAME}: {exc.strerror}"
            self._log.error(self.snapshot_error)

    def remove_snapshot(self) -> None:
        """Delete the snapshot (reset)."""
        remove_snapshot(self.path)

    def report_log_error(self, store: TransitionLog | None) -> None:
        """Log when writing the transition log starts or stops failing (diagnostics say it meanwhile)."""
        error = "" if store is None else store.error
        if error and error != self._log_error:
            self._log.error(f"{error}; accepted transitions are kept in memory and written when it succeeds")
        elif self._log_error and not error:
            self._log.info(f"transition log written again: {self.path}")
        self._log_error = error

    def save(
        self, tile_map: TileMap, store: TransitionLog, current: CurrentEstimate, config: EstimatorConfig, n_buffered: int
    ) -> tuple[bool, str]:
        """``~/save``: fsync the log (retrying a failed write now), write the map and the snapshot."""
        store.sync(force=True)
        self.report_log_error(store)
        if store.error:
            return False, f"{store.error}; {store.pending} accepted transitions are kept in memory"
        try:
            saved = [str(store.path), str(write_map(self.path, tile_map))]
            snap = current.snapshot(fingerprint=self.fingerprint, config=config)
            if snap is not None:
                saved.append(str(write_snapshot(self.path, snap)))
        except OSError as exc:
            return False, f"cannot save in {self.path}: {exc.strerror}"
        return True, f"saved {n_buffered} transitions: " + ", ".join(saved)
