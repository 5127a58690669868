"""The estimator node's update worker: one thread that runs ``Estimator.fit``.

An update is ``make_estimator(config.method).fit(problem, data, warm_start=...)``, the
very call the offline CLI makes.  The node's callbacks keep running while it computes:

- requests coalesce: any number of :meth:`UpdateWorker.request` calls made while an
  update runs lead to exactly one more update, on the newest data;
- updates never overlap (one thread);
- a reset or a new map calls :meth:`UpdateWorker.supersede`, which bumps a generation
  counter: the running update's result comes back marked ``superseded`` and is discarded.

The worker shares its owner's lock: the job is copied from the owner's state
(``prepare``) and the result applied to it (``on_result``) with that lock held, so a
reset can never slip between the generation check and the publication of a result.
The condition on that lock lets a caller wait for "running", "finished" and "idle".

:class:`CurrentEstimate` is the node's latest estimate and what the updates said about
it (diagnostics, snapshots).  No rclpy here.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.config import EstimatorConfig
from ..core.demos import Transitions
from ..core.errors import IRLDError
from ..core.estimators import Estimate
from ..core.estimators.candidates import goal_posterior
from ..core.fit import fit_dynamics
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..core.json_file import float_or_nan
from ..core.observation import NoisyEpisode
from ..core.planning import preload_kernels
from ..core.tasks import TaskUnionMap
from .persistence import estimate_from_snapshot, estimate_to_snapshot
from .person_model import fit_status, person_model_fields

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UpdateJob:
    """Everything one update needs, copied from the node's state under its lock.

    Attributes:
        generation: the worker's generation when the job was prepared.
        tile_map: the map the transitions refer to.
        config: estimator settings of this update.
        data: the buffered transitions (weighted by the forgetting factor).
        last_seq: sequence number of the newest transition in ``data``.
        stamp_ns: header stamp of the newest transition in ``data`` (ns).
        n_transitions: number of transitions in ``data``.
        warm_start: the previous estimate, if it has this map's tile types (None for a full fit).
        full: a fit from scratch (no warm start), as ``irld-ros estimate`` fits the same data.
        pose_episodes: with the observation model (``pose_noise_std``, ``pose_with_covariance``),
            the buffer's poses as episodes; empty: the transitions' cells are taken as exact.
        geometry: the map's geometry (where the poses are), with ``pose_episodes``.
        pose_noise_std: the observation model's standard deviation of a pose without its own (m).
        estimate_pose_noise: that standard deviation is estimated from the poses
            (:func:`~irld_ros.core.fit.fit_dynamics`).
        goal_candidates: while the goal is hidden among candidates, the task code of their
            set in ``tile_map`` and its member tasks in the order the candidates came: the fit
            then also gives those episodes' goal posterior (:func:`candidate_posterior`).
    """

    generation: int
    tile_map: TileMap
    config: EstimatorConfig
    data: Transitions
    last_seq: int
    stamp_ns: int
    n_transitions: int
    warm_start: Estimate | None = None
    full: bool = False
    pose_episodes: tuple[NoisyEpisode, ...] = ()
    geometry: GridGeometry | None = None
    pose_noise_std: float = 0.0
    estimate_pose_noise: bool = False
    goal_candidates: tuple[int, tuple[int, ...]] | None = None


@dataclass(frozen=True)
class UpdateResult:
    """What one update gave.

    Attributes:
        job: the job it ran.
        estimate: the new estimate; None if the fit failed or was superseded.
        error: one sentence on why the fit failed ("" otherwise).
        superseded: a reset or new map came while it ran; its estimate is discarded.
        latency_s: seconds from the first request it serves to its end.
    """

    job: UpdateJob
    estimate: Estimate | None
    error: str = ""
    superseded: bool = False
    latency_s: float = math.nan


def fit_job(job: UpdateJob) -> Estimate:
    """Run the job's fit (:func:`~irld_ros.core.fit.fit_dynamics`, the offline CLI's entry
    too); with goal candidates, their posterior in ``extra["goal_posterior"]``."""
    _, estimate = fit_dynamics(
        job.tile_map,
        job.config,
        job.data,
        pose_episodes=job.pose_episodes,
        geometry=job.geometry,
        pose_noise_std=job.pose_noise_std,
        warm_start=job.warm_start,
        estimate_pose_noise=job.estimate_pose_noise,
    )
    if job.goal_candidates is not None:
        estimate.extra["goal_posterior"] = candidate_posterior(job, estimate)
    return estimate


def candidate_posterior(job: UpdateJob, estimate: Estimate) -> dict[str, list]:
    """The goal posterior of the buffered episodes of the current candidate set at the
    estimate (:func:`~irld_ros.core.estimators.candidates.goal_posterior`): ``episodes``
    (their ids) and ``posterior`` (one row each, the candidates in the order they came)."""
    assert job.goal_candidates is not None and isinstance(job.tile_map, TaskUnionMap)
    code, members = job.goal_candidates
    ids, W = goal_posterior(job.tile_map, job.data, estimate)
    mine = np.isin(ids, np.unique(job.data.episode[job.data.task == code]))
    return {"episodes": ids[mine].tolist(), "posterior": W[mine][:, list(members)].tolist()}


def failure_message(exc: BaseException) -> str:
    """One line on a failed fit: an IRLDError's own sentence, else ``Type: message``."""
    return str(exc) if isinstance(exc, IRLDError) else f"{type(exc).__name__}: {exc}"


