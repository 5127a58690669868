"""The ``goal_candidates`` input: the goal of the coming episodes hidden among known places.

A latched geometry_msgs/PoseArray in the map frame (the rooms, stations, the dock a robot
knows).  Each candidate makes the map its goal would make (:meth:`~irld_ros.ros.map_inputs.MapReaders.map_with_goal`,
the same rule as a ``goal`` message), and the episodes that begin after it carry the
candidate set's task code (:mod:`irld_ros.node.tasks`): their goal is marginalised over the
set and its posterior published on ``~/goal_posterior``.  A later ``goal`` message makes the
goal known again, a later candidates message replaces the set.  Candidates that come before
any map wait for it; with no ``goal`` at all the first candidate makes the map.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

from geometry_msgs.msg import PoseArray, PoseStamped

from .. import interfaces as I
from ..core.bounds import MAX_MESSAGE_CHARS, shorten
from ..core.errors import IRLDError

if TYPE_CHECKING:
    import threading
    from collections.abc import Callable

    from rclpy.callback_groups import CallbackGroup
    from rclpy.node import Node

    from ..core.geometry import GridGeometry
    from ..core.gridworld import TileMap
    from ..node.ingest import Ingest


class MapInputs(Protocol):
    """What a :class:`CandidateReader` uses of its owner, :class:`~irld_ros.ros.map_inputs.MapReaders`
    (which imports this module)."""

    node: Node
    ingest: Ingest
    _lock: threading.RLock
    _on_new_map: Callable[..., None] | None

    def map_with_goal(self, goal: PoseStamped) -> tuple[TileMap, GridGeometry]: ...

    def waiting_for_map_messages(self) -> bool: ...

    def reject(self, what: str, reason: str) -> None: ...


class CandidateReader:
    """The ``goal_candidates`` subscription of :class:`~irld_ros.ros.map_inputs.MapReaders`."""

    def __init__(self, inputs: MapInputs, qos: Any, group: CallbackGroup | None) -> None:
        self.inputs = inputs
        self.pending: PoseArray | None = None
        """Candidates that came before a map could be made, and no goal after them."""
        self.sub = inputs.node.create_subscription(PoseArray, I.GOAL_CANDIDATES.name, self._on_candidates, qos, callback_group=group)

    def goal_came(self) -> None:
        """A ``goal`` message came: candidates still waiting are superseded by it."""
        self.pending = None

    def retry(self) -> None:
        """The map messages came (a map was made, or can be): candidates that waited for them apply now."""
        if self.pending is not None:
            self.apply(self.pending)

    def _on_candidates(self, msg: PoseArray) -> None:
        self.inputs.ingest.received["goal_candidates"] += 1
        self.apply(msg)

    def apply(self, msg: PoseArray) -> None:
        """The goal of the episodes that begin from now on is one of ``msg``'s poses; an empty or
        bad message is refused in one sentence (diagnostics ``last_map_rejection``)."""
        inputs = self.inputs
        self.pending = None
        if not msg.poses:
            inputs.reject("goal_candidates", "an empty PoseArray names no candidate")
            return
        try:
            maps = [inputs.map_with_goal(PoseStamped(header=msg.header, pose=pose)) for pose in msg.poses]
        except IRLDError as exc:
            if inputs.ingest.tile_map is None and inputs.waiting_for_map_messages():
                self.pending = msg  # no map message yet: wait for one
                return
            inputs.reject("goal_candidates", shorten(str(exc), MAX_MESSAGE_CHARS))
            return
        on_new_map = inputs._on_new_map
        assert on_new_map is not None
        with inputs._lock:
            if inputs.ingest.tile_map is None:
                on_new_map(*maps[0])  # no map yet (no goal came): the first candidate makes it
            on_new_map(*maps[0], candidates=[tile_map for tile_map, _ in maps])
