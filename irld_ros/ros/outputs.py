"""The estimator node's outputs: the latched estimate topics and /diagnostics.

:class:`Outputs` owns the publishers of ``docs/node.md``: transition parameters, their
standard deviations, the tile types, the capability map, its uncertainty and its markers (all latched,
as nav2's map_server publishes maps) and the diagnostics.  It publishes only while
:attr:`Outputs.active`: a lifecycle node opens the gate on activate and closes it on
deactivate, as nav2's lifecycle publishers do; a plain node keeps it open.

:func:`diagnostic_status` builds the node's ``DiagnosticStatus`` from the parts that own
the numbers (ingest, worker, current estimate).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String
from visualization_msgs.msg import MarkerArray

from .. import interfaces as I
from ..core.geometry import GridGeometry
from ..core.gridworld import ACTIONS, TileMap
from ..node.capability import capability_grid, capability_std_grid
from ..node.ingest import Ingest
from ..node.worker import CurrentEstimate, UpdateWorker
from . import convert
from .inputs import LATCHED


class Outputs:
    """The node's publishers, gated by :attr:`active`."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.active = True
        """Publishing is allowed (a lifecycle node opens it only while active)."""
        self.params = node.create_publisher(Float64MultiArray, I.TRANSITION_PARAMETERS.name, LATCHED)
        self.std = node.create_publisher(Float64MultiArray, I.TRANSITION_PARAMETER_STD.name, LATCHED)
        self.names = node.create_publisher(String, I.TILE_TYPES.name, LATCHED)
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
            self.params,
            self.std,
            self.names,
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
        self, tile_map: TileMap, geometry: GridGeometry, current: CurrentEstimate, *, map_load_time: Time | None = None
    ) -> None:
        """Publish the current estimate: NaN parameters and an unknown (-1) map if there is none.

        ``map_load_time``: when the map was loaded, the capability map's ``info.map_load_time``.
        """
        if not self._may_publish():
            return
        try:
            self._publish_estimate(tile_map, geometry, current, map_load_time)
        except Exception:
            if self.node.context.ok():
                raise
            # SIGINT / SIGTERM shut the context down under us: nothing to publish to

    def _publish_estimate(self, tm: TileMap, geometry: GridGeometry, current: CurrentEstimate, map_load_time: Time | None) -> None:
        est = current.estimate
        if est is not None:
            stamp = convert.ns_to_stamp(current.stamp_ns)
            probs, std = est.probs, est.prob_std
        else:
            stamp = self.node.get_clock().now().to_msg()
            probs = std = np.full((tm.n_tile_types, 5, 5), np.nan)
        self.names.publish(String(data=",".join(tm.tile_names)))
        self.params.publish(convert.array_msg(probs, tm.tile_names))
        self.std.publish(convert.array_msg(std, tm.tile_names))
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

    def publish_diagnostics(self, status: DiagnosticStatus, *, force: bool = False) -> None:
        """Publish one status on /diagnostics (``force``: also while inactive, for the last one on deactivate)."""
        if not (self._may_publish() or (force and not self._closed)):
            return
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        try:
            self.diagnostics.publish(msg)
        except Exception:
            if self.node.context.ok():
                raise


