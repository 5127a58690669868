"""The estimator node's machinery, shared by the plain and the lifecycle node.

:class:`EstimatorRuntime` owns, on a given rclpy node, the subscriptions, publishers,
services and timers of ``docs/node.md``, the pairing / episode / buffer state, the
persistence, and one worker thread that runs ``make_estimator(method).fit`` -- the very
code the offline CLI runs -- warm-started from the previous estimate.

Threads: subscription, service and timer callbacks run in the executor; updates run in
the worker, so input keeps flowing while an estimate is computed.  Updates never overlap:
requests arriving during an update coalesce into one more update on the newest data.  A
reset or a new map supersedes a running update: its result is discarded, not published.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter, deque
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from .. import interfaces as I
from ..core.config import EstimatorConfig
from ..core.errors import IRLDError
from ..core.estimators import Estimate, IRLDProblem, make_estimator
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap, save_map
from ..core.scenarios import resolve_map
from ..node import buffers as B
from ..node.capability import capability_grid
from ..node.persistence import (
    TransitionLog,
    estimate_from_snapshot,
    estimate_to_snapshot,
    map_fingerprint,
    read_snapshot,
    remove_snapshot,
    write_snapshot,
)
from ..node.settings import NodeSettings, parse_occupancy_tiles
from . import convert

LATCHED = convert.rclpy_qos(I.LATCHED)
SAMPLE_READER = convert.rclpy_qos(I.SAMPLE_READER)
EPISODE = convert.rclpy_qos(I.EPISODE_QOS)


def default_state_dir(node_name: str) -> Path:
    """``$ROS_HOME/irld_ros/<node>`` (ROS_HOME defaults to ~/.ros)."""
    home = os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")
    return Path(home) / "irld_ros" / node_name


class EstimatorRuntime:
    """Inputs -> pairing -> buffer -> worker fits -> outputs, on one rclpy node."""

    def __init__(self, node: Node, config: EstimatorConfig, settings: NodeSettings) -> None:
        self.node = node
        self.log = node.get_logger()
        self.config = config
        self.settings = settings
        self.active = True
        self.rejected: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._closed = False
        self._generation = 0
        # map-dependent state (None until a map is known)
        self.tile_map: TileMap | None = None
        self.geometry: GridGeometry | None = None
        self.map_error = ""
        self.fingerprint = b""
        self.pairer = B.SamplePairer(tolerance_ns=self._tol_ns(), max_pending=settings.max_pending, rejected=self.rejected)
        self.assembler: B.EpisodeAssembler | None = None
        self.buffer = B.TransitionBuffer(settings.max_transitions, self.rejected)
        self.store: TransitionLog | None = None
        self.state_dir = Path(settings.state_dir).expanduser() if settings.state_dir else default_state_dir(node.get_name())
        self._next_seq = 0
        self._log_records = 0
        self._last_sample_clock_ns = 0
        self._boundaries: deque[tuple[int, str, float]] = deque()
        self._draining = False
        self._grid_msg: OccupancyGrid | None = None
        self._goal_msg: PoseStamped | None = None
        # estimate state
        self.estimate: Estimate | None = None
        self.estimate_seq = -1
        self.estimate_stamp_ns = 0
        self.estimate_n = 0
        self.updates = 0
        self.superseded = 0
        self.last_result = "no update yet"
        self.last_latency_s = float("nan")
        self._update_requested = False
        self._request_clock: float | None = None
        self._updating = False
        self._new_since_update = 0
        self._last_period_update = time.monotonic()
        self._create_entities()
        self._worker = threading.Thread(target=self._work, name="irld_estimator_worker", daemon=True)
        self._worker.start()
        if settings.map_file:
            self._load_map_file(settings.map_file)

    # ------------------------------------------------------------ ROS entities

    def _create_entities(self) -> None:
        n, s = self.node, self.settings
        self.pub_params = n.create_publisher(Float64MultiArray, I.TRANSITION_PARAMETERS.name, LATCHED)
        self.pub_std = n.create_publisher(Float64MultiArray, I.TRANSITION_PARAMETER_STD.name, LATCHED)
        self.pub_names = n.create_publisher(String, I.TILE_TYPES.name, LATCHED)
        self.pub_capability = n.create_publisher(OccupancyGrid, I.CAPABILITY_MAP.name, LATCHED)
        self.pub_markers = n.create_publisher(MarkerArray, I.MARKERS.name, LATCHED)
        self.pub_diag = n.create_publisher(DiagnosticArray, I.DIAGNOSTICS.name, convert.rclpy_qos(I.DIAGNOSTICS.qos))
        self._subs = [
            n.create_subscription(PoseStamped, I.POSE.name, self._on_pose, SAMPLE_READER),
            n.create_subscription(TwistStamped, I.ACTION.name, self._on_action, SAMPLE_READER),
            n.create_subscription(String, I.EPISODE.name, self._on_episode, EPISODE),
        ]
        if not s.map_file:
            self._subs += [
                n.create_subscription(OccupancyGrid, I.MAP.name, self._on_map, LATCHED),
                n.create_subscription(PoseStamped, I.GOAL.name, self._on_goal, LATCHED),
            ]
        self._services = [
            n.create_service(Trigger, I.SERVICE_RESET, self._srv_reset),
            n.create_service(Trigger, I.SERVICE_UPDATE_NOW, self._srv_update_now),
            n.create_service(Trigger, I.SERVICE_SAVE, self._srv_save),
        ]
        self._timers = [
            n.create_timer(s.diagnostics_period, self._publish_diagnostics),
            n.create_timer(0.1, self._tick),
        ]
        if s.log_sync_period > 0:
            self._timers.append(n.create_timer(s.log_sync_period, self._sync_log))

    def close(self) -> None:
        """Stop the worker, fsync and close the log, destroy the ROS entities."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._wake.notify_all()
        self._worker.join(timeout=2.0)
        with self._lock:
            if self.store is not None:
                self.store.close()
        for t in self._timers:
            self.node.destroy_timer(t)
        for sub in self._subs:
            self.node.destroy_subscription(sub)
        for srv in self._services:
            self.node.destroy_service(srv)
        for pub in (self.pub_params, self.pub_std, self.pub_names, self.pub_capability, self.pub_markers, self.pub_diag):
            self.node.destroy_publisher(pub)

    def apply(self, config: EstimatorConfig, settings: NodeSettings) -> None:
        """New parameter values (validated); they take effect at the next update."""
        with self._lock:
            self.config, self.settings = config, settings
            self.pairer.configure(tolerance_ns=self._tol_ns(), max_pending=settings.max_pending)
            self.buffer.set_bound(settings.max_transitions)
            if self.assembler is not None:
                self.assembler.gap_ns = int(settings.episode_gap * 1e9)

    def _tol_ns(self) -> int:
        return int(round(self.settings.pairing_tolerance * 1e9))

    # ------------------------------------------------------------ map

    def _load_map_file(self, spec: str) -> None:
        try:
            tile_map = resolve_map(spec)
            H, W = tile_map.shape
            s = self.settings
            geometry = GridGeometry(H, W, resolution=s.resolution, origin_x=s.origin_x, origin_y=s.origin_y, frame_id=s.frame_id)
        except IRLDError as exc:
            self.rejected[I.INVALID_MAP_FILE] += 1
            self.map_error = f"map_file {spec!r}: {exc}"
            self.log.error(self.map_error)
            return
        self._set_map(tile_map, geometry)

    def _on_map(self, msg: OccupancyGrid) -> None:
        self.received["map"] += 1
        self._grid_msg = msg
        self._map_from_topics()

    def _on_goal(self, msg: PoseStamped) -> None:
        self.received["goal"] += 1
        self._goal_msg = msg
        self._map_from_topics()

    def _map_from_topics(self) -> None:
        grid, goal = self._grid_msg, self._goal_msg
        if grid is None or goal is None:
            return
        try:
            geometry = convert.geometry_of_grid(grid)
            if goal.header.frame_id != geometry.frame_id:
                raise IRLDError(f"goal frame_id {goal.header.frame_id!r} differs from the map's {geometry.frame_id!r}")
            cell = convert.pose_to_cell(goal, geometry)
            if cell is None:
                raise IRLDError(f"goal ({goal.pose.position.x:g}, {goal.pose.position.y:g}) is not a finite point on the map")
            s = self.settings
            tile_map = convert.grid_to_tile_map(
                grid, value_to_tile=parse_occupancy_tiles(s.occupancy_tiles), goal=cell, goal_reward=s.goal_reward, wrap=s.grid_wrap
            )
        except IRLDError as exc:
            self.rejected[I.INVALID_MAP] += 1
            self.log.warning(f"rejected map: {exc}")
            self._grid_msg = self._goal_msg = None
            return
        if self.tile_map is not None and map_fingerprint(tile_map) == self.fingerprint and geometry == self.geometry:
            return
        self._set_map(tile_map, geometry)

    def _set_map(self, tile_map: TileMap, geometry: GridGeometry) -> None:
        """Switch to a map: open its state, restore transitions and the last estimate."""
        with self._lock:
            self._generation += 1
            if self.store is not None:
                self.store.close()
            self.tile_map, self.geometry, self.map_error = tile_map, geometry, ""
            self.fingerprint = map_fingerprint(tile_map)
            self.pairer.clear()
            self.buffer.clear()
            self._boundaries.clear()
            self.estimate, self.estimate_seq, self.estimate_stamp_ns = None, -1, 0
            self.store = TransitionLog(self.state_dir, self.fingerprint)
            records = self.store.open()
            if self.store.torn_bytes:
                self.log.warning(f"dropped a torn last record ({self.store.torn_bytes} bytes) of {self.store.path}")
            if self.store.moved_aside is not None:
                self.log.warning(f"transition log was for another map; moved it to {self.store.moved_aside}")
            for r in records:
                self.buffer.append(r)
            self._log_records = len(records)
            self._next_seq = records[-1].seq + 1 if records else 0
            next_episode = max((r.episode for r in records), default=-1) + 1
            self.assembler = B.EpisodeAssembler(
                np.asarray(IRLDProblem.create(tile_map, self.config).succ),
                gap_ns=int(self.settings.episode_gap * 1e9),
                rejected=self.rejected,
                next_episode=next_episode,
            )
            snap = read_snapshot(self.state_dir, self.fingerprint)
            if snap is not None:
                self.estimate = estimate_from_snapshot(snap)
                self.estimate_seq, self.estimate_stamp_ns, self.estimate_n = (
                    int(snap["last_seq"]),
                    int(snap["stamp_ns"]),
                    int(snap["n_transitions"]),
                )
                self.last_result = f"restored from {self.state_dir / 'estimate.json'}"
            self._new_since_update = sum(1 for r in self.buffer.records() if r.seq > self.estimate_seq)
            self.log.info(
                f"map {tile_map.name!r} ({tile_map.shape[0]} x {tile_map.shape[1]}, tile types {', '.join(tile_map.tile_names)}); {len(records)} transitions restored from {self.store.path}"
            )
            self._publish_estimate()
            self._check_count_trigger()

    # ------------------------------------------------------------ inputs

    def _admit(self, frame_id: str, stamp_ns: int) -> bool:
        """Common checks of a pose or action; counts the reason when it is refused."""
        if not self.active:
            self.rejected[I.INACTIVE] += 1
            return False
        if self.geometry is None:
            self.rejected[I.NO_MAP] += 1
            return False
        if frame_id != self.geometry.frame_id:
            self.rejected[I.WRONG_FRAME] += 1
            return False
        if stamp_ns > self.node.get_clock().now().nanoseconds + int(self.settings.max_future * 1e9):
            self.rejected[I.IN_FUTURE] += 1
            return False
        return True

    def _on_pose(self, msg: PoseStamped, info: dict) -> None:
        self.received["pose"] += 1
        stamp = convert.stamp_to_ns(msg.header.stamp)
        with self._lock:
            if not self._admit(msg.header.frame_id, stamp):
                return
            assert self.geometry is not None and self.tile_map is not None
            if not convert.pose_is_finite(msg):
                self.rejected[I.POSE_NOT_FINITE] += 1
                return
            cell = convert.pose_to_cell(msg, self.geometry)
            if cell is None:
                self.rejected[I.POSE_OFF_MAP] += 1
                return
            sample = self.pairer.add_pose(stamp, self.tile_map.state_of(*cell), int(info.get("source_timestamp", 0)))
            if sample is not None:
                self._on_sample(sample)
            self._take_queued()

    def _on_action(self, msg: TwistStamped, info: dict) -> None:
        self.received["action"] += 1
        stamp = convert.stamp_to_ns(msg.header.stamp)
        with self._lock:
            if not self._admit(msg.header.frame_id, stamp):
                return
            action = convert.twist_to_action(msg, stay_speed=self.settings.stay_speed)
            if action is None:
                self.rejected[I.ACTION_NOT_FINITE] += 1
                return
            sample = self.pairer.add_action(stamp, action, int(info.get("source_timestamp", 0)))
            if sample is not None:
                self._on_sample(sample)
            self._take_queued()

    def _on_episode(self, msg: String, info: dict) -> None:
        """An episode "start" / "end", applied in publication order (see :meth:`_drain_inputs`)."""
        with self._lock:
            if self._hold_command(msg, info):
                self._take_queued()

    def _take_queued(self) -> None:
        """Handle every pose and action already queued, then any held episode command.

        One executor wake-up then serves a burst of messages instead of one per topic,
        which is what lets the node keep up with thousands of pairs per second.
        """
        if self._draining:
            return
        self._draining = True
        try:
            self._drain_inputs()
        finally:
            self._draining = False
        if self._boundaries:
            self._apply_boundaries(None)

    def _hold_command(self, msg: String, info: dict) -> bool:
        self.received["episode"] += 1
        if not self.active or self.assembler is None:
            self.rejected[I.INACTIVE if not self.active else I.NO_MAP] += 1
            return False
        command = msg.data.strip().lower()
        if command not in ("start", "end"):
            self.rejected[I.BAD_EPISODE_COMMAND] += 1
            return False
        self._boundaries.append((int(info.get("source_timestamp", 0)), command, time.monotonic()))
        return True

    def _poll_commands(self) -> None:
        """Hold every episode command already queued in its reader (without applying it)."""
        sub = self._subs[2]
        while True:
            taken = self._take(sub)
            if taken is None:
                return
            self._hold_command(*taken)

    @staticmethod
    def _take(sub) -> tuple | None:
        try:
            with sub.handle:
                return sub.handle.take_message(sub.msg_type, sub.raw)
        except Exception:  # noqa: BLE001 - a destroyed reader has nothing queued
            return None

    def _apply_boundaries(self, before_source_ns: int | None) -> None:
        """Apply held episode commands published before ``before_source_ns`` (all if None)."""
        assert self.assembler is not None
        while self._boundaries and (before_source_ns is None or self._boundaries[0][0] < before_source_ns):
            _, command, _ = self._boundaries.popleft()
            if command == "start":
                self.assembler.start()
            elif self.assembler.end():
                self._episode_ended()

    def _drain_inputs(self) -> None:
        """Take and handle every pose and action already queued in the DDS readers.

        "start"/"end" travel on their own topic, so the executor may take one while the
        last samples of its episode still wait in the pose/action readers, or take a
        sample before the command published just before it.  So before a command is
        applied the queued samples are handled, and before each sample the queued
        commands are taken; a command applies just before the first sample published
        after it (by DDS source timestamp).
        """
        poses, actions = self._subs[0], self._subs[1]
        for _ in range(10 * self.settings.max_pending + 1000):  # bounded: new messages keep coming
            pose, action = self._take(poses), self._take(actions)  # alternate, so pairs form as they come
            if pose is not None:
                poses.callback(*pose)
            if action is not None:
                actions.callback(*action)
            if pose is None and action is None:
                break

    def _on_sample(self, sample: B.PairedSample) -> None:
        assert self.assembler is not None and self.store is not None
        self._last_sample_clock_ns = self.node.get_clock().now().nanoseconds
        self._poll_commands()  # a command published before this sample may still be queued
        if self._boundaries:
            self._apply_boundaries(sample.source_ns)
        tr, ended = self.assembler.add(sample)
        if ended:
            self._episode_ended()
        if tr is None:
            return
        record = B.TransitionRecord(self._next_seq, *tr)
        self._next_seq += 1
        self.store.append([record])
        if self.settings.log_sync_period == 0:
            self.store.sync()
        self._log_records += 1
        self.buffer.append(record)
        self._new_since_update += 1
        if self._log_records > 2 * self.settings.max_transitions:
            self.store.rewrite(self.buffer.records())
            self._log_records = len(self.buffer)
        self._check_count_trigger()

    def _episode_ended(self) -> None:
        if self.settings.update_on_episode_end and self._new_since_update > 0:
            self._request_update()

    def _check_count_trigger(self) -> None:
        n = self.settings.update_every
        if n > 0 and self._new_since_update >= n:
            self._request_update()

    def _tick(self) -> None:
        """Episode end by time gap (node clock) and the periodic update trigger."""
        with self._lock:
            if self.assembler is None or not self.active:
                return
            gap_ns = int(self.settings.episode_gap * 1e9)
            if self.assembler.in_episode and self.node.get_clock().now().nanoseconds - self._last_sample_clock_ns > gap_ns:
                self.assembler.end()
                self._episode_ended()
            period = self.settings.update_period
            if period > 0 and time.monotonic() - self._last_period_update >= period:
                self._last_period_update = time.monotonic()
                if self._new_since_update > 0:
                    self._request_update()

    def _sync_log(self) -> None:
        with self._lock:
            if self.store is not None:
                self.store.sync()

    # ------------------------------------------------------------ updates

    def _request_update(self) -> None:
        if not self._update_requested:
            self._request_clock = time.perf_counter()
        self._update_requested = True
        self._wake.notify_all()

    def _work(self) -> None:
        while True:
            with self._lock:
                while not self._update_requested and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                self._update_requested = False
                requested_at = self._request_clock or time.perf_counter()
                job = self._prepare_job()
                self._updating = job is not None
            if job is None:
                continue
            generation, tile_map, config, data, last_seq, stamp_ns, n, warm = job
            try:
                problem = IRLDProblem.create(tile_map, config)
                estimate = make_estimator(config.method).fit(problem, data, warm_start=warm)
                error = ""
            except Exception as exc:  # noqa: BLE001 - any failure of a fit is reported, never fatal
                estimate, error = None, f"{type(exc).__name__}: {exc}" if not isinstance(exc, IRLDError) else str(exc)
            with self._lock:
                self._updating = False
                if self._closed:
                    return
                if generation != self._generation:
                    self.superseded += 1
                    self.last_result = "superseded (reset or new map during the update)"
                    continue
                if estimate is None:
                    self.last_result = f"failed: {error}"
                    self.log.error(f"update failed: {error}")
                    continue
                self.estimate, self.estimate_seq, self.estimate_stamp_ns, self.estimate_n = estimate, last_seq, stamp_ns, n
                self.updates += 1
                self._new_since_update = sum(1 for r in self.buffer.records() if r.seq > last_seq)
                self.last_result = (
                    f"ok: {config.method} on {n} transitions, {estimate.iterations} iterations, converged={estimate.converged}"
                )
                try:
                    write_snapshot(
                        self.state_dir,
                        estimate_to_snapshot(
                            estimate,
                            last_seq=last_seq,
                            stamp_ns=stamp_ns,
                            n_transitions=n,
                            fingerprint=self.fingerprint,
                            config=config.to_dict(),
                        ),
                    )
                except OSError as exc:
                    self.log.error(f"cannot write the estimate snapshot in {self.state_dir}: {exc.strerror}")
                self._publish_estimate()
                self.last_latency_s = time.perf_counter() - requested_at

    def _prepare_job(self) -> tuple | None:
        """Everything a fit needs, copied under the lock (None if there is nothing to fit)."""
        if self.tile_map is None or len(self.buffer) == 0 or not self.active:
            return None
        data = self.buffer.transitions(forgetting_factor=self.settings.forgetting_factor)
        warm = self.estimate if self.estimate is not None and self.estimate.probs.shape[0] == self.tile_map.n_tile_types else None
        return (
            self._generation,
            self.tile_map,
            self.config,
            data,
            self.buffer.last_seq,
            self.buffer.newest_stamp_ns,
            len(self.buffer),
            warm,
        )

    @property
    def busy(self) -> bool:
        """An update is running or requested."""
        return self._updating or self._update_requested

    # ------------------------------------------------------------ outputs

    def _publish_estimate(self) -> None:
        """Publish the current estimate (NaN parameters / unknown map if there is none)."""
        if self.tile_map is None or self.geometry is None or self._closed:
            return
        try:
            self._publish_estimate_now()
        except Exception:
            if self.node.context.ok():
                raise
            # SIGINT / SIGTERM shut the context down under us: nothing to publish to

    def _publish_estimate_now(self) -> None:
        assert self.tile_map is not None and self.geometry is not None
        tm, est = self.tile_map, self.estimate
        stamp = convert.ns_to_stamp(self.estimate_stamp_ns) if est is not None else self.node.get_clock().now().to_msg()
        if est is not None:
            probs, std = est.probs, est.prob_std
        else:
            probs = std = np.full((tm.n_tile_types, 5, 5), np.nan)
        self.pub_names.publish(String(data=",".join(tm.tile_names)))
        self.pub_params.publish(convert.array_msg(probs, tm.tile_names))
        self.pub_std.publish(convert.array_msg(std, tm.tile_names))
        grid = capability_grid(tm, est)
        self.pub_capability.publish(convert.capability_msg(grid, self.geometry, stamp))
        self.pub_markers.publish(convert.capability_markers(grid, self.geometry, stamp))

    def republish(self) -> None:
        """Publish the latest estimate again (lifecycle activation)."""
        with self._lock:
            self._publish_estimate()

    def diagnostics(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus: buffer, episodes, last update, rejections."""
        with self._lock:
            est = self.estimate
            values: dict[str, object] = {
                "map": "" if self.tile_map is None else f"{self.tile_map.name} {self.tile_map.shape[0]}x{self.tile_map.shape[1]}",
                "method": self.config.method,
                "buffered_transitions": len(self.buffer),
                "accepted_transitions": self._next_seq,
                "new_transitions_since_update": self._new_since_update,
                "episodes": self.assembler.episodes_seen if self.assembler else 0,
                "pending_poses": self.pairer.pending[0],
                "pending_actions": self.pairer.pending[1],
                "updates": self.updates,
                "update_running": self._updating,
                "superseded_updates": self.superseded,
                "last_update_result": self.last_result,
                "last_update_latency_s": f"{self.last_latency_s:.4f}",
                "estimate_seq": self.estimate_seq,
                "estimate_stamp_ns": self.estimate_stamp_ns,
                "state_dir": str(self.state_dir),
            }
            if est is not None:
                values |= {f"log_likelihood.{k}": f"{v:.6f}" for k, v in est.log_likelihood.items()}
                values |= {"converged": est.converged, "iterations": est.iterations, "fit_wall_time_s": f"{est.wall_time_s:.4f}"}
                for name, share, ident in zip(est.tile_names, est.information_share, est.identifiable):
                    values[f"information_share.{name}"] = f"{share:.4f}"
                    values[f"identifiable.{name}"] = bool(ident)
            values |= {f"received.{k}": v for k, v in sorted(self.received.items())}
            values |= {f"rejected.{k}": v for k, v in sorted(self.rejected.items())}
            if self.map_error:
                level, message = DiagnosticStatus.ERROR, self.map_error
            elif self.tile_map is None:
                level, message = DiagnosticStatus.WARN, "waiting for a map (map_file parameter, or the map and goal topics)"
            elif self.last_result.startswith("failed"):
                level, message = DiagnosticStatus.ERROR, f"last update {self.last_result}"
            elif est is None:
                level, message = DiagnosticStatus.WARN, f"no estimate yet; {len(self.buffer)} transitions buffered"
            else:
                level, message = (
                    DiagnosticStatus.OK,
                    f"estimate from {self.estimate_seq + 1} accepted transitions; {len(self.buffer)} buffered",
                )
        return DiagnosticStatus(
            level=level,
            name=f"{self.node.get_fully_qualified_name()}: capability estimator",
            message=message,
            hardware_id=self.node.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=str(v).lower() if isinstance(v, bool) else str(v)) for k, v in values.items()],
        )

    def _publish_diagnostics(self) -> None:
        msg = DiagnosticArray(status=[self.diagnostics()])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        try:
            self.pub_diag.publish(msg)
        except Exception:
            if self.node.context.ok():
                raise

    # ------------------------------------------------------------ services

    def _srv_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if self.tile_map is None or self.store is None:
                response.success, response.message = False, "no map yet, nothing to reset"
                return response
            n = len(self.buffer)
            self._generation += 1
            self.buffer.clear()
            self.pairer.clear()
            self._boundaries.clear()
            if self.assembler is not None:
                self.assembler.start()
            self.store.rewrite([])
            remove_snapshot(self.state_dir)
            self._next_seq = self._log_records = self._new_since_update = 0
            self._update_requested = False
            self.estimate, self.estimate_seq, self.estimate_stamp_ns = None, -1, 0
            self.last_result = "reset"
            self._publish_estimate()
        response.success, response.message = True, f"cleared {n} transitions and the estimate"
        return response

    def _srv_update_now(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if self.tile_map is None:
                response.success, response.message = False, "no map yet"
            elif len(self.buffer) == 0:
                response.success, response.message = False, "no transitions buffered yet"
            elif not self.active:
                response.success, response.message = False, "node is not active"
            else:
                self._request_update()
                response.success, response.message = True, f"update queued on {len(self.buffer)} transitions"
        return response

    def _srv_save(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if self.tile_map is None or self.store is None:
                response.success, response.message = False, "no map yet, nothing to save"
                return response
            try:
                self.store.sync()
                save_map(self.tile_map, self.state_dir / "map.yaml")
                saved = [str(self.store.path), str(self.state_dir / "map.yaml")]
                if self.estimate is not None:
                    snap = estimate_to_snapshot(
                        self.estimate,
                        last_seq=self.estimate_seq,
                        stamp_ns=self.estimate_stamp_ns,
                        n_transitions=self.estimate_n,
                        fingerprint=self.fingerprint,
                        config=self.config.to_dict(),
                    )
                    saved.append(str(write_snapshot(self.state_dir, snap)))
            except OSError as exc:
                response.success, response.message = False, f"cannot save in {self.state_dir}: {exc.strerror}"
                return response
        response.success, response.message = True, f"saved {len(self.buffer)} transitions: " + ", ".join(saved)
        return response