class UpdateWorker:
    """One thread serving update requests, coalesced, never overlapping, superseded by generation.

    Args:
        prepare: called with the lock held when an update is due; the job, or None if
            there is nothing to fit (the request is then dropped).
        on_result: called with the lock held with each finished update's result (also
            superseded and failed ones), unless the worker was closed meanwhile.
        lock: the owner's lock (a new RLock if None).
        fit: runs a job (default :func:`fit_job`); tests pass a controllable one.
    """

    def __init__(
        self,
        prepare: Callable[[], UpdateJob | None],
        on_result: Callable[[UpdateResult], None],
        *,
        lock: threading.RLock | None = None,
        fit: Callable[[UpdateJob], Estimate] = fit_job,
        name: str = "irld_estimator_worker",
    ) -> None:
        self._prepare, self._on_result, self._fit = prepare, on_result, fit
        self._cond = threading.Condition(lock if lock is not None else threading.RLock())
        self._generation = 0
        self._requested = False
        self._full = False
        self._requested_at = 0.0
        self._running = False
        self._closed = False
        self.started = 0
        """Updates begun (a job was prepared)."""
        self.finished = 0
        """Updates ended and handed to ``on_result`` (ok, failed or superseded)."""
        self.superseded = 0
        """Updates whose result was discarded by :meth:`supersede`."""
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)

    @property
    def generation(self) -> int:
        """Bumped by every :meth:`supersede`; a job carries the value it was prepared under."""
        return self._generation

    @property
    def running(self) -> bool:
        """An update is being computed."""
        return self._running

    @property
    def requested(self) -> bool:
        """An update is requested and not yet begun."""
        return self._requested

    def start(self) -> None:
        """Start the thread (and, for the estimator's own fits, load the compiled kernels
        meanwhile: :func:`~irld_ros.core.planning.preload_kernels`)."""
        if self._fit is fit_job:
            preload_kernels()
        self._thread.start()

    def request(self, *, full: bool = False) -> None:
        """Ask for an update on the newest data (coalesces with one already requested; a
        ``full`` request, a fit from scratch, makes the coalesced update full)."""
        with self._cond:
            if not self._requested:
                self._requested_at = time.perf_counter()
            self._requested = True
            self._full = self._full or full
            self._cond.notify_all()

    def take_full(self) -> bool:
        """Whether the update being prepared was asked to be full (for ``prepare``, which runs
        with the lock held); clears the request."""
        with self._cond:
            full, self._full = self._full, False
            return full

    def supersede(self, *, cancel_request: bool = False) -> None:
        """Discard the result of the running update (reset, new map); optionally drop a pending request."""
        with self._cond:
            self._generation += 1
            if cancel_request:
                self._requested = False
            self._cond.notify_all()

    def close(self, timeout: float = 2.0) -> bool:
        """Stop serving; wait up to ``timeout`` s for a running fit to end. True if the thread ended."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout)
        return not self._thread.is_alive()

    # -------------------------------------------------------------- waiting

    def wait_running(self, timeout: float) -> bool:
        """Wait until an update is being computed; False after ``timeout`` s."""
        with self._cond:
            return self._cond.wait_for(lambda: self._running, timeout)

    def wait_finished(self, count: int, timeout: float) -> bool:
        """Wait until ``count`` updates have finished in all; False after ``timeout`` s."""
        with self._cond:
            return self._cond.wait_for(lambda: self.finished >= count, timeout)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no update runs and none is requested (or the worker is closed)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._closed or not (self._running or self._requested), timeout)

    # -------------------------------------------------------------- the thread

    def _serve(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._requested or self._closed)
                if self._closed:
                    return
                self._requested = False
                requested_at = self._requested_at
                try:
                    job = self._prepare()
                except Exception:  # noqa: BLE001 - a failing owner must not stop later updates
                    _log.exception("preparing the update failed")
                    job = None
                self._running = job is not None
                self.started += job is not None
                self._cond.notify_all()
            if job is None:
                continue
            try:
                estimate, error = self._fit(job), ""
            except Exception as exc:  # noqa: BLE001 - any failure of a fit is reported, never fatal
                estimate, error = None, failure_message(exc)
            with self._cond:
                self._running = False
                if self._closed:
                    self._cond.notify_all()
                    return
                superseded = job.generation != self._generation
                self.superseded += superseded
                result = UpdateResult(
                    job,
                    None if superseded else estimate,
                    "" if superseded else error,
                    superseded,
                    time.perf_counter() - requested_at,
                )
                try:
                    self._on_result(result)
                except Exception:  # noqa: BLE001 - a failing handler must not stop later updates
                    _log.exception("the update result handler failed")
                self.finished += 1
                self._cond.notify_all()


class CurrentEstimate:
    """The node's latest estimate, the data it came from, and what the last update said."""

    def __init__(self) -> None:
        self.estimate: Estimate | None = None
        self.seq = -1
        """Sequence number of the newest transition the estimate used; -1 if none."""
        self.stamp_ns = 0
        """Header stamp of that transition (ns); 0 if none."""
        self.n_transitions = 0
        self.n_episodes = 0
        """Episodes the estimate's transitions came from."""
        self.gamma, self.backup = math.nan, ""
        """The person model (discount, backup) the estimate's fit assumed."""
        self.updates = 0
        """Updates that produced an estimate."""
        self.last_result = "no update yet"
        self.last_latency_s = math.nan

    def clear(self, last_result: str | None = None) -> None:
        """No estimate (reset, new map); ``last_result`` replaces the last update's word if given."""
        self.estimate, self.seq, self.stamp_ns = None, -1, 0
        if last_result is not None:
            self.last_result = last_result

    def restore(self, snapshot: dict[str, Any], where: str) -> None:
        """Take the estimate of a snapshot (:func:`~irld_ros.node.persistence.read_snapshot`)."""
        self.estimate = estimate_from_snapshot(snapshot)
        self.seq, self.stamp_ns = int(snapshot["last_seq"]), int(snapshot["stamp_ns"])
        self.n_transitions = int(snapshot["n_transitions"])
        self.n_episodes = int(snapshot.get("n_episodes", 0))
        config = snapshot.get("config") or {}
        self.gamma, self.backup = float_or_nan(config.get("gamma")), str(config.get("backup", ""))
        self.last_result = f"restored from {where}"

    def apply(self, result: UpdateResult) -> bool:
        """Record an update's result; True if it gave a new estimate (to publish and save)."""
        if result.superseded:
            self.last_result = "superseded (reset or new map during the update)"
            return False
        if result.estimate is None:
            self.last_result = f"failed: {result.error}"
            return False
        job, est = result.job, result.estimate
        self.estimate, self.seq, self.stamp_ns, self.n_transitions = est, job.last_seq, job.stamp_ns, job.n_transitions
        self.n_episodes, self.gamma, self.backup = job.data.n_episodes, float(job.config.gamma), job.config.backup
        self.updates += 1
        self.last_result = fit_status(job.config.method, job.n_transitions, est.iterations, est.converged)
        self.last_latency_s = result.latency_s
        return True

    def person_model(self, tile_names: tuple[str, ...]) -> dict[str, Any]:
        """The person-model fields of this estimate (:func:`~irld_ros.node.person_model.person_model_fields`):
        the last update's result as its status; with no estimate, no transitions and no episodes."""
        has = self.estimate is not None
        return person_model_fields(
            self.estimate,
            tile_names=tile_names,
            sequence=self.seq,
            status=self.last_result,
            gamma=self.gamma,
            backup=self.backup,
            n_transitions=self.n_transitions if has else 0,
            n_episodes=self.n_episodes if has else 0,
        )

    def warm_start_for(self, tile_map: TileMap) -> Estimate | None:
        """The estimate as a warm start on ``tile_map`` (None if it has other tile types)."""
        est = self.estimate
        return est if est is not None and est.probs.shape[0] == tile_map.n_tile_types else None

    def snapshot(self, *, fingerprint: bytes, config: EstimatorConfig) -> dict[str, Any] | None:
        """The estimate as a snapshot of :mod:`irld_ros.node.persistence`; None if there is none."""
        if self.estimate is None:
            return None
        return estimate_to_snapshot(
            self.estimate,
            last_seq=self.seq,
            stamp_ns=self.stamp_ns,
            n_transitions=self.n_transitions,
            n_episodes=self.n_episodes,
            fingerprint=fingerprint,
            config=config.to_dict() | {"gamma": self.gamma, "backup": self.backup},
        )
