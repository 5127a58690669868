"""The estimator node's subscriptions: messages in, plain values to :class:`~irld_ros.node.ingest.Ingest`.

:class:`InputReaders` owns the readers of the person's poses, actions and episode
commands and, when no ``map_file`` is set, of the map, goal and regions (only of the goal
when the ``map_file`` is a map without one, a bare nav2 map).  Each callback takes the
values the node needs from its message (header stamp in ns, map-frame point, action
index, DDS source timestamp) and hands them to the ingest under the node's lock.

Bursts are drained: one executor wake-up takes every pose and action already queued in
the readers (:func:`take_queued_message`), as serialized bytes whose few used fields
:mod:`irld_ros.ros.wire` reads, so the node keeps up with thousands of pairs per second;
episode commands, which travel on their own topic, are applied in publication order
relative to the samples (see :meth:`InputReaders._take_queued`).  What the readers can
tell of samples lost before they were taken is counted in :class:`~irld_ros.ros.loss.ReaderLoss`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSPolicyKind, QoSProfile
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.subscription import Subscription
from std_msgs.msg import String

from .. import interfaces as I
from ..core.bounds import MAX_MESSAGE_CHARS, short_repr, shorten
from ..core.errors import IRLDError
from ..core.geometry import GridGeometry, action_of_velocity, map_geometry
from ..core.gridworld import TileMap
from ..core.observation import pose_std_of_covariance
from ..core.pairing import ObservedPose, PairedSample
from ..core.scenarios import resolve_map
from ..node.ingest import Ingest
from ..node.settings import NodeSettings, parse_occupancy_tiles
from . import convert, wire
from .loss import ReaderLoss

LATCHED = convert.rclpy_qos(I.LATCHED)


def check_reader_qos(qos: QoSProfile) -> SetParametersResult:
    """Accept an input reader's QoS after its overrides: a keep_last depth of at least 1."""
    if qos.history == HistoryPolicy.KEEP_LAST and qos.depth < 1:
        return SetParametersResult(successful=False, reason=f"depth must be >= 1, got {qos.depth}")
    return SetParametersResult(successful=True)


READER_OVERRIDES = QoSOverridingOptions(policy_kinds=[QoSPolicyKind[p.upper()] for p in I.READER_OVERRIDES], callback=check_reader_qos)
"""The standard ``qos_overrides`` parameters of the pose, action and episode readers
(reliability, history, depth; read-only, set at start-up).  rclpy applies them to the
QoSProfile object it is given, so each reader gets a profile of its own."""


def take_queued_message(sub: Subscription) -> tuple[Any, dict] | None:
    """The next message already queued in ``sub``'s reader, with its info; None if none is.

    Takes without waiting, as the executor does for a ready subscription.  rclpy has no
    public call for this: it is the subscription handle's ``take_message(msg_type, raw)``
    (rclpy's C extension; Jazzy), used under the handle's context manager, and it returns
    ``(message, info)`` with info's ``source_timestamp`` in ns, or None when the reader is
    empty.  A destroyed subscription has nothing queued.  This is the one place the node
    reaches into rclpy internals.
    """
    try:
        with sub.handle:
            return sub.handle.take_message(sub.msg_type, sub.raw)
    except Exception:  # noqa: BLE001 - a destroyed reader has nothing queued
        return None


def source_ns(info: dict) -> int:
    """DDS source timestamp (ns) of a message's info; 0 if absent."""
    return int(info.get("source_timestamp", 0))


def goal_point(goal: PoseStamped, frame_id: str) -> tuple[float, float]:
    """The map-frame (x, y) of a goal message in ``frame_id``; IRLDError naming what is wrong."""
    if goal.header.frame_id != frame_id:
        raise IRLDError(f"goal frame_id {short_repr(goal.header.frame_id)} differs from the map's {short_repr(frame_id)}")
    x, y = goal.pose.position.x, goal.pose.position.y
    if not (math.isfinite(x) and math.isfinite(y)):
        raise IRLDError(f"goal ({x:g}, {y:g}) is not a finite point on the map")
    return x, y


