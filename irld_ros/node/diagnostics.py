"""The estimator node's health report: what /diagnostics says, without rclpy.

:func:`diagnostic_report` builds a :class:`DiagnosticReport` (level, one-line message,
key/values) from the parts that own the numbers (ingest, worker, current estimate);
:mod:`irld_ros.ros.outputs` turns it into a ``diagnostic_msgs/DiagnosticStatus``.  The
level follows one order: a map that does not load, or a write that fails, is ERROR; an
inactive lifecycle node, no map yet, no estimate yet or a damaged log is WARN; else OK.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.gridworld import ACTIONS
from .ingest import Ingest
from .worker import CurrentEstimate, UpdateWorker

OK, WARN, ERROR = "OK", "WARN", "ERROR"
"""Report levels, as diagnostic_msgs/DiagnosticStatus names them."""


@dataclass
class DiagnosticReport:
    """One status of the node: ``level`` (:data:`OK`, :data:`WARN` or :data:`ERROR`), a
    one-line ``message`` and key/values (booleans are written ``true`` / ``false``)."""

    level: str
    message: str
    values: dict[str, object] = field(default_factory=dict)


def diagnostic_report(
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
) -> DiagnosticReport:
    """The node's report: lifecycle state, buffer, episodes, last update, rejections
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
        "reorder_waiting": ingest.waiting,
        "held_episode_commands": ingest.held_commands,
        "late_episode_commands": ingest.late_commands,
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
        if store.skipped_records or store.skipped_bytes or store.damaged_copy is not None:
            kept = f", the damaged file kept as {store.damaged_copy}" if store.damaged_copy is not None else ""
            damage = f"transition log was damaged: {store.skipped_records} records skipped{kept}"
        if store.moved_aside is not None:  # a log that could not be read as this map's: kept, not in use
            values["log_set_aside"] = str(store.moved_aside)
            damage = f"the transition log found at start was set aside as {store.moved_aside} (not in use)"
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
        if np.isfinite(est.gamma_std):
            values["gamma"] = f"{est.gamma:.4f}"
            values["gamma_std"] = f"{est.gamma_std:.4f}"
    values |= {f"received.{k}": v for k, v in sorted(ingest.received.items())}
    values |= {f"rejected.{k}": v for k, v in sorted(ingest.rejected.items())}
    if map_rejection:
        values["last_map_rejection"] = map_rejection
    n = len(ingest.buffer)
    if map_error:
        level, message = ERROR, map_error
    elif write_error:
        pending = store.pending if store is not None else 0
        level, message = (
            ERROR,
            f"{write_error}; {pending} accepted transitions held in memory only, lost if the node stops before they are written",
        )
    elif lifecycle_state != "active":
        level, message = WARN, f"node is {lifecycle_state}: input and updates refused"
    elif tm is None and map_rejection:
        level, message = WARN, f"waiting for a valid map; {map_rejection}"
    elif tm is None:
        level, message = WARN, f"waiting for {waiting_for}"
    elif current.last_result.startswith("failed"):
        level, message = ERROR, f"last update {current.last_result}"
    elif est is None:
        level, message = WARN, f"no estimate yet; {n} transitions buffered"
    else:
        level, message = OK, f"estimate from {current.seq + 1} accepted transitions; {n} buffered"
    if damage and level != ERROR:
        level, message = WARN, f"{damage}; {message}"
    return DiagnosticReport(level, message, values)


class LossWatch:
    """Says so while samples are being lost: a report whose ``lost.*`` counts grew since the
    last report it saw goes WARN (unless it is ERROR) and its message begins with how many
    were lost meanwhile; the next report without new loss is as it would be.  The counts
    stay in the values either way."""

    def __init__(self) -> None:
        self.last_total: int | None = None

    def apply(self, report: DiagnosticReport) -> DiagnosticReport:
        """``report`` with the loss since the last one applied (in place; returned)."""
        total = sum(int(v) for k, v in report.values.items() if k.startswith("lost.") and str(v).isdigit())
        new = total - (self.last_total if self.last_total is not None else total)
        self.last_total = total
        if new > 0 and report.level != ERROR:
            report.level, report.message = WARN, f"losing samples: {new} lost since the last status (lost.*); {report.message}"
        return report
