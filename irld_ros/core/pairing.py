"""Pairing observed poses and intended actions into transitions (docs/interfaces.md).

The one rule, used by the estimator node on live (or replayed) DDS streams and by the
bag reader (:func:`irld_ros.bags.demonstrations.read_demonstrations`) on recorded ones:

1. Pairing (:class:`SamplePairer`).  Pose i (state s) pairs with action i (a) when their
   header stamps differ by at most ``pairing_tolerance``, whatever the order in which the
   two topics arrive.  Each topic is expected in stamp order (one reliable publisher per
   topic keeps it): a message stamped earlier than the previous one on its topic is
   rejected as out of order, one with the same stamp as a duplicate.  An action that can
   no longer find a pose is dropped and counted; a pose that can no longer find an action
   (or that was still waiting when an episode command published after it applies) goes
   on as a sample whose action is unobserved (:data:`UNOBSERVED`): it still completes the
   transition that leads to it, as the last pose of an episode, with no action after it,
   completes the episode's last transition.  It is counted (rule 3) only where its
   missing action costs a transition: where another step of its episode follows it.  At most ``max_pending``
   of each wait.  With ``pose_only`` (a person tracker, no intended actions) every pose is
   at once a sample with the action unobserved and actions are ignored.
2. Steps (:class:`StepClock`).  With ``step_period`` 0 every sample is a step (a
   stream at the person's own step rate).  With ``step_period`` P > 0 (a tracker at any
   rate faster than the person's steps, which come about every P but not like a
   metronome) the first sample of an episode is step 0 and the step clock's phase is its
   stamp; the next step is the first sample from ``phase + P - pairing_tolerance`` on (and
   the phase moves on by P), or the second sample in a row of an action other than the
   one before them, within P / 2 of the first (the person began another intended move: the
   phase is set to the first one's stamp, and it is a step unless the last step came less
   than P / 2 before that stamp, or after it).  A step that comes more than
   P / 2 after its due time (no sample near it) ends the episode as a time gap does.  So
   one step is taken per P whatever the sample rate, re-timed by every change of intended
   action however the person's pace drifts.  A step's action is the one its last samples
   in its own cell before the next step show (what the person intended while leaving the
   cell, also where the step's sample came a moment before the person's step did).
3. Episodes (:class:`EpisodeAssembler`).  A transition (s, a, s') joins two consecutive
   steps of one episode, s and a from the earlier, s' from the later, so an episode of L
   transitions has L + 1 steps; it is formed when a is observed or with ``pose_only``;
   a step whose action is unobserved followed by another step of its episode loses that
   transition, counted as :data:`~irld_ros.core.rejections.POSE_WITHOUT_ACTION`.
   An episode ends where consecutive samples are more than ``episode_gap`` apart (a lost
   message or a pause must never join two cells that are not one step apart), where no
   single move joins the states of two steps (a noisy pose in the wrong cell), and at an
   explicit "start" or "end" command.
4. Commands by publication time.  "start" / "end" travel on their own topic, so they may
   reach a subscriber before or after the samples published around them.  A command is
   therefore held and applied just before the first paired sample published after it
   (:meth:`EpisodeAssembler.add`).  The node orders by DDS source timestamp; the bag
   reader by position in log-time order, the order in which a replay publishes.  A
   subscriber also holds each paired sample and each command for a reorder window after
   it received it (:class:`ReorderWindow`), so a command published before a sample but
   received after it, within the window, still applies first; a bag is read in order
   and needs none.  A sample that follows a lost one (a gap in its writer's sequence
   numbers, :attr:`PairedSample.after_loss`) opens a new episode: a lost step must never
   join two cells that are not one step apart.

5. Tasks (:attr:`EpisodeAssembler.task`).  The owner sets the task of the episodes to
   come when the goal changes (the node on a ``goal`` message, the bag reader at a
   recorded one); an episode's transitions all carry the task that was set when its first
   step came, so a goal published mid-episode applies from the next episode.

So a bag read offline and the same bag replayed into the node give the same transitions.
Everything is plain Python on integer nanosecond stamps and state indices (row * width +
col); rejections are counted under the reason names of :mod:`irld_ros.core.rejections`
(re-exported by :mod:`irld_ros.interfaces`).
"""

from __future__ import annotations

