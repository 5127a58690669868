"""The estimator node's outputs: the latched estimate topics and /diagnostics.

:class:`Outputs` owns the publishers of ``docs/node.md``: the person model (one
``irld_msgs/PersonModel`` per estimate), the capability map, its uncertainty and its markers (all latched,
as nav2's map_server publishes maps) and the diagnostics.  It publishes only while
:attr:`Outputs.active`: a lifecycle node opens the gate on activate and closes it on
deactivate, as nav2's lifecycle publishers do; a plain node keeps it open.

:func:`diagnostic_status` writes the node's report (:mod:`irld_ros.node.diagnostics`) as a
``DiagnosticStatus``.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from irld_msgs.msg import PersonModel

from .. import interfaces as I
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..node.capability import capability_grid, capability_std_grid
from ..node.diagnostics import DiagnosticReport
from ..node.worker import CurrentEstimate
from . import convert
from .inputs import LATCHED


class Outputs:
    """The node's publishers, gated by :attr:`active`."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.active = True
        """Publishing is allowed (a lifecycle node opens it only while active)."""
        self.person_model = node.create_publisher(PersonModel, I.PERSON_MODEL.name, LATCHED)
        self.capability = node.create_publisher(OccupancyGrid, I.CAPABILITY_MAP.name, LATCHED)
        self.capability_std = node.create_publisher(OccupancyGrid, I.CAPABILITY_STD.name, LATCHED)
        self.capability_fine = node.create_publisher(OccupancyGrid, I.CAPABILITY_MAP_FINE.name, LATCHED)
        self.markers = node.create_publisher(MarkerArray, I.MARKERS.name, LATCHED)
        self.goal_posterior = node.create_publisher(Float64MultiArray, I.GOAL_POSTERIOR.name, LATCHED)
        self.diagnostics = node.create_publisher(DiagnosticArray, I.DIAGNOSTICS.name, convert.rclpy_qos(I.DIAGNOSTICS.qos))
        self._closed = False

    def close(self) -> None:
        """Destroy the publishers."""
        self._closed = True
        for pub in (
            self.person_model,
            self.capability,
            self.capability_std,
            self.capability_fine,
            self.markers,
            self.goal_posterior,
            self.diagnostics,
        ):
            self.node.destroy_publisher(pub)

    def _may_publish(self) -> bool:
        return self.active and not self._closed

    def publish_estimate(
        self, tile_map: TileMap, geometry: GridGeometry, current: CurrentEstimate, *, map_load_time_ns: int | None = None
    ) -> None:
        """Publish the current estimate: a person model saying there is none (NaN) and an unknown (-1) map if there is none.

        ``map_load_time_ns``: when the map was loaded (node clock), the capability map's ``info.map_load_time``.
        """
        if not self._may_publish():
            return
        map_load_time = convert.ns_to_stamp(map_load_time_ns) if map_load_time_ns is not None else None
        try:
            self._publish_estimate(tile_map, geometry, current, map_load_time)
        except Exception:
            if self.node.context.ok():
                raise
            # SIGINT / SIGTERM shut the context down under us: nothing to publish to

    def _publish_estimate(self, tm: TileMap, geometry: GridGeometry, current: CurrentEstimate, map_load_time: Time | None) -> None:
        est = current.estimate
        stamp = convert.ns_to_stamp(current.stamp_ns) if est is not None else self.node.get_clock().now().to_msg()
        self.person_model.publish(convert.person_model_msg(current.person_model(tm.tile_names), geometry.frame_id, stamp))
        grid = capability_grid(tm, est)
        self.capability.publish(convert.capability_msg(grid, geometry, stamp, map_load_time=map_load_time))
        self.capability_std.publish(convert.capability_msg(capability_std_grid(tm, est), geometry, stamp, map_load_time=map_load_time))
        if tm.placement is not None:  # a building map: also on its nav2 map's grid (docs/maps.md)
            self.capability_fine.publish(
                convert.capability_fine_msg(grid, tm.placement, geometry.frame_id, stamp, map_load_time=map_load_time)
            )
        self.markers.publish(convert.capability_markers(grid, geometry, stamp))
        if est is not None and "goal_posterior" in est.extra:
            self.goal_posterior.publish(convert.goal_posterior_msg(**est.extra["goal_posterior"]))

    def publish_diagnostics(self, report: DiagnosticReport, *, force: bool = False) -> None:
        """Publish the node's report on /diagnostics (``force``: also while inactive, for the last one on deactivate)."""
        if not (self._may_publish() or (force and not self._closed)):
            return
        msg = DiagnosticArray(status=[diagnostic_status(self.node, report)])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        try:
            self.diagnostics.publish(msg)
        except Exception:
            if self.node.context.ok():
                raise


def diagnostic_status(node: Node, report: DiagnosticReport) -> DiagnosticStatus:
    """The node's ``DiagnosticStatus`` of ``report``, named after the node."""
    name = node.get_fully_qualified_name()
    return DiagnosticStatus(
        level=getattr(DiagnosticStatus, report.level),
        name=f"{name}: capability estimator",
        message=report.message,
        hardware_id=name,
        values=[KeyValue(key=k, value=str(v).lower() if isinstance(v, bool) else str(v)) for k, v in report.values.items()],
    )