def map_from_file(spec: str, settings: NodeSettings, goal: PoseStamped | None = None) -> tuple[TileMap, GridGeometry]:
    """The map of the ``map_file`` parameter and its geometry (:func:`~irld_ros.core.geometry.map_geometry`:
    a building map's own cell edge and origin, else the settings' resolution and origin; the
    settings' frame); IRLDError if bad.

    ``goal``: for a map without a goal (a bare nav2 map), a message of the ``goal`` topic,
    placed with reward ``goal_reward`` (:func:`~irld_ros.core.gridworld.load_map`); without
    it such a map raises :class:`~irld_ros.core.errors.MissingGoalError`.
    """
    s = settings
    point = None if goal is None else (*goal_point(goal, s.frame_id), s.goal_reward)
    tile_map = resolve_map(spec, goal=point)
    return tile_map, map_geometry(tile_map, resolution=s.resolution, origin_x=s.origin_x, origin_y=s.origin_y, frame_id=s.frame_id)


def map_from_topics(
    grid: OccupancyGrid, goal: PoseStamped, settings: NodeSettings, regions: OccupancyGrid | None = None
) -> tuple[TileMap, GridGeometry]:
    """The map of an OccupancyGrid and a goal pose; IRLDError naming what is wrong.

    Without ``regions`` the grid's values are tile types (``occupancy_tiles``); with a
    ``regions`` OccupancyGrid the grid is nav2 occupancy and the map a person grid of
    ``cell_size`` (:func:`convert.grids_to_building_map`), placed on the grid."""
    geometry = convert.geometry_of_grid(grid)
    if regions is not None:
        s = settings
        tile_map = convert.grids_to_building_map(
            grid,
            regions,
            value_to_tile=parse_occupancy_tiles(s.region_tiles, what="region_tiles"),
            goal=goal_point(goal, geometry.frame_id),
            goal_reward=s.goal_reward,
            cell_size=s.cell_size,
        )
        return tile_map, map_geometry(tile_map, frame_id=geometry.frame_id)
    if goal.header.frame_id != geometry.frame_id:
        raise IRLDError(f"goal frame_id {short_repr(goal.header.frame_id)} differs from the map's {short_repr(geometry.frame_id)}")
    cell = convert.pose_to_cell(goal, geometry)
    if cell is None:
        raise IRLDError(f"goal ({goal.pose.position.x:g}, {goal.pose.position.y:g}) is not a finite point on the map")
    tile_map = convert.grid_to_tile_map(
        grid,
        value_to_tile=parse_occupancy_tiles(settings.occupancy_tiles),
        goal=cell,
        goal_reward=settings.goal_reward,
        wrap=settings.grid_wrap,
    )
    return tile_map, geometry


