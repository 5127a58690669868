"""Pairing observed poses and intended actions into transitions (docs/interfaces.md).

The rule: within one episode, pose i (cell s) is paired by header stamp with action i
(a); a transition (s, a, s') joins two *consecutive* paired samples, s' being the next
paired sample's cell.  An episode of L transitions therefore has L + 1 paired samples.
Episodes are bracketed by ``"start"`` / ``"end"`` markers and are also split where two
consecutive paired samples are more than ``max_gap_ns`` apart (a dropped message or a
pause must never join two cells that are not one step apart in time).

Everything here is plain Python / NumPy on ``(stamp_ns, cell)`` and ``(stamp_ns,
action)`` records, so the ROS node and the bag reader can share one implementation:
:func:`pair_episode` for a batch, :class:`GapPairer` for a live or recorded stream
(episodes delimited by time gaps: markers on their own topic cannot be placed reliably
among the samples by a subscriber that falls behind), :class:`MarkerPairer` for a
stream in true order (a bag written by ``irld-ros simulate``).  Stamps are integers in nanoseconds; cells are
TileMap ``(row, col)`` pairs, ``None`` for a pose off the grid; actions are indices
0..4 (up, right, down, left, stay), ``None`` for an unusable velocity.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .demos import Transitions, empty_transitions

Cell = tuple[int, int]


@dataclass(frozen=True)
class PairedSample:
    """A pose and an action with the same header stamp (ns)."""

    stamp_ns: int
    cell: Cell
    action: int


@dataclass
class PairingStats:
    """Counts of what the pairing kept and dropped (for reports and errors)."""

    poses: int = 0
    actions: int = 0
    off_grid_poses: int = 0
    invalid_actions: int = 0
    paired: int = 0
    unpaired_poses: int = 0
    unpaired_actions: int = 0
    gap_splits: int = 0
    episodes: int = 0
    transitions: int = 0
    impossible: int = 0

    def merge(self, other: PairingStats) -> None:
        """Add another stats object's counts to this one."""
        for name in self.__dataclass_fields__:
            setattr(self, name, getattr(self, name) + getattr(other, name))

    def summary(self) -> str:
        """One line for progress output and error messages."""
        return (
            f"{self.poses} poses ({self.off_grid_poses} off the grid), {self.actions} actions ({self.invalid_actions} unusable), "
            f"{self.paired} paired samples, {self.unpaired_poses} poses and {self.unpaired_actions} actions without a partner, "
            f"{self.episodes} episodes, {self.transitions} transitions ({self.impossible} impossible dropped)"
        )


def pair_by_stamp(
    poses: Sequence[tuple[int, Cell | None]],
    actions: Sequence[tuple[int, int | None]],
    *,
    tolerance_ns: int = 0,
    stats: PairingStats | None = None,
) -> list[PairedSample]:
    """Pair poses with actions whose stamps differ by at most ``tolerance_ns``.

    Each pose pairs with at most one action (the nearest in time, earliest on ties)
    and vice versa.  Poses off the grid (cell None) and unusable actions (None) are
    dropped before pairing.

    Returns:
        The paired samples sorted by the pose stamp.
    """
    st = stats if stats is not None else PairingStats()
    st.poses += len(poses)
    st.actions += len(actions)
    good_poses = sorted((int(t), c) for t, c in poses if c is not None)
    good_actions = sorted((int(t), int(a)) for t, a in actions if a is not None)
    st.off_grid_poses += len(poses) - len(good_poses)
    st.invalid_actions += len(actions) - len(good_actions)
    out: list[PairedSample] = []
    j = 0
    n_actions = len(good_actions)
    for t, cell in good_poses:
        while j < n_actions and good_actions[j][0] < t - tolerance_ns:
            j += 1
        if j < n_actions and abs(good_actions[j][0] - t) <= tolerance_ns:
            # nearest candidate: the next action may be closer still
            k = j
            if j + 1 < n_actions and abs(good_actions[j + 1][0] - t) < abs(good_actions[j][0] - t):
                k = j + 1
            out.append(PairedSample(t, (int(cell[0]), int(cell[1])), good_actions[k][1]))
            j = k + 1
    st.paired += len(out)
    st.unpaired_poses += len(good_poses) - len(out)
    st.unpaired_actions += len(good_actions) - len(out)
    return out


