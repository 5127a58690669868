"""One stream of a person's messages -> transitions: admission, pairing, episodes, tasks.

:class:`SampleStream` is the one path from the values of a pose, an action or an episode
command to the transitions (s, a, s') they make, on one map.  The estimator node feeds
it from its subscriptions (:class:`~irld_ros.node.ingest.Ingest`) and the bag reader from
a bag's messages in log-time order (:func:`~irld_ros.bags.demonstrations.read_demonstrations`),
so a bag read offline and the same bag replayed into the node give the same transitions
and the same rejection counts.

Admission of a sample, in this order (the first check that fails counts its reason of
:mod:`irld_ros.core.rejections`):

1. ``header.frame_id`` is the map's frame (``wrong_frame_id``);
2. the stamp is not more than ``max_future`` ahead of the clock (``stamp_in_future``;
   only where there is a clock: the node's, not a bag's).  A sample stamped ahead of the
   clock, within ``max_future``, waits (:class:`AheadOfClock`) until a sample of its topic
   stamped after it comes or the clock has passed its stamp, so that the samples stamped
   before it, which come after it, are not out of order;
3. every float64 of the message is finite: a pose's position and orientation (7 values),
   a twist's linear and angular velocity (6) (``pose_not_finite``, ``action_not_finite``;
   an intended speed above :data:`~irld_ros.core.bounds.MAX_SPEED` too);
4. a pose lies on the grid (``pose_off_map``; with the observation model on a wrapping
   map a pose just off the grid is taken into it).

Admitted samples then follow rules 1-5 of :mod:`irld_ros.core.pairing` (pairing by stamp,
steps, episodes, commands by publication time, tasks).  Stamps and clocks are integer
nanoseconds; "published" is the DDS source timestamp in the node and the message's
position in log-time order in a bag.  "Received" is when the node took a message (a
monotonic clock): paired samples and episode commands wait ``reorder_window_ns`` after it
in a :class:`~irld_ros.core.pairing.ReorderWindow`, so that they are applied in
publication order although they travel on separate topics (:meth:`SampleStream.release`);
a bag passes no receipt time and is applied as it is read.  No rclpy.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from collections.abc import Callable, Sequence

from ..core.bounds import short_repr
from ..core.geometry import GridGeometry, action_of_velocity
from ..core.gridworld import TileMap, successors
from ..core.observation import pose_std_of_covariance
from ..core.pairing import (
    REORDER_BOUND,
    EpisodeAssembler,
    ObservedPose,
    PairedSample,
    PairingSettings,
    ReorderWindow,
    SamplePairer,
    Transition,
)
from ..core.rejections import ACTION_NOT_FINITE, IN_FUTURE, POSE_NOT_FINITE, POSE_OFF_MAP, WRONG_FRAME

POSE_VALUES = 7
"""Float64 fields of a pose: position x, y, z, orientation x, y, z, w."""
POSE_WITH_COVARIANCE_VALUES = POSE_VALUES + 36
"""Float64 fields of a pose with covariance: the pose, then its row-major 6 x 6 covariance
(x, y, z, rot x, rot y, rot z), so the x and y variances are the 8th and 15th values."""
TWIST_VALUES = 6
"""Float64 fields of a twist: linear x, y, z, angular x, y, z."""
PARTNER_WAIT_NS = 5_000_000_000
"""How long an episode command with no sample after it waits, once nothing more comes, for
the partners of the poses (or actions) published before it: a reliable reader repairs a
lost sample at the writer's next heartbeat (Fast DDS's period: 3 s) and holds back the
samples after it, so an episode's last actions may come seconds after its poses and its
"end".  After it the waiting poses go on unpaired."""


def quiet_for(wait_ns: int, last_received_ns: int | None, now_ns: int | None) -> bool:
    """Whether nothing was received for ``wait_ns`` before ``now_ns`` (None: a bag, always)."""
    return now_ns is None or last_received_ns is None or last_received_ns + wait_ns <= now_ns


class AheadOfClock:
    """Samples stamped ahead of the node's clock (within ``max_future``), held per topic in
    stamp order: each is taken just before the first sample of its topic stamped after it,
    or once the clock has passed its stamp by ``slack_ns`` (:meth:`due`).  Beyond
    :data:`~irld_ros.core.pairing.REORDER_BOUND` held samples a new one is taken at once."""

    def __init__(self, bound: int = REORDER_BOUND) -> None:
        self.bound = bound
        self._held: dict[str, list[tuple[int, int, Callable[[], None]]]] = {"pose": [], "action": []}
        self._count = 0

    def __len__(self) -> int:
        return sum(len(h) for h in self._held.values())

    def clear(self) -> None:
        """Forget every held sample (after a reset)."""
        for held in self._held.values():
            held.clear()

    def hold(self, topic: str, stamp_ns: int, take: Callable[[], None]) -> bool:
        """Hold ``take`` (what handles the sample) of a ``topic`` sample stamped ``stamp_ns``; False if full."""
        if len(self) >= self.bound:
            return False
        self._count += 1
        heapq.heappush(self._held[topic], (stamp_ns, self._count, take))
        return True

    def before(self, topic: str, stamp_ns: int) -> list[Callable[[], None]]:
        """The held ``topic`` samples stamped before ``stamp_ns``, taken out in stamp order."""
        held, out = self._held[topic], []
        while held and held[0][0] < stamp_ns:
            out.append(heapq.heappop(held)[2])
        return out

    def due(self, clock_ns: int | None, slack_ns: int) -> list[Callable[[], None]]:
        """The held samples stamped at least ``slack_ns`` before ``clock_ns`` (all if None), in stamp order."""
        out = []
        for held in self._held.values():
            while held and (clock_ns is None or held[0][0] + slack_ns <= clock_ns):
                out.append(heapq.heappop(held))
        return [take for *_, take in sorted(out)]


class SampleStream:
    """Samples of one person on one map -> accepted transitions, with every refusal counted.

    Args:
        tile_map, geometry: the map and where its grid lies in the map frame.
        settings: the pairing settings (tolerance, gap, step period, stay speed, ...).
        rejected: counts by reason (shared with the caller).
        observation_model: poses are noisy observations of hidden cells: steps are kept
            whatever their nearest cells (no impossible-move splits) and a pose just off
            a wrapping map is taken into it.
        next_episode: id of the first episode opened.
        max_future_ns: a sample stamped more than this ahead of ``now_ns`` is refused
            (None: no such check).
        reorder_window_ns: how long a received sample or command waits before it is
            applied (:class:`~irld_ros.core.pairing.ReorderWindow`).

    Attributes:
        details: reason -> what the latest input refused for it had (for a log line).
        episodes_ended: episodes ended so far (by a command, a gap or an impossible move).
    """

    def __init__(
        self,
        tile_map: TileMap,
        geometry: GridGeometry,
        settings: PairingSettings,
        *,
        rejected: Counter[str],
        observation_model: bool = False,
        next_episode: int = 0,
        max_future_ns: int | None = None,
        reorder_window_ns: int = 0,
    ) -> None:
        self.tile_map, self.geometry, self.rejected = tile_map, geometry, rejected
        self.details: dict[str, str] = {}
        self.episodes_ended = 0
        self._pairer = SamplePairer(settings, rejected=rejected)
        self._assembler = EpisodeAssembler(
            successors(tile_map), settings, rejected=rejected, next_episode=next_episode, check_moves=not observation_model
        )
        self._window = ReorderWindow(reorder_window_ns)
        self._ahead = AheadOfClock()
        self._last_received_ns: int | None = None
        self.configure(settings, observation_model=observation_model, max_future_ns=max_future_ns, reorder_window_ns=reorder_window_ns)

    def configure(
        self, settings: PairingSettings, *, observation_model: bool, max_future_ns: int | None, reorder_window_ns: int = 0
    ) -> None:
        """New settings; they apply to the next message."""
        self.settings, self.observation_model, self.max_future_ns = settings, observation_model, max_future_ns
        self._window.window_ns = int(reorder_window_ns)
        self._pairer.configure(settings)
        self._assembler.configure(settings)
        self._assembler.check_moves = not observation_model

    # ------------------------------------------------------------ state

    @property
    def pending(self) -> tuple[int, int]:
        """(poses, actions) waiting for their partner."""
        return self._pairer.pending

    @property
    def paired(self) -> int:
        """Samples paired so far."""
        return self._pairer.paired

    @property
    def episodes_seen(self) -> int:
        """Episodes opened so far."""
        return self._assembler.episodes_seen

    @property
    def gap_splits(self) -> int:
        """Episodes ended by a time gap (or a step with no sample)."""
        return self._assembler.gap_splits

    @property
    def in_episode(self) -> bool:
        """A sample of an open episode is held."""
        return self._assembler.in_episode

    @property
    def held_commands(self) -> int:
        """Episode commands waiting for the samples published after them."""
        return self._assembler.held_commands

    @property
    def waiting(self) -> int:
        """Paired samples in the reorder window."""
        return len(self._window)

    @property
    def task(self) -> int:
        """The task of the episodes that begin from now on (rule 5 of :mod:`irld_ros.core.pairing`)."""
        return self._assembler.task

    @task.setter
    def task(self, task: int) -> None:
        self._assembler.task = int(task)

    def restart(self) -> None:
        """Forget every waiting sample, held command and the open episode (after a reset)."""
        self._pairer.clear()
        self._window.clear()
        self._ahead.clear()
        self._assembler.restart()

    # ------------------------------------------------------------ samples

    def pose(
        self,
        frame_id: str,
        stamp_ns: int,
        values: Sequence[float],
        published: int,
        *,
        now_ns: int | None = None,
        received_ns: int | None = None,
        after_loss: bool = False,
    ) -> list[Transition]:
        """A pose (``values``: :data:`POSE_VALUES` float64, or :data:`POSE_WITH_COVARIANCE_VALUES`
        with its covariance, whose x and y variances give the pose's standard deviation,
        :func:`~irld_ros.core.observation.pose_std_of_covariance`), received at
        ``received_ns`` (``after_loss``: a pose before it on its topic was lost); the
        transitions released by now (none if refused, counted)."""
        self._received(received_ns)
        if not self._admitted(frame_id, stamp_ns, now_ns):
            return self.release(received_ns) if received_ns is not None else []
        take = lambda: self._take_pose(stamp_ns, values, published, received_ns, after_loss)  # noqa: E731
        return self._in_stamp_order("pose", stamp_ns, now_ns, take, received_ns)

    def _take_pose(self, stamp_ns: int, values: Sequence[float], published: int, received_ns: int | None, after_loss: bool) -> None:
        std = math.nan  # not known: the observation model's pose_noise_std
        if len(values) == POSE_WITH_COVARIANCE_VALUES:
            std = pose_std_of_covariance(float(values[POSE_VALUES]), float(values[POSE_VALUES + 7]))
            values = values[:POSE_VALUES]
        if len(values) != POSE_VALUES or not all(math.isfinite(v) for v in values):
            self.rejected[POSE_NOT_FINITE] += 1
            return
        x, y = float(values[0]), float(values[1])
        cell = self.geometry.cell_of(x, y, wrap=self.observation_model and self.tile_map.wrap)
        if cell is None:
            self.rejected[POSE_OFF_MAP] += 1
            return
        state = self.tile_map.state_of(*cell)
        self._window.push(self._pairer.add_pose(stamp_ns, state, published, ObservedPose(x, y, std), after_loss=after_loss), received_ns)

    def action(
        self,
        frame_id: str,
        stamp_ns: int,
        values: Sequence[float],
        published: int,
        *,
        now_ns: int | None = None,
        received_ns: int | None = None,
    ) -> list[Transition]:
        """An intended velocity (``values``: :data:`TWIST_VALUES` float64, map frame), received
        at ``received_ns``; the transitions released by now (none if refused, counted)."""
        self._received(received_ns)
        if not self._admitted(frame_id, stamp_ns, now_ns):
            return self.release(received_ns) if received_ns is not None else []
        finite = len(values) == TWIST_VALUES and all(math.isfinite(v) for v in values)
        action = action_of_velocity(float(values[0]), float(values[1]), stay_speed=self.settings.stay_speed) if finite else None
        if action is None:
            self.rejected[ACTION_NOT_FINITE] += 1
            return self.release(received_ns) if received_ns is not None else []
        take = lambda: self._window.push(self._pairer.add_action(stamp_ns, action, published), received_ns)  # noqa: E731
        return self._in_stamp_order("action", stamp_ns, now_ns, take, received_ns)

    def _in_stamp_order(
        self, topic: str, stamp_ns: int, now_ns: int | None, take: Callable[[], None], received_ns: int | None
    ) -> list[Transition]:
        """Take an admitted sample (``take``) after the held ones of its topic stamped before
        it, or hold it while it is stamped ahead of the clock; the transitions released by now."""
        for held in self._ahead.before(topic, stamp_ns):
            held()
        if now_ns is None or stamp_ns <= now_ns or not self._ahead.hold(topic, stamp_ns, take):
            take()
        return self.release(received_ns)

    def hold_command(self, text: str, published: int, received_ns: int | None = None) -> bool:
        """An episode command (rule 4) received at ``received_ns``, held until the first sample
        published after it or until it is due (:meth:`release`); False (and counted) if it is
        neither "start" nor "end"."""
        return self._assembler.command(text, published, received_ns)

    def release(self, now_ns: int | None = None, *, clock_ns: int | None = None) -> list[Transition]:
        """Apply, in publication order, the samples and commands received a reorder window
        before ``now_ns`` (all if None), after the samples held ahead of the clock that
        ``clock_ns`` passed; the transitions they complete.  A due sample follows the held
        commands published before it; a command with no due sample after it applies once
        the window passed since it and since the last sample came and none waits ahead of
        the clock (or, while a sample published before it waits for its partner, nothing
        came for :data:`PARTNER_WAIT_NS`), after the poses waiting, unpaired."""
        out: list[Transition] = []
        window = self._window.window_ns
        for held in self._ahead.due(clock_ns, window) if clock_ns is not None else []:
            held()
        while True:
            sample = self._window.due(now_ns)
            if sample is not None:
                out += self._assemble([sample])
                continue
            quiet = quiet_for(window, self._last_received_ns, now_ns) and not self._ahead
            published = self._assembler.newest_due(now_ns, window) if quiet else None
            front = self._window.front_source_ns
            if published is None or (front is not None and front < published):
                return out
            if front is None:
                if self._pairer.waits_before(published) and not quiet_for(PARTNER_WAIT_NS, self._last_received_ns, now_ns):
                    return out
                out += self._assemble(self._pairer.release(published))
            self.episodes_ended += self._assembler.apply_commands(published + 1)

    def flush(self) -> list[Transition]:
        """The streams ended: every sample and command waiting applied, then the poses still
        waiting for their action, unpaired; the transitions they complete."""
        for held in self._ahead.due(None, 0):
            held()
        return self.release(None) + self._assemble(self._pairer.flush())

    def _received(self, received_ns: int | None) -> None:
        if received_ns is not None:
            self._last_received_ns = received_ns

    @property
    def late_commands(self) -> int:
        """Episode commands that came after the first sample of an episode begun after them (no effect)."""
        return self._assembler.late_commands

    def _admitted(self, frame_id: str, stamp_ns: int, now_ns: int | None) -> bool:
        if frame_id != self.geometry.frame_id:
            self.rejected[WRONG_FRAME] += 1
            self.details[WRONG_FRAME] = f"frame_id {short_repr(frame_id)}, expected {self.geometry.frame_id!r}"
            return False
        if now_ns is not None and self.max_future_ns is not None and stamp_ns > now_ns + self.max_future_ns:
            self.rejected[IN_FUTURE] += 1
            return False
        return True

    def _assemble(self, samples: list[PairedSample]) -> list[Transition]:
        out = []
        for sample in samples:
            transition, ended = self._assembler.add(sample)
            self.episodes_ended += ended
            if transition is not None:
                out.append(transition)
        return out