class InputReaders:
    """The node's input subscriptions, feeding ``ingest`` under ``lock``.

    Poses and actions are read as serialized bytes (``raw=True``) and their values taken
    by :mod:`irld_ros.ros.wire`.  The lock is taken per message, never for a whole burst,
    so a service or timer callback running in another thread waits for one message at most.

    Args:
        node: the rclpy node.
        ingest: where admitted values go.
        lock: the node's lock (guards the ingest).
        settings: a callable giving the current node settings (they change at run time).
        on_map: called with a map built from the map and goal topics (None: map_file is
            set and no map topics are read).
        callback_group: the group of every input subscription (None: the node's default).
        map_file: a ``map_file`` without a goal (a bare nav2 map): only the goal topic is
            read, and each goal message makes the map of that file with that goal
            (:func:`map_from_file`); empty: the map comes from the map topic.
    """

    def __init__(
        self,
        node: Node,
        ingest: Ingest,
        lock: threading.RLock,
        settings: Callable[[], NodeSettings],
        on_map: Callable[[TileMap, GridGeometry], None] | None,
        callback_group: CallbackGroup | None = None,
        *,
        map_file: str = "",
    ) -> None:
        self.node, self.ingest, self._lock, self._settings, self._on_new_map = node, ingest, lock, settings, on_map
        self.map_file = map_file
        self._grid_msg: OccupancyGrid | None = None
        self._goal_msg: PoseStamped | None = None
        self._regions_msg: OccupancyGrid | None = None
        self._regions_seen = False
        """A regions message came: the map topic is read as nav2 occupancy from then on."""
        self.map_rejection = ""
        """Why the last map or goal message did not make a map ('' once one did)."""
        self.loss = ReaderLoss()
        group = {"callback_group": callback_group}
        overrides = {"qos_overriding_options": READER_OVERRIDES, **group}  # qos_overrides.<topic>.subscription.<policy>
        reader, episode = convert.rclpy_qos(I.SAMPLE_READER), convert.rclpy_qos(I.EPISODE_QOS)
        self._covariance = settings().pose_with_covariance  # read-only: the pose topic's type for the node's life
        pose_type = PoseWithCovarianceStamped if self._covariance else PoseStamped
        self.pose = node.create_subscription(
            pose_type, I.POSE.name, self._on_pose, reader, raw=True, event_callbacks=self.loss.events("pose"), **overrides
        )
        self.action = node.create_subscription(
            TwistStamped,
            I.ACTION.name,
            self._on_action,
            convert.rclpy_qos(I.SAMPLE_READER),
            raw=True,
            event_callbacks=self.loss.events("action"),
            **overrides,
        )
        self.episode = node.create_subscription(String, I.EPISODE.name, self._on_episode, episode, **overrides)
        self._subs = [self.pose, self.action, self.episode]
        if on_map is not None:
            if not map_file:
                self._subs.append(node.create_subscription(OccupancyGrid, I.MAP.name, self._on_map, LATCHED, **group))
                self._subs.append(node.create_subscription(OccupancyGrid, I.REGIONS.name, self._on_regions, LATCHED, **group))
            self._subs.append(node.create_subscription(PoseStamped, I.GOAL.name, self._on_goal, LATCHED, **group))

    def close(self) -> None:
        """Destroy the subscriptions."""
        for sub in self._subs:
            self.node.destroy_subscription(sub)

    def _now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def queue_depths(self) -> dict[str, str]:
        """The pose and action readers' history after ``qos_overrides``: ``keep_all`` or ``keep_last <depth>``."""
        out = {}
        for name, sub in (("pose", self.pose), ("action", self.action)):
            qos = sub.qos_profile
            out[name] = "keep_all" if qos.history == HistoryPolicy.KEEP_ALL else f"keep_last {qos.depth}"
        return out

    # ------------------------------------------------------------ samples

    def _on_pose(self, data: bytes, info: dict) -> None:
        with self._lock:
            self._pose(data, info, self._now_ns())
        self._take_queued(1)

    def _on_action(self, data: bytes, info: dict) -> None:
        with self._lock:
            self._action(data, info, self._now_ns())
        self._take_queued(1)

    def _pose(self, data: bytes, info: dict, now_ns: int) -> None:
        """One serialized pose, the lock held."""
        self.loss.taken("pose", info)
        std = math.nan  # not known: the observation model's pose_noise_std
        if self._covariance:
            frame_id, stamp, values = wire.pose_covariance_values(data)
            (x, y, *rest), covariance = values[:7], values[7:]
            std = pose_std_of_covariance(covariance[0], covariance[7])
        else:
            frame_id, stamp, (x, y, *rest) = wire.pose_values(data)
        point = (x, y) if all(math.isfinite(v) for v in (x, y, *rest)) else None
        state = self.ingest.admit_pose(frame_id, stamp, point, now_ns=now_ns)
        if state is not None:
            pose = ObservedPose(x, y, std)
            self._on_paired(self.ingest.pair_pose(stamp, state, source_ns(info), pose=pose), now_ns)

    def _action(self, data: bytes, info: dict, now_ns: int) -> None:
        """One serialized action, the lock held."""
        self.loss.taken("action", info)
        frame_id, stamp, (vx, vy, vz, *_) = wire.twist_values(data)
        action = action_of_velocity(vx, vy, stay_speed=self._settings().stay_speed) if math.isfinite(vz) else None
        action = self.ingest.admit_action(frame_id, stamp, action, now_ns=now_ns)
        if action is not None:
            self._on_paired(self.ingest.pair_action(stamp, action, source_ns(info)), now_ns)

    def _on_episode(self, msg: String, info: dict) -> None:
        """An episode "start" / "end", applied in publication order (see :meth:`_take_queued`)."""
        with self._lock:
            held = self.ingest.hold_command(msg.data, source_ns(info))
        if held:
            self._take_queued(0)

    def _on_paired(self, sample: PairedSample | None, now_ns: int) -> None:
        if sample is None:
            return
        self._poll_commands()  # a command published before this sample may still be queued
        self.ingest.add_sample(sample, now_ns=now_ns)

    def _poll_commands(self) -> None:
        """Hold every episode command already queued in its reader (without applying it)."""
        while (taken := take_queued_message(self.episode)) is not None:
            self.ingest.hold_command(taken[0].data, source_ns(taken[1]))

    def _take_queued(self, taken: int) -> None:
        """Take and handle every pose and action already queued in the DDS readers, then any held command.

        "start"/"end" travel on their own topic, so the executor may take one while the
        last samples of its episode still wait in the pose/action readers, or take a
        sample before the command published just before it.  So before a command is
        applied the queued samples are handled, and before each sample the queued
        commands are taken; a command applies just before the first sample published
        after it (by DDS source timestamp).  ``taken``: messages the caller already handled.
        """
        for _ in range(10 * self._settings().max_pending + 1000):  # bounded: new messages keep coming
            pose, action = take_queued_message(self.pose), take_queued_message(self.action)  # alternate: pairs form as they come
            if pose is None and action is None:
                break
            with self._lock:
                now_ns = self._now_ns()
                if pose is not None:
                    self._pose(*pose, now_ns)
                if action is not None:
                    self._action(*action, now_ns)
            taken += (pose is not None) + (action is not None)
        self.loss.drained(taken)
        with self._lock:
            if self.ingest.has_held_commands:
                self.ingest.apply_held_commands()

    # ------------------------------------------------------------ map and goal

    def _on_map(self, msg: OccupancyGrid) -> None:
        self.ingest.received["map"] += 1
        self._grid_msg = msg
        self._map_from_topics("map")

    def _on_goal(self, msg: PoseStamped) -> None:
        self.ingest.received["goal"] += 1
        self._goal_msg = msg
        self._map_from_topics("goal")

    def _on_regions(self, msg: OccupancyGrid) -> None:
        self.ingest.received["regions"] += 1
        self._regions_msg, self._regions_seen = msg, True
        self._map_from_topics("regions")

    def _bad_alone(self) -> str:
        """The latched message that is bad on its own: "map", "regions", or "" for neither."""
        s = self._settings()
        try:
            convert.geometry_of_grid(self._grid_msg)
            if self._regions_seen:
                convert.nav2_map_of_grid(self._grid_msg)
            else:
                convert.grid_tiles(self._grid_msg, parse_occupancy_tiles(s.occupancy_tiles))
        except IRLDError:
            return "map"
        try:
            if self._regions_msg is not None:
                convert.region_labels_of_grid(self._regions_msg, parse_occupancy_tiles(s.region_tiles, what="region_tiles"))
        except IRLDError:
            return "regions"
        return ""

    def _map_from_goal(self) -> None:
        """The ``map_file`` with the goal that just came; a bad goal is forgotten, its reason kept."""
        assert self._goal_msg is not None and self._on_new_map is not None
        try:
            tile_map, geometry = map_from_file(self.map_file, self._settings(), self._goal_msg)
        except IRLDError as exc:
            self.ingest.rejected[I.INVALID_MAP] += 1
            self.map_rejection = f"rejected goal message: {shorten(str(exc), MAX_MESSAGE_CHARS)}"
            self.node.get_logger().warning(self.map_rejection)
            self._goal_msg = None
            return
        self.map_rejection = ""
        self._on_new_map(tile_map, geometry)

    def _map_from_topics(self, latest: str) -> None:
        """Build the map once both a grid and a goal came; a map equal to the current one is ignored.

        When the messages do not make a valid map, only one is forgotten, so a valid one that
        follows pairs with the other, latched ones: one bad on its own (:meth:`_bad_alone`),
        else the message that just came (``latest``: "map", "goal" or "regions").  The reason
        is kept for diagnostics (:attr:`map_rejection`).  Once a regions message came, a map
        needs one (a forgotten one is waited for).  With a goal-less ``map_file`` the goal
        alone makes the map (:meth:`_map_from_goal`).
        """
        if self.map_file and self._goal_msg is not None and self._on_new_map is not None:
            self._map_from_goal()
            return
        if self._grid_msg is None or self._goal_msg is None or self._on_new_map is None:
            return
        if self._regions_seen and self._regions_msg is None:
            return
        try:
            tile_map, geometry = map_from_topics(self._grid_msg, self._goal_msg, self._settings(), self._regions_msg)
        except IRLDError as exc:
            self.ingest.rejected[I.INVALID_MAP] += 1
            bad = self._bad_alone() or latest
            self.map_rejection = f"rejected {bad} message: {shorten(str(exc), MAX_MESSAGE_CHARS)}"
            self.node.get_logger().warning(self.map_rejection)
            setattr(self, {"map": "_grid_msg", "goal": "_goal_msg", "regions": "_regions_msg"}[bad], None)
            return
        self.map_rejection = ""
        self._on_new_map(tile_map, geometry)