def split_on_gaps(
    samples: Sequence[PairedSample], *, max_gap_ns: int | None, stats: PairingStats | None = None
) -> list[list[PairedSample]]:
    """Split stamp-sorted samples wherever consecutive stamps are > ``max_gap_ns`` apart."""
    if not samples:
        return []
    runs: list[list[PairedSample]] = [[samples[0]]]
    for prev, cur in zip(samples[:-1], samples[1:]):
        if max_gap_ns is not None and cur.stamp_ns - prev.stamp_ns > max_gap_ns:
            runs.append([])
            if stats is not None:
                stats.gap_splits += 1
        runs[-1].append(cur)
    return runs


def transitions_of_run(run: Sequence[PairedSample]) -> list[tuple[Cell, int, Cell]]:
    """(s, a, s') of consecutive paired samples: sample i's cell and action, sample i+1's cell."""
    return [(a.cell, a.action, b.cell) for a, b in zip(run[:-1], run[1:])]


@dataclass
class EpisodeTransitions:
    """Transitions of one episode (after gap splitting, one run of paired samples)."""

    triples: list[tuple[Cell, int, Cell]]
    first_stamp_ns: int
    last_stamp_ns: int


def pair_episode(
    poses: Sequence[tuple[int, Cell | None]],
    actions: Sequence[tuple[int, int | None]],
    *,
    max_gap_ns: int | None = None,
    tolerance_ns: int = 0,
    stats: PairingStats | None = None,
) -> list[EpisodeTransitions]:
    """Transitions of one bracketed episode, split into runs on time gaps.

    Runs with fewer than two paired samples give no transition and are dropped.
    """
    st = stats if stats is not None else PairingStats()
    samples = pair_by_stamp(poses, actions, tolerance_ns=tolerance_ns, stats=st)
    out: list[EpisodeTransitions] = []
    for run in split_on_gaps(samples, max_gap_ns=max_gap_ns, stats=st):
        if len(run) >= 2:
            out.append(EpisodeTransitions(transitions_of_run(run), run[0].stamp_ns, run[-1].stamp_ns))
            st.episodes += 1
            st.transitions += len(run) - 1
    return out


@dataclass
class _Bucket:
    poses: list[tuple[int, Cell | None]] = field(default_factory=list)
    actions: list[tuple[int, int | None]] = field(default_factory=list)

    def max_stamp(self) -> int | None:
        stamps = [t for t, _ in self.poses] + [t for t, _ in self.actions]
        return max(stamps) if stamps else None


