"""The estimator node's logic, below rclpy: maps, tasks, triggers, updates, services.

:class:`EstimatorController` owns the node's state and the rules that change it:

- :class:`~irld_ros.node.ingest.Ingest`: admission, pairing, episodes, buffer, log;
- :class:`~irld_ros.node.worker.UpdateWorker`: the thread that runs
  ``make_estimator(method).fit`` -- the very code the offline CLI runs -- warm-started
  from the previous estimate; requests coalesce, updates never overlap, a reset or a
  new map supersedes a running update;
- :class:`~irld_ros.node.storage.NodeStorage`: the locked state directory, the map's
  transition log, task table and estimate snapshot;
- the current estimate, the map in use and the lifecycle state.

A map switch opens that map's state and restores its transitions and last estimate; a new
goal on the same map is a new task, the person's data kept; an update is requested after
``update_every`` new transitions, at an episode end, every ``update_period`` and when a
restored buffer holds transitions the restored estimate did not use.  Services answer
through :meth:`reset`, :meth:`update_now` and :meth:`save`, each giving (success, message).

One lock guards the state: the ROS layer takes it per message, the worker copies its job
and applies its result under it.  What the controller publishes goes through an
:class:`Outputs` (the ROS publishers, or anything with the same two methods); the clock
is a callable giving the node's time in ns.  No rclpy.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol

from .. import interfaces as I
from ..core.config import EstimatorConfig
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from .diagnostics import DiagnosticReport, diagnostic_report
from .ingest import Ingest
from .settings import NodeSettings
from .storage import Logger, NodeStorage
from .tasks import update_inputs
from .throttle import RejectionLog
from .worker import CurrentEstimate, UpdateJob, UpdateResult, UpdateWorker


class Outputs(Protocol):
    """What the controller publishes to (:class:`irld_ros.ros.outputs.Outputs`)."""

    active: bool

    def publish_estimate(
        self, tile_map: TileMap, geometry: GridGeometry, current: CurrentEstimate, *, map_load_time_ns: int | None = None
    ) -> None: ...

    def publish_diagnostics(self, report: DiagnosticReport, *, force: bool = False) -> None: ...


def idle_refit_due(idle: float, quiet: float, *, unfitted: bool, warm: bool) -> bool:
    """A full fit is due once no transition has come and no update has ended for ``idle`` s
    (``refit_when_idle``, > 0; ``quiet`` s so far) where the current estimate is a
    warm-started one or transitions came after it that no trigger fitted (fewer than
    ``update_every``), both counted only beyond the last full fit (not again until newer data)."""
    return idle > 0 and quiet >= idle and (unfitted or warm)


class EstimatorController:
    """The node's state and rules; ``active=False`` builds it inactive (a lifecycle node
    between configure and activate): input refused and counted, no updates, nothing published.

    Args:
        storage: the acquired state directory.
        config, settings: the validated parameters.
        outputs: where estimates and diagnostics go.
        log: the node's logger.
        clock_ns: the node's clock (ns; sim time where the node uses it).
        map_error: why the ``map_file`` did not load ('' when it did or there is none).
    """

    def __init__(
        self,
        storage: NodeStorage,
        config: EstimatorConfig,
        settings: NodeSettings,
        *,
        outputs: Outputs,
        log: Logger,
        clock_ns: Callable[[], int],
        active: bool = True,
        map_error: str = "",
    ) -> None:
        self.storage, self.config, self.settings = storage, config, settings
        self.outputs, self.log, self.clock_ns = outputs, log, clock_ns
        self.lock = threading.RLock()
        self.lifecycle_state = "active" if active else "inactive"
        self.map_error = map_error
        self.map_load_time_ns: int | None = None
        """When the current map was loaded (``info.map_load_time`` of the capability map)."""
        self.current = CurrentEstimate()
        self.worker = UpdateWorker(self._prepare_job, self._on_result, lock=self.lock)
        self.ingest = Ingest(settings, on_update_due=self.worker.request)
        self.ingest.active = self.outputs.active = active
        self.ingest.rejected[I.INVALID_MAP_FILE] += bool(map_error)
        self.rejection_log = RejectionLog()
        self._last_period_update = time.monotonic()
        self._full_through = -1
        """Sequence number of the newest transition a full fit used (-1: none yet)."""
        self._last_result_at = time.monotonic()
        self._accepted_seen = (0, time.monotonic())  # (ingest.accepted, when a tick first saw it)
        self.worker.start()

    @property
    def active(self) -> bool:
        """Input and updates are accepted and outputs published."""
        return self.ingest.active

    def activate(self) -> None:
        """Accept input and updates; publish the latest estimate and a diagnostics status."""
        with self.lock:
            self.lifecycle_state = "active"
            self.ingest.active = self.outputs.active = True
            self._publish_estimate()
            self._update_if_unfitted()

    def deactivate(self) -> None:
        """Refuse input and updates (the caller publishes one last diagnostics status, forced)."""
        with self.lock:
            self.lifecycle_state = "inactive"
            self.ingest.active = False

    def close(self) -> None:
        """Stop the worker, fsync and close the log, unlock the state directory."""
        self.worker.close(timeout=2.0)
        with self.lock:
            store = self.ingest.store
            self.ingest.close()
            if store is not None and store.pending:
                self.log.error(f"{store.pending} accepted transitions were never written and are lost: {store.error}")
        self.storage.release()

    def apply(self, config: EstimatorConfig, settings: NodeSettings) -> None:
        """New parameter values (validated); they take effect at the next message or update."""
        with self.lock:
            self.config, self.settings = config, settings
            self.ingest.configure(settings)

    # ------------------------------------------------------------ map

    def set_map_if_new(self, tile_map: TileMap, geometry: GridGeometry, candidates: list[TileMap] | None = None) -> None:
        """A map from the topics: switch to it unless it is the current one (then its goal may be new)."""
        with self.lock:
            if self.ingest.tile_map is not None and self.storage.is_current(tile_map) and geometry == self.ingest.geometry:
                self.storage.switch_goal(self.ingest, tile_map, candidates)  # a new goal (or candidates) on the same map: a new task
                return
            self.set_map(tile_map, geometry)

    def set_map(self, tile_map: TileMap, geometry: GridGeometry) -> None:
        """Switch to a map: open its state, restore transitions and the last estimate."""
        with self.lock:
            self.worker.supersede()
            self.ingest.close()
            self.map_error = ""
            self.map_load_time_ns = self.clock_ns()
            store, records = self.storage.open_log(tile_map)
            self.ingest.switch_map(tile_map, geometry, store, records)
            self.storage.start_map_task(self.ingest, tile_map)
            self.storage.report_log_error(store)
            self.current.clear()
            self.storage.restore(self.current, tile_map)
            self.ingest.fitted_through(self.current.seq)
            self.log.info(
                f"map {tile_map.name!r} ({tile_map.shape[0]} x {tile_map.shape[1]}, tile types {', '.join(tile_map.tile_names)}); "
                f"{len(records)} transitions restored from {store.path}"
            )
            self._publish_estimate()
            self._update_if_unfitted()
            self.ingest.check_count_trigger()

    def _update_if_unfitted(self) -> None:
        """Ask for an update when the buffer holds transitions the current (restored) estimate did not use."""
        if self.active and self.ingest.new_since_update > 0:
            self.worker.request()

    # ------------------------------------------------------------ timers

    def tick(self) -> None:
        """Rejections logged (throttled), a failed log write retried, episode end by time gap
        (node clock), the periodic update trigger."""
        with self.lock:
            for line in self.rejection_log.lines(self.ingest.rejected, time.monotonic(), self.ingest.rejection_details):
                self.log.warning(line)
            if self.ingest.store is not None and self.ingest.store.pending:
                self.ingest.sync_log()  # retry the failed write (at most every TransitionLog.retry_period)
            self.storage.report_log_error(self.ingest.store)
            if self.ingest.tile_map is None or not self.active:
                return
            self.ingest.end_episode_after_gap(self.clock_ns())
            period = self.settings.update_period
            if period > 0 and time.monotonic() - self._last_period_update >= period:
                self._last_period_update = time.monotonic()
                if self.ingest.new_since_update > 0:
                    self.worker.request()
            self._refit_if_idle()

    def _refit_if_idle(self) -> None:
        """A full fit of every buffered transition (:func:`idle_refit_due`; the lock held)."""
        now = time.monotonic()
        if self.ingest.accepted != self._accepted_seen[0]:
            self._accepted_seen = (self.ingest.accepted, now)
        quiet = now - max(self._last_result_at, self._accepted_seen[1])
        unfitted = self.ingest.new_since_update > 0 and self.ingest.buffer.last_seq > self._full_through
        warm = self.current.estimate is not None and self.current.seq > self._full_through
        busy = self.worker.running or self.worker.requested
        if not busy and idle_refit_due(self.settings.refit_when_idle, quiet, unfitted=unfitted, warm=warm):
            self.worker.request(full=True)

    def sync_log(self) -> None:
        """fsync the transition log (log_sync_period)."""
        with self.lock:
            self.ingest.sync_log()
            self.storage.report_log_error(self.ingest.store)

    # ------------------------------------------------------------ updates

    def _prepare_job(self) -> UpdateJob | None:
        """Everything a fit needs, copied under the lock (None if there is nothing to fit)."""
        tm, buffer = self.ingest.tile_map, self.ingest.buffer
        full = self.worker.take_full()
        if tm is None or len(buffer) == 0 or not self.active:
            return None
        return UpdateJob(
            generation=self.worker.generation,
            config=self.config,
            last_seq=buffer.last_seq,
            stamp_ns=buffer.newest_stamp_ns,
            n_transitions=len(buffer),
            warm_start=None if full else self.current.warm_start_for(tm),
            full=full,
            **update_inputs(self.ingest, self.storage.tasks),
        )

    def _on_result(self, result: UpdateResult) -> None:
        """A finished update (under the lock): record it; a new estimate is saved and published."""
        self._last_result_at = time.monotonic()
        if not self.current.apply(result):
            if result.error:
                self.log.error(f"update failed: {result.error}")
            if result.job.full and not result.superseded:
                self._full_through = max(self._full_through, result.job.last_seq)  # not retried until new data
            return
        if result.job.full or result.job.warm_start is None:
            self._full_through = max(self._full_through, result.job.last_seq)
        self.ingest.fitted_through(result.job.last_seq)
        self.storage.write_snapshot(self.current, result.job.config)
        self._publish_estimate()

    def _publish_estimate(self) -> None:
        if self.ingest.tile_map is not None and self.ingest.geometry is not None:
            self.outputs.publish_estimate(self.ingest.tile_map, self.ingest.geometry, self.current, map_load_time_ns=self.map_load_time_ns)

    def report(self, *, map_rejection: str = "", waiting_for: str = "") -> DiagnosticReport:
        """The node's diagnostics report (:func:`~irld_ros.node.diagnostics.diagnostic_report`)."""
        with self.lock:
            report = diagnostic_report(
                ingest=self.ingest,
                worker=self.worker,
                current=self.current,
                method=self.config.method,
                state_dir=self.storage.path,
                map_error=self.map_error,
                map_rejection=map_rejection,
                lifecycle_state=self.lifecycle_state,
                snapshot_error=self.storage.snapshot_error,
                **({"waiting_for": waiting_for} if waiting_for else {}),
            )
            report.values |= {"queue.pairing_overflow": self.ingest.rejected[I.PENDING_OVERFLOW], "tasks": len(self.storage.tasks)}
            if self.storage.snapshot_set_aside:
                report.values["snapshot_set_aside"] = self.storage.snapshot_set_aside
        return report

    # ------------------------------------------------------------ services (~/reset, ~/update_now, ~/save)

    def reset(self) -> tuple[bool, str]:
        """Drop every transition and the estimate; a running update is superseded (refused while inactive)."""
        with self.lock:
            if not self.active:
                return False, "node is not active: activate it to reset"
            if self.ingest.tile_map is None or self.ingest.store is None:
                return False, "no map yet, nothing to reset"
            self.worker.supersede(cancel_request=True)
            n = self.ingest.reset()
            self.storage.remove_snapshot()
            self.current.clear("reset")
            self._publish_estimate()
        return True, f"cleared {n} transitions and the estimate"

    def update_now(self) -> tuple[bool, str]:
        """Queue an update on the buffered transitions (refused while inactive)."""
        with self.lock:
            n = len(self.ingest.buffer)
            if not self.active:
                return False, "node is not active: activate it to update"
            if self.ingest.tile_map is None:
                return False, "no map yet"
            if n == 0:
                return False, "no transitions buffered yet"
            self.worker.request(full=True)
        return True, f"update queued on {n} transitions (a fit from scratch)"

    def save(self) -> tuple[bool, str]:
        """fsync the log; write the map and the estimate snapshot."""
        with self.lock:
            tm, store = self.ingest.tile_map, self.ingest.store
            if tm is None or store is None:
                return False, "no map yet, nothing to save"
            return self.storage.save(tm, store, self.current, self.config, len(self.ingest.buffer))
