"""The estimator node's ROS wiring, shared by the plain and the lifecycle node.

:class:`EstimatorRuntime` puts, on a given rclpy node, the subscriptions, services and
timers of ``docs/node.md`` around the :class:`~irld_ros.node.controller.EstimatorController`
that owns the node's state and rules:

- :class:`~irld_ros.ros.inputs.InputReaders`: the subscriptions, draining queued bursts
  into the controller's ingest;
- :class:`~irld_ros.ros.outputs.Outputs`: the latched estimate topics and /diagnostics;
- the ``~/reset``, ``~/update_now`` and ``~/save`` services and the node's timers, which
  call the controller;
- :class:`~irld_ros.ros.queries.QueryServices`: ``~/get_capability``, ``~/evaluate_path``
  and ``~/get_capability_map``, which answer planners from the current estimate.

Threads: subscription, service and timer callbacks run in the executor, in three callback
groups (inputs, services, timers) that a multi-threaded executor runs side by side;
updates run in the controller's worker, so input keeps flowing while an estimate is
computed.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.callback_groups import CallbackGroup, MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.service import Service
from std_srvs.srv import Trigger

from .. import interfaces as I
from ..core.config import EstimatorConfig
from ..node.controller import EstimatorController
from ..node.diagnostics import DiagnosticReport, LossWatch
from ..node.persistence import StateDir
from ..node.settings import NodeSettings
from ..node.storage import NodeStorage
from .convert import rclpy_qos
from .inputs import LATCHED, InputReaders
from .map_inputs import read_map_file
from .outputs import Outputs
from .parameters import unmatched_qos_overrides
from .queries import QueryServices

__all__ = ["LATCHED", "EstimatorRuntime"]

REORDER_TICK_S = 0.05
"""Period of the steady-clock timer that applies what waited out its reorder window (``reorder_window``)."""


def trigger_service(node: Node, name: str, handler: Callable[[], tuple[bool, str]], group: CallbackGroup | None = None) -> Service:
    """A std_srvs/Trigger service of ``node`` answering ``handler()``'s (success, message), QoS :data:`~irld_ros.interfaces.SERVICE_QOS`."""

    def callback(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = handler()
        return response

    return node.create_service(Trigger, name, callback, qos_profile=rclpy_qos(I.SERVICE_QOS), callback_group=group)


class EstimatorRuntime:
    """Subscriptions, services, timers and publishers of one rclpy node around its controller.

    ``active=False`` builds it inactive (a lifecycle node between configure and activate).
    """

    def __init__(self, node: Node, config: EstimatorConfig, settings: NodeSettings, *, active: bool = True) -> None:
        # first: a state directory that is refused (or held by another node) leaves nothing behind
        storage = NodeStorage(StateDir.of_node(node.get_fully_qualified_name(), settings.state_dir), node.get_logger())
        self.node, self.outputs, self._loss = node, Outputs(node), LossWatch()
        loaded, goal_less, map_error = read_map_file(settings)  # ends the plain node, fails the lifecycle node's configure
        clock_ns = lambda: node.get_clock().now().nanoseconds  # noqa: E731
        self.controller = c = EstimatorController(
            storage, config, settings, outputs=self.outputs, log=node.get_logger(), clock_ns=clock_ns, active=active, map_error=map_error
        )
        on_map = c.set_map_if_new if not settings.map_file or goal_less else None
        inputs, services, timers = (MutuallyExclusiveCallbackGroup() for _ in range(3))  # see the module docstring
        try:  # a bad QoS override raises here: release the state directory and the worker for the next configure
            self.inputs = InputReaders(
                node, c.ingest, c.lock, lambda: c.settings, on_map, inputs, map_file=settings.map_file if goal_less else ""
            )
        except BaseException:
            c.close()
            self.outputs.close()
            raise
        self._services = [
            trigger_service(node, I.SERVICE_RESET, c.reset, services),
            trigger_service(node, I.SERVICE_UPDATE_NOW, c.update_now, services),
            trigger_service(node, I.SERVICE_SAVE, c.save, services),
        ]
        self.queries = QueryServices(node, c, services)
        periodic = [(settings.diagnostics_period, self._publish_diagnostics), (0.1, c.tick), (settings.log_sync_period, c.sync_log)]
        self._timers = [node.create_timer(t, f, callback_group=timers) for t, f in periodic if t > 0]
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # the reorder window is real time, whatever the node's clock
        self._timers.append(node.create_timer(REORDER_TICK_S, self._release_due, callback_group=timers, clock=steady))
        for line in unmatched_qos_overrides(node):
            c.log.warning(line)
        if loaded is not None:
            c.set_map(*loaded)

    @property
    def map_error(self) -> str:
        """Why the map_file did not load ('' when it did or there is none)."""
        return self.controller.map_error

    def activate(self) -> None:
        """Accept input and updates; publish the latest estimate and a diagnostics status."""
        self.controller.activate()
        self._publish_diagnostics()

    def deactivate(self) -> None:
        """Refuse input and updates; publish one last diagnostics status saying so, then nothing."""
        self.controller.deactivate()
        self.outputs.publish_diagnostics(self.report(), force=True)
        self.outputs.active = False

    def apply(self, config: EstimatorConfig, settings: NodeSettings) -> None:
        """New parameter values (validated)."""
        self.controller.apply(config, settings)

    def close(self) -> None:
        """Stop the controller (worker, log, state directory), destroy the ROS entities."""
        self.controller.close()
        for t in self._timers:
            self.node.destroy_timer(t)
        self.inputs.close()
        for srv in self._services:
            self.node.destroy_service(srv)
        self.queries.close()
        self.outputs.close()

    def report(self) -> DiagnosticReport:
        """The node's diagnostics: the controller's report and what the readers can tell of lost samples."""
        maps = self.inputs.maps
        report = self.controller.report(map_rejection=maps.map_rejection, waiting_for=maps.waiting_for())
        with self.controller.lock:
            report.values |= self.inputs.loss.values(self.inputs.queue_depths())
        return self._loss.apply(report)

    def _release_due(self) -> None:
        """Apply the samples and episode commands whose reorder window passed while nothing came."""
        c = self.controller
        with c.lock:
            if c.ingest.tile_map is not None and c.active:
                c.ingest.release_due(c.clock_ns())

    def _publish_diagnostics(self) -> None:
        if self.outputs.active:
            self.outputs.publish_diagnostics(self.report())