@dataclass
class MarkerPairer:
    """Streaming pairing delimited by episode markers, for streams in true order.

    Feed poses, actions and markers in arrival order; every call returns the
    transitions of the episodes it completed (usually none).  Use it where the
    markers' position among the samples can be trusted -- a bag written by
    ``irld-ros simulate``, whose log times are exact -- and :class:`GapPairer` for
    live or recorded DDS streams.  Markers travel on their own topic, so they may overtake or trail the poses and
    actions they bracket by a little; an episode is therefore closed by *stamp*: an
    ``"end"`` marker sets the boundary at the largest stamp seen so far, records with
    stamps up to it -- or less than ``max_gap_ns`` past it, which extends it: samples
    still coming at the sample rate continue the closing episode -- still join that
    episode, and it is paired once both the pose and the action stream have delivered
    a stamp past the boundary (each stream is in order), at the next marker, or at
    :meth:`flush`.  (So with ``max_gap_ns`` set, an ``"end"`` takes effect at the next
    time gap; back-to-back episodes without a gap are split where their first samples
    no longer continue the previous one, and an impossible join is dropped later by
    :func:`to_transitions`.)  A ``"start"``
    right after an ``"end"`` changes nothing; a ``"start"`` without a preceding
    ``"end"`` closes the open episode the same way.  A stream without markers is one
    episode, split on time gaps only.

    Attributes:
        max_gap_ns: split runs where consecutive paired stamps are further apart (ns).
        tolerance_ns: largest stamp difference of a pose and its action (ns).
        stats: running counts over everything fed so far.
    """

    max_gap_ns: int | None = None
    tolerance_ns: int = 0
    stats: PairingStats = field(default_factory=PairingStats)
    _open: _Bucket = field(default_factory=_Bucket)
    _closing: _Bucket | None = None
    _boundary: int = 0
    _pose_past: bool = False
    _action_past: bool = False
    _last_marker: str = ""

    def add_pose(self, stamp_ns: int, cell: Cell | None) -> list[EpisodeTransitions]:
        """A pose (cell None: off the grid)."""
        t = int(stamp_ns)
        if self._closing is not None and t <= self._boundary + (self.max_gap_ns or 0):
            self._closing.poses.append((t, cell))
            self._boundary = max(self._boundary, t)
            return []
        self._open.poses.append((t, cell))
        self._pose_past = True
        return self._maybe_close()

    def add_action(self, stamp_ns: int, action: int | None) -> list[EpisodeTransitions]:
        """An intended action (None: unusable)."""
        t = int(stamp_ns)
        if self._closing is not None and t <= self._boundary + (self.max_gap_ns or 0):
            self._closing.actions.append((t, action))
            self._boundary = max(self._boundary, t)
            return []
        self._open.actions.append((t, action))
        self._action_past = True
        return self._maybe_close()

    def marker(self, text: str) -> list[EpisodeTransitions]:
        """A ``human/episode`` marker: ``"start"`` or ``"end"`` (anything else is ignored)."""
        out: list[EpisodeTransitions] = []
        if text not in ("start", "end"):
            return out
        if not (text == "start" and self._last_marker == "end"):
            out = self._pair(self._closing)
            self._closing = None
            boundary = self._open.max_stamp()
            if boundary is not None:
                self._closing, self._open, self._boundary = self._open, _Bucket(), boundary
                self._pose_past = self._action_past = False
        self._last_marker = text
        return out

    def flush(self) -> list[EpisodeTransitions]:
        """Close every open episode and return its transitions."""
        out = self._pair(self._closing) + self._pair(self._open)
        self._closing, self._open = None, _Bucket()
        return out

    def _maybe_close(self) -> list[EpisodeTransitions]:
        if self._closing is not None and self._pose_past and self._action_past:
            out = self._pair(self._closing)
            self._closing = None
            return out
        return []

    def _pair(self, bucket: _Bucket | None) -> list[EpisodeTransitions]:
        if bucket is None or not (bucket.poses or bucket.actions):
            return []
        return pair_episode(bucket.poses, bucket.actions, max_gap_ns=self.max_gap_ns, tolerance_ns=self.tolerance_ns, stats=self.stats)


@dataclass
class GapPairer:
    """Streaming pairing delimited by time gaps: for live or recorded DDS streams.

    A subscriber that falls behind receives each topic in order but the topics in no
    particular order relative to each other -- episode markers were seen to arrive
    several samples before the samples they bracket.  So here episodes are delimited
    by stamps alone: a run of paired samples ends where the next paired stamp is more
    than ``max_gap_ns`` later, markers are only counted.  Records become final once
    both streams have delivered a later stamp (each stream is in order; an out-of-order
    record is sorted in); a run is emitted as soon as no final record can extend it.
    Work per record is constant: nothing is re-paired.

    Attributes:
        max_gap_ns: a gap longer than this between paired stamps ends the episode (ns).
        tolerance_ns: largest stamp difference of a pose and its action (ns).
        stats: running counts; markers: episode markers seen.
    """

    max_gap_ns: int
    tolerance_ns: int = 0
    stats: PairingStats = field(default_factory=PairingStats)
    markers: int = 0
    _poses: deque[tuple[int, Cell]] = field(default_factory=deque)
    _actions: deque[tuple[int, int]] = field(default_factory=deque)
    _pose_max: int | None = None
    _action_max: int | None = None
    _run: list[PairedSample] = field(default_factory=list)

    def add_pose(self, stamp_ns: int, cell: Cell | None) -> list[EpisodeTransitions]:
        """A pose (cell None: off the grid)."""
        t = int(stamp_ns)
        self.stats.poses += 1
        self._pose_max = t if self._pose_max is None else max(self._pose_max, t)
        if cell is None:
            self.stats.off_grid_poses += 1
        else:
            _insert(self._poses, (t, (int(cell[0]), int(cell[1]))))
        return self._advance(self._horizon())

    def add_action(self, stamp_ns: int, action: int | None) -> list[EpisodeTransitions]:
        """An intended action (None: unusable)."""
        t = int(stamp_ns)
        self.stats.actions += 1
        self._action_max = t if self._action_max is None else max(self._action_max, t)
        if action is None:
            self.stats.invalid_actions += 1
        else:
            _insert(self._actions, (t, int(action)))
        return self._advance(self._horizon())

    def marker(self, text: str) -> list[EpisodeTransitions]:
        """Count a ``human/episode`` marker (episodes are delimited by gaps here)."""
        self.markers += 1
        return []

    def flush(self) -> list[EpisodeTransitions]:
        """Pair everything still buffered and close the last run."""
        out = self._advance(None)
        self.stats.unpaired_actions += len(self._actions)
        self._actions.clear()
        return out + self._close_run()

    def _horizon(self) -> int | None:
        if self._pose_max is None or self._action_max is None:
            return -(1 << 62)
        return min(self._pose_max, self._action_max)

    def _advance(self, horizon: int | None) -> list[EpisodeTransitions]:
        """Pair the poses whose candidate partners are all final (all if horizon is None)."""
        tol = self.tolerance_ns
        limit = None if horizon is None else horizon - tol
        out: list[EpisodeTransitions] = []
        while self._poses and (limit is None or self._poses[0][0] <= limit):
            t, cell = self._poses.popleft()
            while self._actions and self._actions[0][0] < t - tol:
                self._actions.popleft()
                self.stats.unpaired_actions += 1
            best = None
            for i, (ta, _) in enumerate(self._actions):
                if ta > t + tol:
                    break
                if best is None or abs(ta - t) < abs(self._actions[best][0] - t):
                    best = i
            if best is None:
                self.stats.unpaired_poses += 1
                continue
            action = self._actions[best][1]
            del self._actions[best]
            self.stats.paired += 1
            if self._run and t - self._run[-1].stamp_ns > self.max_gap_ns:
                self.stats.gap_splits += 1
                out += self._close_run()
            self._run.append(PairedSample(t, cell, action))
        if self._run and limit is not None and limit > self._run[-1].stamp_ns + self.max_gap_ns:
            out += self._close_run()
        return out

    def _close_run(self) -> list[EpisodeTransitions]:
        run, self._run = self._run, []
        if len(run) < 2:
            return []
        self.stats.episodes += 1
        self.stats.transitions += len(run) - 1
        return [EpisodeTransitions(transitions_of_run(run), run[0].stamp_ns, run[-1].stamp_ns)]


