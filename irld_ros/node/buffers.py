"""The node's bounded transition buffer and the record of one accepted transition.

Pairing and episodes are the one rule of :mod:`irld_ros.core.pairing` (the bag reader
uses it too); what comes out of it is buffered here.  Plain Python and NumPy (no rclpy).
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from ..core.demos import Transitions
from ..core.pairing import NO_POSE, ObservedPose
from ..interfaces import BUFFER_OVERFLOW


@dataclass(frozen=True)
class TransitionRecord:
    """One accepted transition (s, a, s'), as buffered and logged.

    Attributes:
        seq: index of the transition among all accepted since the last reset.
        s, a, s_next: state, action, next state.
        episode: episode id.
        stamp_ns: header stamp of the sample that gave s' (the newest data it holds).
        pose, pose_next: the observed poses of s and s' (:data:`~irld_ros.core.pairing.NO_POSE` if not kept).
        task: the task of its episode (an index into the node's :class:`~irld_ros.node.tasks.TaskTable`).
    """

    seq: int
    s: int
    a: int
    s_next: int
    episode: int
    stamp_ns: int
    pose: ObservedPose = NO_POSE
    pose_next: ObservedPose = NO_POSE
    task: int = 0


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
        arr = np.array([(r.s, r.a, r.s_next, r.episode, r.task) for r in rec], dtype=np.int64)
        weight = np.ones(n) if forgetting_factor == 1.0 else forgetting_factor ** np.arange(n - 1, -1, -1, dtype=np.float64)
        return Transitions(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], weight, arr[:, 4])
