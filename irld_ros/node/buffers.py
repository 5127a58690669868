"""Pairing of poses with actions, episodes, and the bounded transition buffer.

The pairing contract (``docs/interfaces.md``): pose i (cell s) is paired with action i
(a) by header stamp within a tolerance, not by arrival order; two consecutive paired
samples of one episode form a transition (s, a, s').  Each topic is expected in stamp
order (one reliable publisher per topic keeps it); a message older than the last one on
its topic is rejected as out of order, one with the same stamp as a duplicate.

Everything here is plain Python and NumPy (no rclpy), so it is tested without ROS.
Stamps are integer nanoseconds.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from ..core.demos import Transitions
from ..interfaces import (
    ACTION_WITHOUT_POSE,
    BUFFER_OVERFLOW,
    DUPLICATE,
    IMPOSSIBLE_MOVE,
    OUT_OF_ORDER,
    PENDING_OVERFLOW,
    POSE_WITHOUT_ACTION,
)


@dataclass(frozen=True)
class PairedSample:
    """A pose and the action paired with it: the person in ``state`` intends ``action``."""

    stamp_ns: int
    state: int
    action: int
    source_ns: int = 0
    """When the pose was published (DDS source timestamp), to order it against episode commands."""


@dataclass(frozen=True)
class TransitionRecord:
    """One accepted transition (s, a, s'), as buffered and logged.

    Attributes:
        seq: index of the transition among all accepted since the last reset.
        s, a, s_next: state, action, next state.
        episode: episode id.
        stamp_ns: header stamp of the sample that gave s' (the newest data it holds).
    """

    seq: int
    s: int
    a: int
    s_next: int
    episode: int
    stamp_ns: int


class SamplePairer:
    """Pairs poses and actions whose header stamps differ by at most a tolerance.

    Samples come out in stamp order.  A pose (action) that can no longer be paired,
    because a partner with a later stamp has already been paired, is dropped and counted.
    """

    def __init__(self, *, tolerance_ns: int, max_pending: int, rejected: Counter[str]) -> None:
        self.tolerance_ns = int(tolerance_ns)
        self.rejected = rejected
        self._poses: deque[tuple[int, int, int]] = deque()
        self._actions: deque[tuple[int, int, int]] = deque()
        self._max_pending = int(max_pending)
        self._last_pose_ns: int | None = None
        self._last_action_ns: int | None = None

    @property
    def pending(self) -> tuple[int, int]:
        """(poses, actions) waiting for their partner."""
        return len(self._poses), len(self._actions)

    def configure(self, *, tolerance_ns: int, max_pending: int) -> None:
        """Apply new settings (effective for the next message)."""
        self.tolerance_ns = int(tolerance_ns)
        self._max_pending = int(max_pending)

    def clear(self) -> None:
        """Forget everything pending and the stamp history (after a reset)."""
        self._poses.clear()
        self._actions.clear()
        self._last_pose_ns = self._last_action_ns = None

    def add_pose(self, stamp_ns: int, state: int, source_ns: int = 0) -> PairedSample | None:
        """A pose in ``state``; the paired sample if its action is already here."""
        if not self._in_order(stamp_ns, self._last_pose_ns):
            return None
        self._last_pose_ns = stamp_ns
        match = self._take_partner(stamp_ns, self._actions, ACTION_WITHOUT_POSE)
        if match is None:
            self._push(self._poses, (stamp_ns, state, source_ns))
            return None
        self._expire(self._poses, stamp_ns, POSE_WITHOUT_ACTION)
        return PairedSample(stamp_ns, state, match[1], source_ns)

    def add_action(self, stamp_ns: int, action: int, source_ns: int = 0) -> PairedSample | None:
        """An intended action; the paired sample if its pose is already here."""
        if not self._in_order(stamp_ns, self._last_action_ns):
            return None
        self._last_action_ns = stamp_ns
        match = self._take_partner(stamp_ns, self._poses, POSE_WITHOUT_ACTION)
        if match is None:
            self._push(self._actions, (stamp_ns, action, source_ns))
            return None
        self._expire(self._actions, stamp_ns, ACTION_WITHOUT_POSE)
        return PairedSample(match[0], match[1], action, match[2])

    # -- helpers

    def _in_order(self, stamp_ns: int, last_ns: int | None) -> bool:
        if last_ns is None or stamp_ns > last_ns:
            return True
        self.rejected[DUPLICATE if stamp_ns == last_ns else OUT_OF_ORDER] += 1
        return False

    def _drop_stale(self, stamp_ns: int, queue: deque[tuple[int, int, int]], reason: str) -> None:
        # Partners older than stamp - tolerance can pair with neither this message nor
        # any later one on this (stamp-ordered) topic.
        while queue and queue[0][0] < stamp_ns - self.tolerance_ns:
            queue.popleft()
            self.rejected[reason] += 1

    def _take_partner(self, stamp_ns: int, queue: deque[tuple[int, int, int]], reason: str) -> tuple[int, int, int] | None:
        self._drop_stale(stamp_ns, queue, reason)
        if queue and abs(queue[0][0] - stamp_ns) <= self.tolerance_ns:
            return queue.popleft()
        return None

    def _expire(self, queue: deque[tuple[int, int, int]], stamp_ns: int, reason: str) -> None:
        # Waiting messages older than a pair just formed would come out of stamp order.
        while queue and queue[0][0] < stamp_ns:
            queue.popleft()
            self.rejected[reason] += 1

    def _push(self, queue: deque[tuple[int, int, int]], item: tuple[int, int, int]) -> None:
        queue.append(item)
        while len(queue) > self._max_pending:
            queue.popleft()
            self.rejected[PENDING_OVERFLOW] += 1


class EpisodeAssembler:
    """Turns consecutive paired samples of one episode into transitions (s, a, s')."""

    def __init__(self, succ: np.ndarray, *, gap_ns: int, rejected: Counter[str], next_episode: int = 0) -> None:
        self.succ = succ
        self.gap_ns = int(gap_ns)
        self.rejected = rejected
        self.episode = int(next_episode) - 1
        self.episodes_seen = 0
        self._last: PairedSample | None = None
        self._transitions_in_episode = 0

    @property
    def in_episode(self) -> bool:
        """Whether a sample of an open episode is held."""
        return self._last is not None

    def start(self) -> None:
        """An explicit episode start: the next sample opens a new episode."""
        self._last = None

    def end(self) -> bool:
        """An explicit episode end; True if an episode was open."""
        was_open = self._last is not None
        self._last = None
        return was_open

    def check_gap(self, now_ns: int) -> bool:
        """End the open episode if no sample came for longer than the gap; True if it ended."""
        if self._last is not None and now_ns - self._last.stamp_ns > self.gap_ns:
            self._last = None
            return True
        return False

    def add(self, sample: PairedSample) -> tuple[tuple[int, int, int, int, int] | None, bool]:
        """Add a sample; returns ``((s, a, s_next, episode, stamp_ns) or None, episode_ended)``."""
        ended = False
        last = self._last
        if last is not None and sample.stamp_ns - last.stamp_ns > self.gap_ns:
            ended, last = True, None
        self._last = sample
        if last is None:
            self._open()
            return None, ended
        if sample.state not in self.succ[last.state]:
            self.rejected[IMPOSSIBLE_MOVE] += 1
            self._open()
            return None, True
        self._transitions_in_episode += 1
        return (last.state, last.action, sample.state, self.episode, sample.stamp_ns), False

    def _open(self) -> None:
        self.episode += 1
        self.episodes_seen += 1
        self._transitions_in_episode = 0


class TransitionBuffer:
    """The newest ``bound`` accepted transitions."""

    def __init__(self, bound: int, rejected: Counter[str]) -> None:
        self._records: deque[TransitionRecord] = deque()
        self.bound = int(bound)
        self.rejected = rejected

    def __len__(self) -> int:
        return len(self._records)

    @property
    def last_seq(self) -> int:
        """Sequence number of the newest transition; -1 if empty."""
        return self._records[-1].seq if self._records else -1

    @property
    def newest_stamp_ns(self) -> int:
        """Stamp of the newest transition; 0 if empty."""
        return self._records[-1].stamp_ns if self._records else 0

    def records(self) -> list[TransitionRecord]:
        """The buffered records, oldest first."""
        return list(self._records)

    def clear(self) -> None:
        """Drop every transition."""
        self._records.clear()

    def set_bound(self, bound: int) -> None:
        """Change the bound; drops the oldest beyond it."""
        self.bound = int(bound)
        self._trim()

    def append(self, record: TransitionRecord) -> None:
        """Add one accepted transition, dropping (and counting) the oldest beyond the bound."""
        self._records.append(record)
        self._trim()

    def _trim(self) -> None:
        while len(self._records) > self.bound:
            self._records.popleft()
            self.rejected[BUFFER_OVERFLOW] += 1

    def transitions(self, *, forgetting_factor: float) -> Transitions:
        """The buffer as core :class:`Transitions`, weighted ``lambda ** (newer ones)``."""
        rec = self._records
        n = len(rec)
        if n == 0:
            z = np.zeros(0, dtype=np.int64)
            return Transitions(z, z, z, z, np.zeros(0))
        arr = np.array([(r.s, r.a, r.s_next, r.episode) for r in rec], dtype=np.int64)
        weight = np.ones(n) if forgetting_factor == 1.0 else forgetting_factor ** np.arange(n - 1, -1, -1, dtype=np.float64)
        return Transitions(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], weight)