def _insert(queue: deque, record: tuple[int, Any]) -> None:
    """Append a record, keeping the queue sorted by stamp (out-of-order ones are sorted in)."""
    if not queue or queue[-1][0] <= record[0]:
        queue.append(record)
        return
    items = sorted([*queue, record], key=lambda r: r[0])
    queue.clear()
    queue.extend(items)


def make_pairer(*, max_gap_ns: int | None, tolerance_ns: int = 0, use_markers: bool = False) -> MarkerPairer | GapPairer:
    """A :class:`GapPairer`, or a :class:`MarkerPairer` when ``use_markers`` or no gap is known."""
    if use_markers or max_gap_ns is None:
        return MarkerPairer(max_gap_ns=max_gap_ns, tolerance_ns=tolerance_ns)
    return GapPairer(max_gap_ns=max_gap_ns, tolerance_ns=tolerance_ns)


def to_transitions(
    episodes: Iterable[EpisodeTransitions],
    *,
    width: int,
    succ: np.ndarray | None = None,
    stats: PairingStats | None = None,
    first_episode: int = 0,
) -> Transitions:
    """Episodes of cell triples as a :class:`Transitions` (state = row * width + col).

    Args:
        succ: the map's successor table ``succ[s, o]`` (S, 5); if given, transitions that
            no relative move explains (a noisy pose in the wrong cell) are dropped and
            counted in ``stats.impossible``.
    """
    s: list[int] = []
    a: list[int] = []
    s2: list[int] = []
    ep: list[int] = []
    for i, episode in enumerate(episodes):
        for (r, c), act, (r2, c2) in episode.triples:
            s.append(r * width + c)
            a.append(act)
            s2.append(r2 * width + c2)
            ep.append(first_episode + i)
    if not s:
        return empty_transitions()
    data = Transitions(np.array(s), np.array(a), np.array(s2), np.array(ep))
    if succ is None:
        return data
    ok = np.any(succ[data.s] == data.s_next[:, None], axis=1)
    if stats is not None:
        stats.impossible += int((~ok).sum())
        stats.transitions -= int((~ok).sum())
    if ok.all():
        return data
    return Transitions(data.s[ok], data.a[ok], data.s_next[ok], data.episode[ok])
