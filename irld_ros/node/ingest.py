"""The estimator node's input side: admission, pairing, episodes, buffer and log.

:class:`Ingest` owns, for the map the node currently knows, everything between a
received pose or action and an accepted transition (s, a, s'):

1. admission (:meth:`Ingest.admit_pose`, :meth:`Ingest.admit_action`): the node is
   active, a map is known, the frame is the map's, the stamp is not more than
   ``max_future`` ahead of the node's clock, the values are finite and on the map (with
   the observation model, a pose just off a wrapping map is taken into it);
2. pairing of poses with actions by header stamp and episodes (explicit "start" / "end"
   commands, held until the first sample published after them, time gaps, impossible
   moves): the one rule of :mod:`irld_ros.core.pairing`, which the bag reader uses too;
3. the accepted transition: appended to the crash-safe log at once (one ``write``, so a
   SIGKILL loses none), then to the bounded buffer the updates fit.

Every refusal is counted in :attr:`Ingest.rejected` under a reason of
:mod:`irld_ros.interfaces`; every message in :attr:`Ingest.received`.  Stamps and
clocks are integer nanoseconds.  No rclpy: :mod:`irld_ros.ros.inputs` hands in plain
values taken from the messages.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

from .. import interfaces as I
from ..core.bounds import short_repr
from ..core.demos import Transitions
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap, successors
from ..core.pairing import UNOBSERVED, EpisodeAssembler, ObservedPose, PairedSample, PairingSettings, SamplePairer
from .buffers import TransitionBuffer, TransitionRecord
from .persistence import TransitionLog
from .settings import NodeSettings


class Ingest:
    """Received samples -> admitted, paired, in episodes -> accepted transitions.

    Args:
        settings: the node settings (pairing tolerance, bounds, gap, triggers, log sync).
        on_update_due: called when accepted data should trigger an update
            (``update_every`` new transitions, or an episode end with
            ``update_on_episode_end``).
    """

    def __init__(self, settings: NodeSettings, *, on_update_due: Callable[[], None]) -> None:
        self.settings = settings
        self.active = True
        """Input is accepted (a lifecycle node clears it while inactive)."""
        self.received: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.rejection_details: dict[str, str] = {}
        """Reason -> what the latest input refused for it had (the log line names it)."""
        self.tile_map: TileMap | None = None
        self.geometry: GridGeometry | None = None
        self.store: TransitionLog | None = None
        self.buffer = TransitionBuffer(settings.max_transitions, self.rejected)
        self.accepted = 0
        """Transitions accepted since the last reset (the next one's sequence number)."""
        self.new_since_update = 0
        """Buffered transitions newer than the current estimate."""
        self._pairer = SamplePairer(PairingSettings.of(settings), rejected=self.rejected)
        self._assembler: EpisodeAssembler | None = None
        self._log_records = 0
        self._last_sample_clock_ns = 0
        self._idle_reported = False
        self._on_update_due = on_update_due

    def configure(self, settings: NodeSettings) -> None:
        """New settings; they apply to the next message."""
        self.settings = settings
        self._pairer.configure(PairingSettings.of(settings))
        self.buffer.set_bound(settings.max_transitions)
        if self._assembler is not None:
            self._assembler.configure(PairingSettings.of(settings))
            self._assembler.check_moves = not settings.observation_model

    # ------------------------------------------------------------ state

    @property
    def episodes(self) -> int:
        """Episodes opened on this map."""
        return self._assembler.episodes_seen if self._assembler is not None else 0

    @property
    def pending(self) -> tuple[int, int]:
        """(poses, actions) waiting for their partner."""
        return self._pairer.pending

    @property
    def has_held_commands(self) -> bool:
        """Episode commands are held, waiting for the samples published after them."""
        return self._assembler is not None and self._assembler.held_commands > 0

    def switch_map(self, tile_map: TileMap, geometry: GridGeometry, store: TransitionLog, records: list[TransitionRecord]) -> None:
        """Take a new map with its opened log and the records restored from it."""
        if self.store is not None:
            self.store.close()
        self.tile_map, self.geometry, self.store = tile_map, geometry, store
        self._pairer.clear()
        self.buffer.clear()
        for r in records:
            self.buffer.append(r)
        self._log_records = len(records)
        self.accepted = records[-1].seq + 1 if records else 0
        next_episode = max((r.episode for r in records), default=-1) + 1
        self._assembler = EpisodeAssembler(
            successors(tile_map),
            PairingSettings.of(self.settings),
            rejected=self.rejected,
            next_episode=next_episode,
            check_moves=not self.settings.observation_model,
        )
        self.new_since_update = len(self.buffer)

    @property
    def task(self) -> int:
        """The task of the episodes that begin from now on (rule 5 of :mod:`irld_ros.core.pairing`)."""
        return self._assembler.task if self._assembler is not None else 0

    def set_task(self, task: int) -> None:
        """Set :attr:`task`."""
        if self._assembler is not None:
            self._assembler.task = int(task)

    def fitted_through(self, last_seq: int) -> None:
        """The current estimate used the transitions up to ``last_seq``."""
        self.new_since_update = sum(1 for r in self.buffer.records() if r.seq > last_seq)

    def transitions(self) -> Transitions:
        """The buffer as core :class:`Transitions`, weighted by ``forgetting_factor``."""
        return self.buffer.transitions(forgetting_factor=self.settings.forgetting_factor)

    def reset(self) -> int:
        """Drop every transition (buffer and log) and start a new episode; how many were buffered."""
        n = len(self.buffer)
        self.buffer.clear()
        self._pairer.clear()
        if self._assembler is not None:
            self._assembler.restart()
        if self.store is not None:
            self.store.rewrite([])
        self.accepted = self._log_records = self.new_since_update = 0
        return n

    def sync_log(self) -> None:
        """fsync the transition log."""
        if self.store is not None:
            self.store.sync()

    def close(self) -> None:
        """fsync and close the transition log."""
        if self.store is not None:
            self.store.close()

    # ------------------------------------------------------------ admission

    def _admit(self, frame_id: str, stamp_ns: int, now_ns: int) -> bool:
        """Checks common to poses and actions; counts the reason of a refusal."""
        if not self.active:
            self.rejected[I.INACTIVE] += 1
            return False
        if self.geometry is None:
            self.rejected[I.NO_MAP] += 1
            return False
        if frame_id != self.geometry.frame_id:
            self.rejected[I.WRONG_FRAME] += 1
            self.rejection_details[I.WRONG_FRAME] = f"frame_id {short_repr(frame_id)}, expected {self.geometry.frame_id!r}"
            return False
        if stamp_ns > now_ns + int(self.settings.max_future * 1e9):
            self.rejected[I.IN_FUTURE] += 1
            return False
        return True

    def admit_pose(self, frame_id: str, stamp_ns: int, point: tuple[float, float] | None, *, now_ns: int) -> int | None:
        """The state of an admitted pose at map-frame ``point`` (None: not finite); None if refused."""
        self.received["pose"] += 1
        if not self._admit(frame_id, stamp_ns, now_ns):
            return None
        assert self.geometry is not None and self.tile_map is not None
        if point is None:
            self.rejected[I.POSE_NOT_FINITE] += 1
            return None
        cell = self.geometry.cell_of(*point, wrap=self.settings.observation_model and self.tile_map.wrap)
        if cell is None:
            self.rejected[I.POSE_OFF_MAP] += 1
            return None
        return self.tile_map.state_of(*cell)

    def admit_action(self, frame_id: str, stamp_ns: int, action: int | None, *, now_ns: int) -> int | None:
        """An admitted action index (``action`` None: not finite); None if refused."""
        self.received["action"] += 1
        if not self._admit(frame_id, stamp_ns, now_ns):
            return None
        if action is None:
            self.rejected[I.ACTION_NOT_FINITE] += 1
            return None
        return action

    # ------------------------------------------------------------ pairing and episodes

    def pair_pose(
        self, stamp_ns: int, state: int, source_ns: int, *, pose: ObservedPose | None = None, now_ns: int | None = None
    ) -> PairedSample | None:
        """An admitted pose (its observed ``pose`` kept with its transitions); the paired sample (with ``pose_only``
        the pose's own sample) if its action is already here.  Poses that lost their action are added here, first."""
        return self._newest(self._pairer.add_pose(stamp_ns, state, source_ns, pose), now_ns)

    def pair_action(self, stamp_ns: int, action: int, source_ns: int, *, now_ns: int | None = None) -> PairedSample | None:
        """An admitted action; the paired sample if its pose is already here (poses that lost
        their action added here, first)."""
        return self._newest(self._pairer.add_action(stamp_ns, action, source_ns), now_ns)

    def _newest(self, samples: list[PairedSample], now_ns: int | None) -> PairedSample | None:
        paired = bool(samples) and (samples[-1].action != UNOBSERVED or self.settings.pose_only)
        for sample in samples[:-1] if paired else samples:
            self.add_sample(sample, now_ns=self._last_sample_clock_ns if now_ns is None else now_ns)
        return samples[-1] if paired else None

    def hold_command(self, text: str, source_ns: int) -> bool:
        """An episode command published at ``source_ns``; True if held (it applies later)."""
        self.received["episode"] += 1
        if not self.active or self._assembler is None:
            self.rejected[I.INACTIVE if not self.active else I.NO_MAP] += 1
            return False
        return self._assembler.command(text, source_ns)

    def apply_held_commands(self, before_source_ns: int | None = None) -> None:
        """Apply held episode commands published before ``before_source_ns`` (all if None)."""
        assert self._assembler is not None
        newest = self._assembler.newest_held(before_source_ns)
        if newest is not None:  # poses published before the command no longer wait for their action
            for sample in self._pairer.release(newest):
                self.add_sample(sample, now_ns=self._last_sample_clock_ns)
        if self._assembler.apply_commands(before_source_ns):
            self._episode_ended()

    def end_episode_after_gap(self, now_ns: int) -> None:
        """An episode that got no sample for longer than ``episode_gap`` (node clock) has ended
        as far as the update trigger goes (once per pause).  The episode itself is left to the
        stamps, as in the bag reader: the next sample continues it if stamped within
        ``episode_gap`` of the last one (it was only late on its way), else opens a new one."""
        if self._assembler is None or not self.active or self._idle_reported:
            return
        if self._assembler.in_episode and now_ns - self._last_sample_clock_ns > int(self.settings.episode_gap * 1e9):
            self._idle_reported = True
            self._episode_ended()

    def add_sample(self, sample: PairedSample, *, now_ns: int) -> TransitionRecord | None:
        """A paired sample: held commands published before it apply first; the accepted transition, if any.

        The transition is written to the log before it enters the buffer, so whatever an
        update may use is already on disk.
        """
        assert self._assembler is not None and self.store is not None
        self._last_sample_clock_ns, self._idle_reported = now_ns, False
        tr, ended = self._assembler.add(sample)
        if ended:
            self._episode_ended()
        if tr is None:
            return None
        record = TransitionRecord(self.accepted, *tr)
        self.accepted += 1
        self.store.append([record])
        if self.settings.log_sync_period == 0:
            self.store.sync()
        self._log_records += 1
        self.buffer.append(record)
        self.new_since_update += 1
        if self._log_records > 2 * self.settings.max_transitions:
            self.store.rewrite(self.buffer.records())
            self._log_records = len(self.buffer)
        self.check_count_trigger()
        return record

    # ------------------------------------------------------------ update triggers

    def check_count_trigger(self) -> None:
        """Update due after ``update_every`` new transitions."""
        n = self.settings.update_every
        if n > 0 and self.new_since_update >= n:
            self._on_update_due()

    def _episode_ended(self) -> None:
        if self.settings.update_on_episode_end and self.new_since_update > 0:
            self._on_update_due()
