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

import threading
from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSPolicyKind, QoSProfile
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.subscription import Subscription
from std_msgs.msg import String

from .. import interfaces as I
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..node.ingest import Ingest
from ..node.settings import NodeSettings
from . import convert, wire
from .loss import ReaderLoss
from .map_inputs import LATCHED, MapReaders
from .sim_clock import clock_now_ns

__all__ = ["LATCHED", "InputReaders"]


MAX_READER_DEPTH = 1_000_000
"""Largest keep_last depth of an input reader (samples held by DDS, a memory bound)."""


def check_reader_qos(qos: QoSProfile) -> SetParametersResult:
    """Accept an input reader's QoS after its overrides: a keep_last depth of 1 to :data:`MAX_READER_DEPTH`."""
    if qos.history == HistoryPolicy.KEEP_LAST and not 1 <= qos.depth <= MAX_READER_DEPTH:
        return SetParametersResult(successful=False, reason=f"depth must be an integer from 1 to {MAX_READER_DEPTH}, got {qos.depth}")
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
        self.node, self.ingest, self._lock, self._settings = node, ingest, lock, settings
        self.loss = ReaderLoss()
        group = {"callback_group": callback_group}
        overrides = {"qos_overriding_options": READER_OVERRIDES, **group}  # qos_overrides.<topic>.subscription.<policy>
        reader, episode = convert.rclpy_qos(I.SAMPLE_READER), convert.rclpy_qos(I.EPISODE_READER)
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
        self.episode = node.create_subscription(String, I.EPISODE.name, self._on_episode, episode, raw=True, **overrides)
        self._subs = [self.pose, self.action, self.episode]
        self.maps = MapReaders(node, ingest, lock, settings, on_map, callback_group, map_file=map_file)
        """The map, goal, regions and goal candidates readers (:mod:`irld_ros.ros.map_inputs`)."""

    def close(self) -> None:
        """Destroy the subscriptions."""
        for sub in self._subs + self.maps.subs:
            self.node.destroy_subscription(sub)

    def _now_ns(self) -> int:
        return clock_now_ns(self.node, take_queued_message)  # with use_sim_time: the newest /clock received, applied first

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
        """One serialized pose, the lock held; one that follows a lost pose opens a new episode."""
        lost = self.loss.taken("pose", info)
        self._poll_commands()  # a command published before this sample may still be queued
        taken = wire.pose_covariance_values(data) if self._covariance else wire.pose_values(data)
        if taken is None:
            self.ingest.reject_malformed("pose")
            return
        frame_id, stamp, values = taken
        self.ingest.take_pose(frame_id, stamp, values, source_ns(info), now_ns=now_ns, after_loss=lost > 0)

    def _action(self, data: bytes, info: dict, now_ns: int) -> None:
        """One serialized action, the lock held."""
        self.loss.taken("action", info)
        self._poll_commands()
        taken = wire.twist_values(data)
        if taken is None:
            self.ingest.reject_malformed("action")
            return
        frame_id, stamp, values = taken
        self.ingest.take_action(frame_id, stamp, values, source_ns(info), now_ns=now_ns)

    def _on_episode(self, data: bytes, info: dict) -> None:
        """An episode "start" / "end", applied in publication order (see :meth:`_take_queued`)."""
        with self._lock:
            held = self._command(data, info)
        if held:
            self._take_queued(0)

    def _poll_commands(self) -> None:
        """Hold every episode command already queued in its reader (without applying it)."""
        while (taken := take_queued_message(self.episode)) is not None:
            self._command(*taken)

    def _command(self, data: bytes, info: dict) -> bool:
        """One serialized episode command, the lock held; True if held."""
        text = wire.string_value(data)
        if text is None:
            self.ingest.reject_malformed("episode")
            return False
        return self.ingest.hold_command(text, source_ns(info))

    def _take_queued(self, taken: int) -> None:
        """Take and handle every pose and action already queued in the DDS readers, then any held command.

        "start"/"end" travel on their own topic, so the executor may take one while the
        last samples of its episode still wait in the pose/action readers, or take a
        sample before the command published just before it.  So before each sample the
        queued commands are taken, and every sample and command waits ``reorder_window``
        after it was taken before it is applied (:meth:`Ingest.release_due`, also on the
        node's steady-clock timer): a command applies just before the first sample published after
        it (by DDS source timestamp).  ``taken``: messages the caller already handled.
        """
        for _ in range(100_000):  # bounded: new messages keep coming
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
            self.ingest.release_due()
