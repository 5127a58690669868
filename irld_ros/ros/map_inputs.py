"""The estimator node's map inputs: the ``map``, ``goal``, ``regions`` and ``goal_candidates`` topics.

Read when no ``map_file`` is set (only ``goal`` and ``goal_candidates`` when the ``map_file``
is a map without a goal, a bare nav2 map), latched as nav2's map_server publishes them.
:class:`MapReaders` builds the map once a grid and a goal came (:func:`map_from_topics`, or
:func:`map_from_file` with the goal) and hands it to the node; a message that makes no map
is refused in one sentence kept for diagnostics.  The goal candidates are
:mod:`irld_ros.ros.candidates`'.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node

from .. import interfaces as I
from ..core.bounds import MAX_MESSAGE_CHARS, short_repr, shorten
from ..core.errors import IRLDError, MissingGoalError
from ..core.geometry import GridGeometry, map_geometry
from ..core.gridworld import TileMap
from ..core.scenarios import resolve_map
from ..node.ingest import Ingest
from ..node.settings import NodeSettings, parse_occupancy_tiles
from . import convert
from .candidates import CandidateReader

LATCHED = convert.rclpy_qos(I.LATCHED)
"""Latched: reliable, transient_local, depth 1 (like nav2's map_server)."""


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
    placed with reward ``goal_reward`` (:func:`~irld_ros.core.maps.load.load_map`); without
    it such a map raises :class:`~irld_ros.core.errors.MissingGoalError`.
    """
    s = settings
    point = None if goal is None else (*goal_point(goal, s.frame_id), s.goal_reward)
    tile_map = resolve_map(spec, goal=point)
    return tile_map, map_geometry(tile_map, resolution=s.resolution, origin_x=s.origin_x, origin_y=s.origin_y, frame_id=s.frame_id)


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
    cell = geometry.cell_of(*goal_point(goal, geometry.frame_id))
    if cell is None:
        raise IRLDError(f"goal ({goal.pose.position.x:g}, {goal.pose.position.y:g}) lies off the map")
    tile_map = convert.grid_to_tile_map(
        grid,
        value_to_tile=parse_occupancy_tiles(settings.occupancy_tiles),
        goal=cell,
        goal_reward=settings.goal_reward,
        wrap=settings.grid_wrap,
    )
    return tile_map, geometry


class MapReaders:
    """The map, goal, regions and goal candidates subscriptions of the node (module docstring).

    Args:
        node, ingest, lock, settings: as :class:`~irld_ros.ros.inputs.InputReaders`'.
        on_map: called with each map made (and ``candidates=`` maps of the candidate goals);
            None: ``map_file`` is set and has its goal, no map topic is read.
        callback_group: the group of the subscriptions.
        map_file: a ``map_file`` without a goal (a bare nav2 map): only the goal (and
            candidates) topics are read, and each goal makes the map of that file with it
            (:func:`map_from_file`); empty: the map comes from the map topic.
    """

    def __init__(
        self,
        node: Node,
        ingest: Ingest,
        lock: threading.RLock,
        settings: Callable[[], NodeSettings],
        on_map: Callable[..., None] | None,
        callback_group: CallbackGroup | None,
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
        self.held = ""
        """What is held while no goal came ('' when nothing is)."""
        self.subs = []
        if on_map is None:
            return
        group = {"callback_group": callback_group}
        if not map_file:
            self.subs.append(node.create_subscription(OccupancyGrid, I.MAP.name, self._on_map, LATCHED, **group))
            self.subs.append(node.create_subscription(OccupancyGrid, I.REGIONS.name, self._on_regions, LATCHED, **group))
        self.subs.append(node.create_subscription(PoseStamped, I.GOAL.name, self._on_goal, LATCHED, **group))
        self.candidates = CandidateReader(self, LATCHED, callback_group)
        self.subs.append(self.candidates.sub)
        topics = ", ".join(sub.topic_name for sub in self.subs)
        node.get_logger().info(f"no map yet: waiting for {self.waiting_for()} (subscribed to {topics})")

    def _on_map(self, msg: OccupancyGrid) -> None:
        self.ingest.received["map"] += 1
        self._grid_msg = msg
        self._map_from_topics("map")

    def _on_goal(self, msg: PoseStamped) -> None:
        self.ingest.received["goal"] += 1
        self._goal_msg = msg
        self.candidates.goal_came()
        self._map_from_topics("goal")

    def _on_regions(self, msg: OccupancyGrid) -> None:
        self.ingest.received["regions"] += 1
        self._regions_msg, self._regions_seen = msg, True
        self._map_from_topics("regions")

    def _bad_alone(self) -> tuple[str, str]:
        """The latched message that is bad on its own ("map", "regions", or "" for neither) and why."""
        s = self._settings()
        try:
            if self._grid_msg is not None:
                convert.geometry_of_grid(self._grid_msg)  # the cell bound first: a bound on the grid's memory
                if self._regions_seen:
                    convert.nav2_map_of_grid(self._grid_msg)
                else:
                    convert.grid_tiles(self._grid_msg, parse_occupancy_tiles(s.occupancy_tiles))
        except IRLDError as exc:
            return "map", str(exc)
        try:
            if self._regions_msg is not None:
                convert.region_labels_of_grid(self._regions_msg, parse_occupancy_tiles(s.region_tiles, what="region_tiles"))
        except IRLDError as exc:
            return "regions", str(exc)
        return "", ""

    def _hold_without_goal(self) -> None:
        """Map messages with no goal yet: one bad on its own is refused now (counted, its reason
        kept), not held until a goal comes; a good grid is held, and said so (:attr:`held`)."""
        bad, reason = self._bad_alone()
        if bad:
            self.reject(bad, shorten(reason, MAX_MESSAGE_CHARS))
            setattr(self, {"map": "_grid_msg", "regions": "_regions_msg"}[bad], None)
        grid = self._grid_msg
        held = "" if grid is None else f"the map message ({grid.info.height} x {grid.info.width} cells) is held until a goal comes"
        if held and not bad:
            self.map_rejection = ""  # the newest map message is good: an older one's refusal no longer applies
        if held and held != self.held:
            self.node.get_logger().info(held)
        self.held = held

    def waiting_for(self) -> str:
        """What the node needs while it has no map (its diagnostics)."""
        if self.map_file:
            return f"a goal on the 'goal' topic (or goal_candidates) for map_file {self.map_file!r}"
        if self.held:
            return f"a goal on the 'goal' topic (or goal_candidates): {self.held}"
        return "a map (map_file parameter, or the map and goal topics)"

    def map_with_goal(self, goal: PoseStamped) -> tuple[TileMap, GridGeometry]:
        """The map the latched map messages (or the goal-less ``map_file``) make with ``goal``; IRLDError if they cannot."""
        if self.map_file:
            return map_from_file(self.map_file, self._settings(), goal)
        if self.waiting_for_map_messages():
            raise IRLDError("no map message yet")
        return map_from_topics(self._grid_msg, goal, self._settings(), self._regions_msg)

    def waiting_for_map_messages(self) -> bool:
        """The map topics have not yet given a grid (and regions, once they were announced)."""
        return not self.map_file and (self._grid_msg is None or (self._regions_seen and self._regions_msg is None))

    def reject(self, what: str, reason: str) -> None:
        """A ``what`` message that makes no map: counted, logged and kept in :attr:`map_rejection`."""
        self.ingest.rejected[I.INVALID_MAP] += 1
        self.map_rejection = f"rejected {what} message: {reason}"
        self.node.get_logger().warning(self.map_rejection)

    def _made(self, tile_map: TileMap, geometry: GridGeometry) -> None:
        assert self._on_new_map is not None
        self.map_rejection = self.held = ""
        self._on_new_map(tile_map, geometry)
        self.candidates.retry()

    def _map_from_goal(self) -> None:
        """The ``map_file`` with the goal that just came; a bad goal is forgotten, its reason kept."""
        assert self._goal_msg is not None
        try:
            made = self.map_with_goal(self._goal_msg)
        except IRLDError as exc:
            self.reject("goal", shorten(str(exc), MAX_MESSAGE_CHARS))
            self._goal_msg = None
            return
        self._made(*made)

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
        if self._on_new_map is None or self.waiting_for_map_messages():
            return
        if self._goal_msg is None:
            self._hold_without_goal()
            self.candidates.retry()  # no goal: candidates that waited make the map
            return
        try:
            made = self.map_with_goal(self._goal_msg)
        except IRLDError as exc:
            bad = self._bad_alone()[0] or latest
            self.reject(bad, shorten(str(exc), MAX_MESSAGE_CHARS))
            setattr(self, {"map": "_grid_msg", "goal": "_goal_msg", "regions": "_regions_msg"}[bad], None)
            return
        self._made(*made)
