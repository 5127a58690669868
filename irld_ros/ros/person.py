"""Publish a (simulated) person's demonstrations over DDS per the pairing contract.

For each episode of L transitions this publishes, for t = 0..L, ``human/pose`` (the
centre of cell s_t) and ``human/action`` (the intended move a_t as a velocity) with the
same header stamp, bracketed by ``human/episode`` "start" / "end"; a_L, the person's
next intended action, is drawn from the policy if one is given (never executed).
Consecutive samples are ``dt`` apart and episodes ``episode_gap`` apart in stamp time,
so the node also splits them by its time-gap rule.  Used by ``irld-ros demo``, the tests
and the benchmark.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from std_msgs.msg import String

from .. import interfaces as I
from ..core.demos import Transitions
from ..core.geometry import GridGeometry, velocity_of_action
from ..core.gridworld import STAY, TileMap
from .convert import ns_to_stamp, rclpy_qos


@dataclass(frozen=True)
class Episode:
    """Cells s_0..s_L and intended actions a_0..a_L of one episode."""

    states: np.ndarray
    actions: np.ndarray


def episodes_of(data: Transitions, *, pi: np.ndarray | None = None, rng: np.random.Generator | None = None) -> Iterator[Episode]:
    """Split transitions into episodes (contiguous rows of one id) of L + 1 samples."""
    rng = rng or np.random.default_rng(0)
    bounds = np.flatnonzero(np.diff(data.episode) != 0) + 1
    for rows in np.split(np.arange(len(data)), bounds):
        if rows.size == 0:
            continue
        states = np.append(data.s[rows], data.s_next[rows[-1]])
        last = int(rng.choice(5, p=pi[states[-1]])) if pi is not None else STAY
        yield Episode(states, np.append(data.a[rows], last))


class PersonPublisher:
    """Publishers of human/pose, human/action, human/episode on a node."""

    def __init__(self, node: Node, tile_map: TileMap, geometry: GridGeometry, *, speed: float = 1.0) -> None:
        self.node, self.tile_map, self.geometry, self.speed = node, tile_map, geometry, speed
        self.pose = node.create_publisher(PoseStamped, I.POSE.name, rclpy_qos(I.POSE.qos))
        self.action = node.create_publisher(TwistStamped, I.ACTION.name, rclpy_qos(I.ACTION.qos))
        self.episode = node.create_publisher(String, I.EPISODE.name, rclpy_qos(I.EPISODE.qos))

    def wait_for_subscribers(self, timeout: float = 10.0) -> bool:
        """Wait until every publisher is matched (discovery); False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if min(p.get_subscription_count() for p in (self.pose, self.action, self.episode)) > 0:
                return True
            time.sleep(0.02)
        return False

    def handshake(self, heard: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Publish "start" every 0.1 s until ``heard()`` (e.g. the node counts it); False on timeout.

        Matching is not symmetric: our writer may see the node's reader before the reader
        accepts our samples, and volatile samples sent in between are lost.  A harmless
        "start" (no episode is open) the node has provably received closes that window.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.episode.publish(String(data="start"))
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                if heard():
                    return True
                time.sleep(0.01)
        return False

    def messages(self, state: int, action: int, stamp_ns: int) -> tuple[PoseStamped, TwistStamped]:
        """The pose and action messages of one sample."""
        stamp = ns_to_stamp(stamp_ns)
        pose = PoseStamped()
        pose.header.frame_id, pose.header.stamp = self.geometry.frame_id, stamp
        pose.pose.position.x, pose.pose.position.y = self.geometry.cell_center(*self.tile_map.cell_of(state))
        pose.pose.orientation.w = 1.0
        twist = TwistStamped()
        twist.header.frame_id, twist.header.stamp = self.geometry.frame_id, stamp
        twist.twist.linear.x, twist.twist.linear.y = velocity_of_action(int(action), speed=self.speed)
        return pose, twist

    def publish_episode(self, episode: Episode, *, t0_ns: int, dt_ns: int, settle_s: float = 0.02, mark: bool = True) -> int:
        """Publish one episode; returns the stamp after its last sample."""
        if mark:
            self.episode.publish(String(data="start"))
        t = t0_ns
        for s, a in zip(episode.states, episode.actions):
            pose, twist = self.messages(int(s), int(a), t)
            self.pose.publish(pose)
            self.action.publish(twist)
            t += dt_ns
        if mark:
            # "end" travels on its own topic: give the last sample a head start.
            time.sleep(settle_s)
            self.episode.publish(String(data="end"))
        return t

    def publish_all(
        self,
        data: Transitions,
        *,
        pi: np.ndarray | None = None,
        dt_s: float = 0.01,
        episode_gap_s: float = 5.0,
        start_ns: int | None = None,
        pause_s: float = 0.0,
    ) -> int:
        """Publish every episode of ``data``; returns the stamp after the last sample."""
        episodes = list(episodes_of(data, pi=pi))
        span_ns = sum(int(dt_s * 1e9) * len(ep.states) + int(episode_gap_s * 1e9) for ep in episodes)
        # Stamps end in the (recent) past: the node refuses samples from the future.
        t = self.node.get_clock().now().nanoseconds - span_ns - int(1e9) if start_ns is None else start_ns
        for ep in episodes:
            t = self.publish_episode(ep, t0_ns=t, dt_ns=int(dt_s * 1e9)) + int(episode_gap_s * 1e9)
            if pause_s:
                time.sleep(pause_s)
        return t