def diagnostic_status(
    node: Node,
    *,
    ingest: Ingest,
    worker: UpdateWorker,
    current: CurrentEstimate,
    method: str,
    state_dir: Path,
    map_error: str,
    lifecycle_state: str,
    map_rejection: str = "",
    snapshot_error: str = "",
    waiting_for: str = "a map (map_file parameter, or the map and goal topics)",
) -> DiagnosticStatus:
    """The node's DiagnosticStatus: lifecycle state, buffer, episodes, last update, rejections
    (``waiting_for``: what the node needs while it has no map)."""
    tm, est = ingest.tile_map, current.estimate
    values: dict[str, object] = {
        "lifecycle_state": lifecycle_state,
        "map": "" if tm is None else f"{tm.name} {tm.shape[0]}x{tm.shape[1]}",
        "method": method,
        "buffered_transitions": len(ingest.buffer),
        "accepted_transitions": ingest.accepted,
        "new_transitions_since_update": ingest.new_since_update,
        "episodes": ingest.episodes,
        "pending_poses": ingest.pending[0],
        "pending_actions": ingest.pending[1],
        "updates": current.updates,
        "update_running": worker.running,
        "superseded_updates": worker.superseded,
        "last_update_result": current.last_result,
        "last_update_latency_s": f"{current.last_latency_s:.4f}",
        "estimate_seq": current.seq,
        "estimate_stamp_ns": current.stamp_ns,
        "state_dir": str(state_dir),
    }
    store = ingest.store
    write_error, damage = snapshot_error, ""
    if store is not None:
        values["log_pending_transitions"] = store.pending  # accepted but not yet written (a failing disk)
        values["log_skipped_records"] = store.skipped_records  # lost to damage found when the log was opened
        write_error = store.error or snapshot_error
        if store.skipped_records or store.skipped_bytes:
            kept = f", the damaged file kept as {store.damaged_copy}" if store.damaged_copy is not None else ""
            damage = f"transition log was damaged: {store.skipped_records} records skipped{kept}"
    if write_error:
        values["write_error"] = write_error
    if est is not None:
        values |= {f"log_likelihood.{k}": f"{v:.6f}" for k, v in est.log_likelihood.items()}
        values |= {"converged": est.converged, "iterations": est.iterations, "fit_wall_time_s": f"{est.wall_time_s:.4f}"}
        for name, share, ident in zip(est.tile_names, est.information_share, est.identifiable):
            values[f"information_share.{name}"] = f"{share:.4f}"
            values[f"identifiable.{name}"] = bool(ident)
        for name, row in zip(est.tile_names, np.asarray(est.action_identifiable, dtype=bool)):
            values[f"unidentified_actions.{name}"] = ",".join(a for a, ok in zip(ACTIONS, row) if not ok)
        values["beta"] = f"{est.beta:.4f}"
        if np.isfinite(est.beta_std):
            values["beta_std"] = f"{est.beta_std:.4f}"
    values |= {f"received.{k}": v for k, v in sorted(ingest.received.items())}
    values |= {f"rejected.{k}": v for k, v in sorted(ingest.rejected.items())}
    if map_rejection:
        values["last_map_rejection"] = map_rejection
    n = len(ingest.buffer)
    if map_error:
        level, message = DiagnosticStatus.ERROR, map_error
    elif write_error:
        pending = store.pending if store is not None else 0
        level, message = DiagnosticStatus.ERROR, f"{write_error}; {pending} accepted transitions kept in memory"
    elif lifecycle_state != "active":
        level, message = DiagnosticStatus.WARN, f"node is {lifecycle_state}: input and updates refused"
    elif tm is None and map_rejection:
        level, message = DiagnosticStatus.WARN, f"waiting for a valid map; {map_rejection}"
    elif tm is None:
        level, message = DiagnosticStatus.WARN, f"waiting for {waiting_for}"
    elif current.last_result.startswith("failed"):
        level, message = DiagnosticStatus.ERROR, f"last update {current.last_result}"
    elif est is None:
        level, message = DiagnosticStatus.WARN, f"no estimate yet; {n} transitions buffered"
    else:
        level, message = DiagnosticStatus.OK, f"estimate from {current.seq + 1} accepted transitions; {n} buffered"
    if damage and level != DiagnosticStatus.ERROR:
        level, message = DiagnosticStatus.WARN, f"{damage}; {message}"
    name = node.get_fully_qualified_name()
    return DiagnosticStatus(
        level=level,
        name=f"{name}: capability estimator",
        message=message,
        hardware_id=name,
        values=[KeyValue(key=k, value=str(v).lower() if isinstance(v, bool) else str(v)) for k, v in values.items()],
    )