import bisect
import math
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, NamedTuple

import numpy as np

from .config import check_value, setting, settings_info
from .demos import UNOBSERVED_ACTION, Transitions, empty_transitions
from .rejections import (
    ACTION_NOT_FINITE,
    ACTION_WITHOUT_POSE,
    BAD_EPISODE_COMMAND,
    DUPLICATE,
    IMPOSSIBLE_MOVE,
    OUT_OF_ORDER,
    PENDING_OVERFLOW,
    POSE_NOT_FINITE,
    POSE_OFF_MAP,
    POSE_WITHOUT_ACTION,
)

UNOBSERVED = UNOBSERVED_ACTION
"""The action of a sample whose pose came without one (-1, :data:`~irld_ros.core.demos.UNOBSERVED_ACTION`)."""

EPISODE_COMMANDS = ("start", "end")
"""The commands of the ``human/episode`` topic (case and surrounding blanks ignored)."""


@dataclass(frozen=True)
class PairingSettings:
    """How poses and actions become transitions.  The one declaration of these settings:
    the node's parameters and the CLI flags of the same names take their defaults, help
    texts and ranges from here (:func:`pairing_setting`), and the bag reader uses them as
    they are."""

    stay_speed: float = setting(0.05, "an intended speed below this is the action 'stay'", lo=0.0, hi=1e6, unit="m/s")
    pairing_tolerance: float = setting(
        0.005, "largest header-stamp difference of a pose and the action paired with it", lo=0.0, hi=10.0, unit="s"
    )
    episode_gap: float = setting(
        0.75,
        "a longer gap between consecutive samples ends the episode; about 1.5 step periods of a stream at the person's step"
        " rate (the 2 Hz of irld-ros simulate), so that a lost sample never joins two cells that are not one step apart",
        lo=1e-3,
        hi=1e6,
        unit="s",
    )
    step_period: float = setting(
        0.0,
        "time between the person's steps: a faster pose stream (a person tracker at 10-30 Hz) is thinned to one step per"
        " period, re-timed by each change of intended action (core.pairing rule 2);"
        " 0 = every sample is a step",
        lo=0.0,
        hi=3600.0,
        unit="s",
    )
    pose_only: bool = setting(
        False,
        "poses without actions (a person tracker): every pose is a sample whose action is unobserved, which the"
        " estimator marginalises; actions received are ignored",
    )
    max_pending: int = setting(
        100_000,
        "bound of each pairing queue (poses or actions waiting for their partner); beyond it the oldest is dropped and"
        " counted; deep enough for one topic's backlog while the other's is still on its way (a node resumed after a"
        " pause takes them unevenly)",
        lo=1,
        hi=1_000_000,
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            check_value(f.name, getattr(self, f.name), settings_info(PairingSettings, f.name, "pairing setting"))

    @classmethod
    def of(cls, settings: Any) -> PairingSettings:
        """The pairing settings of any object with attributes of these names (the node's settings)."""
        return cls(**{f.name: getattr(settings, f.name) for f in fields(cls)})

    @property
    def tolerance_ns(self) -> int:
        """``pairing_tolerance`` in ns."""
        return int(round(self.pairing_tolerance * 1e9))

    @property
    def gap_ns(self) -> int:
        """``episode_gap`` in ns."""
        return int(round(self.episode_gap * 1e9))

    @property
    def step_ns(self) -> int:
        """``step_period`` in ns (0: every sample is a step)."""
        return int(round(self.step_period * 1e9))


PAIRING_NAMES: tuple[str, ...] = tuple(f.name for f in fields(PairingSettings))
"""The pairing settings' names, in declaration order."""


def pairing_setting(name: str) -> Any:
    """A dataclass field with the default, help, range and unit of :class:`PairingSettings`'
    field ``name``, for a settings class that includes the pairing settings (the node's)."""
    info = settings_info(PairingSettings, name, "pairing setting")
    return field(default=info["default"], metadata={k: v for k, v in info.items() if k not in ("default", "type")})


class ObservedPose(NamedTuple):
    """Where a pose message put the person: map-frame (x, y) in metres and the standard
    deviation of that position (m; 0 = taken as exact, NaN = not known)."""

    x: float
    y: float
    std: float = 0.0


NO_POSE = ObservedPose(math.nan, math.nan, math.nan)
"""The pose of a transition whose poses were not kept."""


@dataclass(frozen=True)
class PairedSample:
    """A pose and the action paired with it: the person in ``state`` intends ``action``
    (:data:`UNOBSERVED` for a pose without one)."""

    stamp_ns: int
    """header stamp of the pose"""
    state: int
    action: int
    source_ns: int = 0
    """when the pose was published (DDS source timestamp, or a bag position), to order it
    against episode commands"""
    pose: ObservedPose | None = None
    """the observed pose itself, kept where an observation model reads it (:mod:`irld_ros.core.observation`)"""
    after_loss: bool = False
    """a pose published before this one on its topic was lost: this sample opens a new episode"""


class Transition(NamedTuple):
    """One transition (s, a, s') of an episode, with the stamp of the sample that gave s',
    the observed poses of s and s' (:data:`NO_POSE` where the samples had none) and the
    task of its episode."""

    s: int
    a: int
    s_next: int
    episode: int
    stamp_ns: int
    pose: ObservedPose = NO_POSE
    pose_next: ObservedPose = NO_POSE
    task: int = 0


class SamplePairer:
    """Pairs poses and actions whose header stamps differ by at most the tolerance (rule 1).

    Samples come out in stamp order, as lists: :meth:`add_pose`, :meth:`add_action`,
    :meth:`release` and :meth:`flush` return every sample their message completes, oldest
    first.  A pose that can no longer be paired -- older than the next action by more
    than the tolerance, or older than a pair just formed -- comes out with the action
    :data:`UNOBSERVED` (the :class:`EpisodeAssembler` counts it where that loses a
    transition); such an action is dropped and counted as
    :data:`~irld_ros.core.rejections.ACTION_WITHOUT_POSE`.
    Of several partners within the tolerance the oldest is taken.  With ``pose_only``
    every pose comes out at once, unpaired and uncounted, and actions are ignored.

    Attributes:
        rejected: counts by reason (shared with the caller).
        paired: samples paired so far.
    """

    def __init__(self, settings: PairingSettings, *, rejected: Counter[str]) -> None:
        self.rejected = rejected
        self.paired = 0
        self._tolerance_ns = settings.tolerance_ns
        self._max_pending = settings.max_pending
        self._pose_only = settings.pose_only
        self._poses: deque[tuple[int, int, int, ObservedPose | None, bool]] = deque()
        self._actions: deque[tuple[int, int, int, None, bool]] = deque()
        self._last_pose_ns: int | None = None
        self._last_action_ns: int | None = None

    @property
    def pending(self) -> tuple[int, int]:
        """(poses, actions) waiting for their partner."""
        return len(self._poses), len(self._actions)

    def configure(self, settings: PairingSettings) -> None:
        """Apply new settings (effective for the next message)."""
        self._tolerance_ns = settings.tolerance_ns
        self._max_pending = settings.max_pending
        self._pose_only = settings.pose_only

    def waits_before(self, published: int) -> bool:
        """Whether a pose or an action published before ``published`` waits for its partner."""
        return any(queue and queue[0][2] < published for queue in (self._poses, self._actions))

    def clear(self) -> None:
        """Forget everything pending and the stamp history (after a reset or a new map)."""
        self._poses.clear()
        self._actions.clear()
        self._last_pose_ns = self._last_action_ns = None

    def flush(self) -> list[PairedSample]:
        """The streams ended: the poses still waiting, unpaired; the waiting actions dropped (counted)."""
        if self._actions:
            self.rejected[ACTION_WITHOUT_POSE] += len(self._actions)
        self._actions.clear()
        return self.release(None)

    def release(self, before: int | None) -> list[PairedSample]:
        """The waiting poses published before ``before`` (all if None), unpaired: an episode
        command published after them applies next."""
        out = []
        while self._poses and (before is None or self._poses[0][2] < before):
            out.append(self._unpaired(self._poses.popleft()))
        return out

    def add_pose(
        self, stamp_ns: int, state: int, source_ns: int = 0, pose: ObservedPose | None = None, *, after_loss: bool = False
    ) -> list[PairedSample]:
        """A pose in ``state`` published at ``source_ns`` (its observed ``pose`` carried along
        if given; ``after_loss``: a pose before it on its topic was lost); the samples it completes."""
        if not self._in_order(stamp_ns, self._last_pose_ns):
            return []
        self._last_pose_ns = stamp_ns
        if self._pose_only:
            return [PairedSample(stamp_ns, state, UNOBSERVED, source_ns, pose, after_loss)]
        match = self._take_partner(stamp_ns, self._actions, [])
        if match is None:
            self._push(self._poses, (stamp_ns, state, source_ns, pose, after_loss))
            return []
        out = self._expire(self._poses, stamp_ns)
        self.paired += 1
        return [*out, PairedSample(stamp_ns, state, match[1], source_ns, pose, after_loss)]

    def add_action(self, stamp_ns: int, action: int, source_ns: int = 0) -> list[PairedSample]:
        """An intended action; the samples it completes (its own published when its pose was)."""
        if self._pose_only or not self._in_order(stamp_ns, self._last_action_ns):
            return []
        self._last_action_ns = stamp_ns
        out: list[PairedSample] = []
        match = self._take_partner(stamp_ns, self._poses, out)
        if match is None:
            self._push(self._actions, (stamp_ns, action, source_ns, None, False))
            return out
        while self._actions and self._actions[0][0] < stamp_ns:
            # waiting actions older than a pair just formed would come out of stamp order
            self._actions.popleft()
            self.rejected[ACTION_WITHOUT_POSE] += 1
        self.paired += 1
        return [*out, PairedSample(match[0], match[1], action, match[2], match[3], match[4])]

    def _in_order(self, stamp_ns: int, last_ns: int | None) -> bool:
        if last_ns is None or stamp_ns > last_ns:
            return True
        self.rejected[DUPLICATE if stamp_ns == last_ns else OUT_OF_ORDER] += 1
        return False

    def _unpaired(self, pose: tuple[int, int, int, ObservedPose | None, bool]) -> PairedSample:
        return PairedSample(pose[0], pose[1], UNOBSERVED, pose[2], pose[3], pose[4])

    def _take_partner(self, stamp_ns: int, queue: deque[Any], released: list[PairedSample]) -> tuple[int, int, int, Any, bool] | None:
        # Partners older than stamp - tolerance can pair with neither this message nor any
        # later one on this (stamp-ordered) topic: poses go on unpaired, actions are dropped.
        poses = queue is self._poses
        while queue and queue[0][0] < stamp_ns - self._tolerance_ns:
            item = queue.popleft()
            if poses:
                released.append(self._unpaired(item))
            else:
                self.rejected[ACTION_WITHOUT_POSE] += 1
        if queue and abs(queue[0][0] - stamp_ns) <= self._tolerance_ns:
            return queue.popleft()
        return None

    def _expire(self, queue: deque[Any], stamp_ns: int) -> list[PairedSample]:
        # Waiting poses older than a pair just formed would come out of stamp order.
        out = []
        while queue and queue[0][0] < stamp_ns:
            out.append(self._unpaired(queue.popleft()))
        return out

    def _push(self, queue: deque[Any], item: tuple[int, int, int, Any, bool]) -> None:
        queue.append(item)
        while len(queue) > self._max_pending:
            queue.popleft()
            self.rejected[PENDING_OVERFLOW] += 1


REORDER_BOUND = 100_000
"""Most paired samples a :class:`ReorderWindow` holds; beyond it the oldest is applied at once."""


class ReorderWindow:
    """Paired samples waiting ``window_ns`` after they were received (rule 4).

    Episode commands travel on a topic of their own, so a command published just before a
    sample may be received just after it.  Each paired sample therefore waits here, in
    stamp order, until ``window_ns`` has passed since it was received (and episode
    commands wait as long in the :class:`EpisodeAssembler`): whatever was published before
    it and received within the window is applied first.  A sample received at no known
    time (``None``: a bag, read in log-time order) is due at once; beyond
    :data:`REORDER_BOUND` samples the oldest is due at once.  The caller,
    :class:`~irld_ros.node.stream.SampleStream`, takes the due samples and commands in
    publication order (:meth:`due`, :meth:`front_source_ns`).
    """

    def __init__(self, window_ns: int, bound: int = REORDER_BOUND) -> None:
        self.window_ns, self.bound = int(window_ns), int(bound)
        self._samples: deque[tuple[int | None, PairedSample]] = deque()

    def __len__(self) -> int:
        return len(self._samples)

    def clear(self) -> None:
        """Forget every waiting sample (after a reset)."""
        self._samples.clear()

    def push(self, samples: Sequence[PairedSample], received_ns: int | None) -> None:
        """Samples the pairer completed (in stamp order), received at ``received_ns``."""
        self._samples.extend((received_ns, sample) for sample in samples)

    @property
    def front_source_ns(self) -> int | None:
        """When the oldest waiting sample was published; None if none waits."""
        return self._samples[0][1].source_ns if self._samples else None

    def due(self, now_ns: int | None) -> PairedSample | None:
        """The oldest waiting sample if it was received ``window_ns`` before ``now_ns`` (any
        if ``now_ns`` is None), taken out; else None."""
        if not self._samples:
            return None
        received = self._samples[0][0]
        if now_ns is None or received is None or received + self.window_ns <= now_ns or len(self._samples) > self.bound:
            return self._samples.popleft()[1]
        return None


TURN_SAMPLES = 2
"""A change of intended action re-times the step clock once this many samples in a row show
it (rule 2): a joystick that flickers for one sample does not."""


class StepClock:
    """Which samples of a stream faster than the person's steps are steps (rule 2, ``step_period`` > 0).

    Args:
        period_ns: the person's step period P.
        tolerance_ns: ``pairing_tolerance``: a step may come this early.
    """

    def __init__(self, period_ns: int, tolerance_ns: int) -> None:
        self.period_ns, self.tolerance_ns = int(period_ns), int(tolerance_ns)
        self._phase = 0
        self._last_step = 0
        self._held = UNOBSERVED
        """the last action shown by TURN_SAMPLES samples in a row"""
        self._run = (UNOBSERVED, 0, 0)
        """the current run of one action: (action, first stamp, length)"""

    def open(self, sample: PairedSample) -> None:
        """Step 0 of an episode."""
        self._phase = self._last_step = sample.stamp_ns
        self._held, self._run = UNOBSERVED, (sample.action, sample.stamp_ns, 1)

    @property
    def shown(self) -> int:
        """The action the latest samples show: that of the current run once it is
        TURN_SAMPLES long, else the one held before it (:data:`UNOBSERVED` if none)."""
        action, _, length = self._run
        return action if length >= TURN_SAMPLES else self._held

    def take(self, sample: PairedSample) -> tuple[bool, bool]:
        """Whether ``sample`` (the next in stamp order) is a step, and whether the step
        before it was missed (it came more than P / 2 after its due time)."""
        P, t, a = self.period_ns, sample.stamp_ns, sample.action
        action, start, length = self._run
        self._run = (a, t, 1) if a != action else (action, start, length + 1)
        action, start, length = self._run
        if length == TURN_SAMPLES and action != UNOBSERVED:
            turned, self._held = self._held not in (UNOBSERVED, action), action
            if turned and t - start < P // 2:
                self._phase = start  # the person's step began with the new intended action
                if start - self._last_step < P // 2:
                    return False, False  # the step just taken stands for it
                self._last_step = t
                return True, False
        due = self._phase + P - self.tolerance_ns
        if t < due:
            return False, False
        self._phase += P
        self._last_step = t
        return True, t > due + P // 2


class EpisodeAssembler:
    """Consecutive samples of one episode -> steps -> transitions (s, a, s') (rules 2-4).

    Args:
        succ: the map's successor table ``succ[s, o]`` (S, 5) (:func:`~irld_ros.core.gridworld.successors`).
        settings: the episode gap, the step period, the tolerance, the bound of held commands.
        rejected: counts by reason (shared with the caller).
        next_episode: id of the first episode opened.
        check_moves: split where no single move joins two steps' states (off where an
            observation model explains noisy poses, :mod:`irld_ros.core.observation`).

    Attributes:
        episode: id of the open (or last) episode.
        episodes_seen: episodes opened so far.
        gap_splits: episodes ended by a time gap, a step with no sample or a lost sample
            (:attr:`PairedSample.after_loss`; with ``step_period`` 0, where every sample is a step).
        task: the task (an index into the owner's goals or reward maps) of the episodes
            opened from now on: an episode keeps the task that was set when it opened
            (rule 5, :class:`Transition` ``task``), so a goal that changes mid-episode
            applies from the next episode on.
    """

    def __init__(
        self, succ: np.ndarray, settings: PairingSettings, *, rejected: Counter[str], next_episode: int = 0, check_moves: bool = True
    ) -> None:
        self.succ = np.asarray(succ)
        self.check_moves = check_moves
        self.rejected = rejected
        self.episode = int(next_episode) - 1
        self.episodes_seen = 0
        self.gap_splits = 0
        self.task = 0
        self._episode_task = 0
        self._steps = StepClock(0, 0)
        self.configure(settings)
        self._last: PairedSample | None = None
        """the last step of the open episode"""
        self._last_stamp_ns = 0
        self._open_source_ns = 0
        """when the first sample of the open episode was published"""
        self._held: list[tuple[int, str, int | None]] = []
        """held commands (published, command, received), in publication order"""
        self.late_commands = 0
        """commands that came after the first sample of an episode begun after them (no effect)"""

    def configure(self, settings: PairingSettings) -> None:
        """Apply new settings (effective for the next sample)."""
        self._gap_ns = settings.gap_ns
        self._step_ns = settings.step_ns
        self._tolerance_ns = settings.tolerance_ns
        self._steps.period_ns, self._steps.tolerance_ns = self._step_ns, self._tolerance_ns
        self._pose_only = settings.pose_only
        self._max_held = max(settings.max_pending, REORDER_BOUND)

    @property
    def in_episode(self) -> bool:
        """Whether a sample of an open episode is held."""
        return self._last is not None

    @property
    def last_step(self) -> PairedSample | None:
        """The last step of the open episode (the s of the next transition), or None."""
        return self._last

    @property
    def held_commands(self) -> int:
        """Episode commands waiting for the first sample published after them."""
        return len(self._held)

    def newest_due(self, now_ns: int | None, window_ns: int) -> int | None:
        """Publication time of the newest held command received at least ``window_ns`` before
        ``now_ns`` (any if ``now_ns`` is None; one received at no known time is due at once)."""
        times = [t for t, _, received in self._held if now_ns is None or received is None or received + window_ns <= now_ns]
        return max(times) if times else None

    def start(self) -> None:
        """An episode start, applied now: the next sample opens a new episode."""
        self._last = None

    def end(self) -> bool:
        """An episode end, applied now; True if an episode was open."""
        was_open = self._last is not None
        self._last = None
        return was_open

    def restart(self) -> None:
        """Forget the held commands and the open episode (after a reset)."""
        self._held.clear()
        self._last = None

    def command(self, text: str, published: int, received: int | None = None) -> bool:
        """Hold an episode command published at ``published`` and received at ``received``
        (rule 4); False (and counted) if it is neither "start" nor "end".  Beyond
        :data:`REORDER_BOUND` (or ``max_pending``, if larger) held commands the oldest is
        applied at once."""
        command = text.strip().lower()
        if command not in EPISODE_COMMANDS:
            self.rejected[BAD_EPISODE_COMMAND] += 1
            return False
        bisect.insort(self._held, (int(published), command, received), key=lambda c: c[0])
        while len(self._held) > self._max_held:
            self._apply(*self._held.pop(0)[:2])
        return True

    def apply_commands(self, before: int | None = None) -> int:
        """Apply the held commands published before ``before`` (all if None); how many ended an open episode."""
        ended = 0
        while self._held and (before is None or self._held[0][0] < before):
            ended += self._apply(*self._held.pop(0)[:2])
        return ended

    def _apply(self, published: int, command: str) -> bool:
        """Apply one command; a command published before the first sample of the open
        episode concerns an episode already ended (it came late): no effect, counted."""
        if self._last is not None and published < self._open_source_ns:
            self.late_commands += 1
            return False
        if command == "start":
            self.start()
            return False
        return self.end()

    def add(self, sample: PairedSample) -> tuple[Transition | None, bool]:
        """Add the next sample (in stamp order); returns ``(transition or None, an episode ended)``.

        Held commands published before the sample apply first.
        """
        ended = self.apply_commands(sample.source_ns) > 0
        last = self._last
        lost_step = sample.after_loss and self._step_ns == 0  # with a step period the step times say whether a step was lost
        if last is not None and (lost_step or sample.stamp_ns - self._last_stamp_ns > self._gap_ns):
            ended, last = True, None
            self.gap_splits += 1
        self._last_stamp_ns = sample.stamp_ns
        if last is not None and self._step_ns > 0:
            step, missed = self._steps.take(sample)
            if not step:  # between two steps: the action the person shows while still in the step's cell
                shown = self._steps.shown
                if sample.state == last.state and shown != UNOBSERVED:
                    self._last = replace(last, action=shown)
                return None, ended
            if missed:  # no sample near a step time
                ended, last = True, None
                self.gap_splits += 1
        self._last = sample
        if last is None:
            self._open(sample)
            return None, ended
        if self.check_moves and sample.state not in self.succ[last.state]:
            self.rejected[IMPOSSIBLE_MOVE] += 1
            self._open(sample)
            return None, True
        if last.action == UNOBSERVED and not self._pose_only:
            self.rejected[POSE_WITHOUT_ACTION] += 1  # the pose before had no action: its transition is lost
            return None, ended
        pose, pose_next = last.pose or NO_POSE, sample.pose or NO_POSE
        return Transition(last.state, last.action, sample.state, self.episode, sample.stamp_ns, pose, pose_next, self._episode_task), ended

    def _open(self, sample: PairedSample) -> None:
        self._episode_task = self.task
        self.episode += 1
        self.episodes_seen += 1
        self._steps.open(sample)
        self._open_source_ns = sample.source_ns


@dataclass
class PairingStats:
    """What the pairing of a recorded stream kept and dropped (reports and error messages).

    Attributes:
        poses, actions: messages read.
        paired: paired samples.
        episodes: episodes with at least one transition.
        transitions: transitions formed.
        gap_splits: episodes ended by a time gap.
        rejected: counts by reason (:data:`irld_ros.core.rejections.REJECTION_REASONS`).
    """

    poses: int = 0
    actions: int = 0
    paired: int = 0
    episodes: int = 0
    transitions: int = 0
    gap_splits: int = 0
    rejected: dict[str, int] = field(default_factory=dict)

    @property
    def off_grid_poses(self) -> int:
        """Poses outside the grid or not finite."""
        return self.rejected.get(POSE_OFF_MAP, 0) + self.rejected.get(POSE_NOT_FINITE, 0)

    @property
    def invalid_actions(self) -> int:
        """Actions whose velocity is not finite."""
        return self.rejected.get(ACTION_NOT_FINITE, 0)

    @property
    def unpaired_poses(self) -> int:
        """Poses without an action followed by another step of their episode (each a lost transition)."""
        return self.rejected.get(POSE_WITHOUT_ACTION, 0)

    @property
    def unpaired_actions(self) -> int:
        """Actions without a pose."""
        return self.rejected.get(ACTION_WITHOUT_POSE, 0)

    @property
    def impossible(self) -> int:
        """Consecutive samples that no single move joins."""
        return self.rejected.get(IMPOSSIBLE_MOVE, 0)

    def summary(self) -> str:
        """One line for progress output and error messages."""
        named = {POSE_OFF_MAP, POSE_NOT_FINITE, ACTION_NOT_FINITE, POSE_WITHOUT_ACTION, ACTION_WITHOUT_POSE, IMPOSSIBLE_MOVE}
        others = ", ".join(f"{reason} {n}" for reason, n in sorted(self.rejected.items()) if n and reason not in named)
        return (
            f"{self.poses} poses ({self.off_grid_poses} off the grid), {self.actions} actions ({self.invalid_actions} unusable), "
            f"{self.paired} paired samples, {self.unpaired_actions} actions without a pose, "
            f"{self.unpaired_poses} transitions lost to a pose without its action, "
            f"{self.episodes} episodes ({self.gap_splits} ended by a time gap), {self.transitions} transitions "
            f"({self.impossible} impossible moves dropped)" + (f"; also rejected: {others}" if others else "")
        )


def to_transitions(transitions: Sequence[Transition]) -> Transitions:
    """Transitions formed by an :class:`EpisodeAssembler` as one :class:`Transitions` (with their tasks)."""
    if not transitions:
        return empty_transitions()
    arr = np.array([(*t[:4], t.task) for t in transitions], dtype=np.int64)
    return Transitions(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], task=arr[:, 4])
