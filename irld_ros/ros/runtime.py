"""The estimator node's wiring, shared by the plain and the lifecycle node.

:class:`EstimatorRuntime` connects, on a given rclpy node, the subscriptions, services and
timers of ``docs/node.md`` to the parts that own the node's state:

- :class:`~irld_ros.ros.inputs.InputReaders`: the subscriptions, draining queued bursts;
- :class:`~irld_ros.node.ingest.Ingest`: admission, pairing, episodes, buffer, log;
- :class:`~irld_ros.node.worker.UpdateWorker`: the thread that runs
  ``make_estimator(method).fit`` -- the very code the offline CLI runs -- warm-started
  from the previous estimate; requests coalesce, updates never overlap, a reset or a
  new map supersedes a running update;
- :class:`~irld_ros.node.storage.NodeStorage`: the locked state directory, the map's
  transition log and estimate snapshot;
- :class:`~irld_ros.ros.outputs.Outputs`: the latched estimate topics and /diagnostics.

Threads: subscription, service and timer callbacks run in the executor, in three callback
groups (inputs, services, timers) that a multi-threaded executor runs side by side;
updates run in the worker, so input keeps flowing while an estimate is computed.  One
lock guards the state, taken per message by the inputs; the worker copies its job and
applies its result under it.  A restored or switched-to map whose buffer holds
transitions the restored estimate did not use is updated at once.  Services answer
through :meth:`EstimatorRuntime.reset`, :meth:`~EstimatorRuntime.update_now` and
:meth:`~EstimatorRuntime.save`, each giving (success, message).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import KeyValue
from rclpy.callback_groups import CallbackGroup, MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.service import Service
from std_srvs.srv import Trigger

from .. import interfaces as I
from ..core.bounds import MAX_MESSAGE_CHARS, short_repr, shorten
from ..core.config import EstimatorConfig
from ..core.errors import IRLDError, MissingGoalError
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..node.ingest import Ingest
from ..node.persistence import StateDir
from ..node.settings import NodeSettings
from ..node.storage import NodeStorage
from ..node.tasks import update_inputs
from ..node.throttle import RejectionLog
from ..node.worker import CurrentEstimate, UpdateJob, UpdateResult, UpdateWorker
from .convert import rclpy_qos
from .inputs import LATCHED, InputReaders
from .map_inputs import map_from_file
from .outputs import Outputs, diagnostic_status
from .parameters import unmatched_qos_overrides

__all__ = ["LATCHED", "EstimatorRuntime", "map_from_file", "read_map_file"]


def read_map_file(settings: NodeSettings) -> tuple[tuple[TileMap, GridGeometry] | None, bool, str]:
    """The map of the ``map_file`` parameter and its geometry (None when there is none, or it does
    not load), whether it is a map without a goal (a bare nav2 map: its goal comes from the
    goal topic), and why it does not load ('' when it does)."""
    spec = settings.map_file
    if not spec:
        return None, False, ""
    try:
        return map_from_file(spec, settings), False, ""
    except MissingGoalError:
        return None, True, ""
    except IRLDError as exc:
        return None, False, f"map_file {short_repr(spec)}: {shorten(str(exc), MAX_MESSAGE_CHARS)}"


def trigger_service(node: Node, name: str, handler: Callable[[], tuple[bool, str]], group: CallbackGroup | None = None) -> Service:
    """A std_srvs/Trigger service of ``node`` answering ``handler()``'s (success, message), QoS :data:`~irld_ros.interfaces.SERVICE_QOS`."""

    def callback(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = handler()
        return response

    return node.create_service(Trigger, name, callback, qos_profile=rclpy_qos(I.SERVICE_QOS), callback_group=group)


class EstimatorRuntime:
    """Inputs -> ingest -> worker fits -> outputs, on one rclpy node.

    ``active=False`` builds it inactive (a lifecycle node between configure and
    activate): input refused and counted, no updates, nothing published.
    """

    def __init__(self, node: Node, config: EstimatorConfig, settings: NodeSettings, *, active: bool = True) -> None:
        # first: a state directory that is refused (or held by another node) leaves nothing behind
        self.storage = NodeStorage(StateDir.of_node(node.get_fully_qualified_name(), settings.state_dir), node.get_logger())
        self.state, self.state_dir = self.storage.state, self.storage.path
        self.node, self.log = node, node.get_logger()
        self.config, self.settings = config, settings
        self.lifecycle_state = "active" if active else "inactive"
        self._lock = threading.RLock()
        self._last_period_update = time.monotonic()
        self.rejection_log = RejectionLog()
        self.map_load_time: Time | None = None
        """When the current map was loaded (``info.map_load_time`` of the capability map)."""
        self.current = CurrentEstimate()
        self.worker = UpdateWorker(self._prepare_job, self._on_result, lock=self._lock)
        self.ingest = Ingest(settings, on_update_due=self.worker.request)
        self.outputs = Outputs(node)
        self.ingest.active = self.outputs.active = active
        # a map_error ends the plain node at start-up and fails the lifecycle node's configure
        loaded, goal_less, self.map_error = read_map_file(settings)
        self.ingest.rejected[I.INVALID_MAP_FILE] += bool(self.map_error)
        on_map = self._set_map_if_new if not settings.map_file or goal_less else None
        inputs, services, timers = (MutuallyExclusiveCallbackGroup() for _ in range(3))  # see the module docstring
        goal_less_file = settings.map_file if goal_less else ""
        self.inputs = InputReaders(
            node, self.ingest, self._lock, lambda: self.settings, on_map, callback_group=inputs, map_file=goal_less_file
        )
        self._services = [
            trigger_service(node, I.SERVICE_RESET, self.reset, services),
            trigger_service(node, I.SERVICE_UPDATE_NOW, self.update_now, services),
            trigger_service(node, I.SERVICE_SAVE, self.save, services),
        ]
        periodic = [(settings.diagnostics_period, self._publish_diagnostics), (0.1, self._tick), (settings.log_sync_period, self._sync_log)]
        self._timers = [node.create_timer(t, f, callback_group=timers) for t, f in periodic if t > 0]
        self.worker.start()
        for line in unmatched_qos_overrides(node):
            self.log.warning(line)
        if loaded is not None:
            self._set_map(*loaded)

    @property
    def active(self) -> bool:
        """Input and updates are accepted and outputs published."""
        return self.ingest.active

    def activate(self) -> None:
        """Accept input and updates; publish the latest estimate and a diagnostics status."""
        with self._lock:
            self.lifecycle_state = "active"
            self.ingest.active = self.outputs.active = True
            self._publish_estimate()
            self._update_if_unfitted()
        self._publish_diagnostics()

    def deactivate(self) -> None:
        """Refuse input and updates; publish one last diagnostics status saying so, then nothing."""
        with self._lock:
            self.lifecycle_state = "inactive"
            self.ingest.active = False
        self.outputs.publish_diagnostics(self.diagnostics(), force=True)
        self.outputs.active = False

    def close(self) -> None:
        """Stop the worker, fsync and close the log, destroy the ROS entities, unlock the state directory."""
        self.worker.close(timeout=2.0)
        with self._lock:
            store = self.ingest.store
            self.ingest.close()
            if store is not None and store.pending:
                self.log.error(f"{store.pending} accepted transitions were never written: {store.error}")
        for t in self._timers:
            self.node.destroy_timer(t)
        self.inputs.close()
        for srv in self._services:
            self.node.destroy_service(srv)
        self.outputs.close()
        self.storage.release()

    def apply(self, config: EstimatorConfig, settings: NodeSettings) -> None:
        """New parameter values (validated); they take effect at the next update."""
        with self._lock:
            self.config, self.settings = config, settings
            self.ingest.configure(settings)

    # ------------------------------------------------------------ map

    def _set_map_if_new(self, tile_map: TileMap, geometry: GridGeometry, candidates: list[TileMap] | None = None) -> None:
        """A map from the topics: switch to it unless it is the current one (then its goal may be new)."""
        with self._lock:
            if self.ingest.tile_map is not None and self.storage.is_current(tile_map) and geometry == self.ingest.geometry:
                self.storage.switch_goal(self.ingest, tile_map, candidates)  # a new goal (or candidates) on the same map: a new task
                return
            self._set_map(tile_map, geometry)

    def _set_map(self, tile_map: TileMap, geometry: GridGeometry) -> None:
        """Switch to a map: open its state, restore transitions and the last estimate."""
        with self._lock:
            self.worker.supersede()
            self.ingest.close()
            self.map_error = ""
            self.map_load_time = self.node.get_clock().now().to_msg()
            store, records = self.storage.open_log(tile_map)
            self.ingest.switch_map(tile_map, geometry, store, records)
            self.storage.start_map_task(self.ingest, tile_map)
            self.storage.report_log_error(store)
            self.current.clear()
            self.storage.restore(self.current)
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

    def _tick(self) -> None:
        """Rejections logged (throttled), episode end by time gap (node clock), the periodic update trigger."""
        with self._lock:
            for line in self.rejection_log.lines(self.ingest.rejected, time.monotonic(), self.ingest.rejection_details):
                self.log.warning(line)
            if self.ingest.store is not None and self.ingest.store.pending:
                self.ingest.sync_log()  # retry the failed write (at most every TransitionLog.retry_period)
            self.storage.report_log_error(self.ingest.store)
            if self.ingest.tile_map is None or not self.active:
                return
            self.ingest.end_episode_after_gap(self.node.get_clock().now().nanoseconds)
            period = self.settings.update_period
            if period > 0 and time.monotonic() - self._last_period_update >= period:
                self._last_period_update = time.monotonic()
                if self.ingest.new_since_update > 0:
                    self.worker.request()

    def _sync_log(self) -> None:
        with self._lock:
            self.ingest.sync_log()
            self.storage.report_log_error(self.ingest.store)

    # ------------------------------------------------------------ updates

    def _prepare_job(self) -> UpdateJob | None:
        """Everything a fit needs, copied under the lock (None if there is nothing to fit)."""
        tm, buffer = self.ingest.tile_map, self.ingest.buffer
        if tm is None or len(buffer) == 0 or not self.active:
            return None
        return UpdateJob(
            generation=self.worker.generation,
            config=self.config,
            last_seq=buffer.last_seq,
            stamp_ns=buffer.newest_stamp_ns,
            n_transitions=len(buffer),
            warm_start=self.current.warm_start_for(tm),
            **update_inputs(self.ingest, self.storage.tasks),
        )

    def _on_result(self, result: UpdateResult) -> None:
        """A finished update (under the lock): record it; a new estimate is saved and published."""
        if not self.current.apply(result):
            if result.error:
                self.log.error(f"update failed: {result.error}")
            return
        self.ingest.fitted_through(result.job.last_seq)
        self.storage.write_snapshot(self.current, result.job.config)
        self._publish_estimate()

    # ------------------------------------------------------------ outputs

    def _publish_estimate(self) -> None:
        if self.ingest.tile_map is not None and self.ingest.geometry is not None:
            self.outputs.publish_estimate(self.ingest.tile_map, self.ingest.geometry, self.current, map_load_time=self.map_load_time)

    def diagnostics(self) -> Any:
        """The node's DiagnosticStatus (:func:`~irld_ros.ros.outputs.diagnostic_status`, :meth:`~irld_ros.ros.loss.ReaderLoss.values`)."""
        with self._lock:
            status = diagnostic_status(
                self.node,
                ingest=self.ingest,
                worker=self.worker,
                current=self.current,
                method=self.config.method,
                state_dir=self.state_dir,
                map_error=self.map_error,
                map_rejection=self.inputs.maps.map_rejection,
                lifecycle_state=self.lifecycle_state,
                snapshot_error=self.storage.snapshot_error,
                waiting_for=self.inputs.maps.waiting_for(),
            )
            loss = self.inputs.loss.values(self.inputs.queue_depths()) | {
                "queue.pairing_overflow": self.ingest.rejected[I.PENDING_OVERFLOW],
                "tasks": len(self.storage.tasks),
            }
        status.values += [KeyValue(key=k, value=str(v)) for k, v in loss.items()]
        return status

    def _publish_diagnostics(self) -> None:
        if self.outputs.active:
            self.outputs.publish_diagnostics(self.diagnostics())

    # ------------------------------------------------------------ services (~/reset, ~/update_now, ~/save)

    def reset(self) -> tuple[bool, str]:
        """Drop every transition and the estimate; a running update is superseded (refused while inactive)."""
        with self._lock:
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
        with self._lock:
            n = len(self.ingest.buffer)
            if not self.active:
                return False, "node is not active: activate it to update"
            if self.ingest.tile_map is None:
                return False, "no map yet"
            if n == 0:
                return False, "no transitions buffered yet"
            self.worker.request()
        return True, f"update queued on {n} transitions"

    def save(self) -> tuple[bool, str]:
        """fsync the log; write the map and the estimate snapshot."""
        with self._lock:
            tm, store = self.ingest.tile_map, self.ingest.store
            if tm is None or store is None:
                return False, "no map yet, nothing to save"
            return self.storage.save(tm, store, self.current, self.config, len(self.ingest.buffer))
