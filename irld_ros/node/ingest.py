"""The estimator node's input side: admission, pairing, episodes, buffer and log.

:class:`Ingest` owns, for the map the node currently knows, everything between a
received pose or action and an accepted transition (s, a, s'):

1. the node's own admission: the node is active and a map is known;
2. the stream of :class:`~irld_ros.node.stream.SampleStream`: admission of a sample
   (frame, stamp, finite values, on the map), pairing of poses with actions by header
   stamp, episodes (explicit "start" / "end" commands, held until the first sample
   published after them, time gaps, impossible moves, lost samples) and tasks -- the very
   stream the bag reader feeds -- with every sample and command waiting ``reorder_window``
   after it was received, so both are applied in publication order;
3. the accepted transition: appended to the crash-safe log at once (one ``write``, so a
   SIGKILL loses none), then to the bounded buffer the updates fit.

Every refusal is counted in :attr:`Ingest.rejected` under a reason of
:mod:`irld_ros.interfaces`; every message in :attr:`Ingest.received`.  Stamps and
clocks are integer nanoseconds.  No rclpy: :mod:`irld_ros.ros.inputs` hands in plain
values taken from the messages, one call per message.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence

from .. import interfaces as I
from ..core.demos import Transitions
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..core.pairing import PairingSettings, Transition
from .buffers import TransitionBuffer, TransitionRecord
from .persistence import TransitionLog, logged_records
from .settings import NodeSettings
from .stream import SampleStream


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
        self.tile_map: TileMap | None = None
        self.geometry: GridGeometry | None = None
        self.store: TransitionLog | None = None
        self.buffer = TransitionBuffer(settings.max_transitions, self.rejected)
        self.accepted = 0
        """Transitions accepted since the last reset (the next one's sequence number)."""
        self.new_since_update = 0
        """Buffered transitions newer than the current estimate."""
        self._stream: SampleStream | None = None
        self._episodes_ended = 0
        self._last_sample_clock_ns = 0
        self._idle_reported = False
        self._on_update_due = on_update_due
        self.monotonic_ns: Callable[[], int] = time.monotonic_ns
        """When a message is received (the reorder window's clock)."""

    def configure(self, settings: NodeSettings) -> None:
        """New settings; they apply to the next message."""
        grows = settings.max_transitions > self.buffer.bound
        self.settings = settings
        self.buffer.set_bound(settings.max_transitions)
        if grows and self.store is not None:  # the bound only ever limited memory: older transitions come back from the log
            self._refill_buffer()
        if self._stream is not None:
            self._stream.configure(PairingSettings.of(settings), **_stream_options(settings))

    def _refill_buffer(self) -> None:
        """The newest ``max_transitions`` of the log's records and the buffered ones (the log
        keeps every accepted transition; the buffer bounds only what is held in memory)."""
        assert self.store is not None
        newest = self.buffer.records()
        first_buffered = newest[0].seq if newest else self.accepted
        older = [r for r in logged_records(self.store.path) if r.seq < first_buffered]
        self.buffer.clear()
        for r in older[-self.settings.max_transitions :] + newest:
            self.buffer.append(r)
        self.new_since_update = len(self.buffer)

    # ------------------------------------------------------------ state

    @property
    def episodes(self) -> int:
        """Episodes opened on this map."""
        return self._stream.episodes_seen if self._stream is not None else 0

    @property
    def pending(self) -> tuple[int, int]:
        """(poses, actions) waiting for their partner."""
        return self._stream.pending if self._stream is not None else (0, 0)

    @property
    def held_commands(self) -> int:
        """Episode commands held, waiting for the samples published after them."""
        return self._stream.held_commands if self._stream is not None else 0

    @property
    def late_commands(self) -> int:
        """Episode commands that came after the first sample of an episode begun after them (no effect)."""
        return self._stream.late_commands if self._stream is not None else 0

    @property
    def waiting(self) -> int:
        """Paired samples in the reorder window."""
        return self._stream.waiting if self._stream is not None else 0

    @property
    def rejection_details(self) -> dict[str, str]:
        """Reason -> what the latest input refused for it had (the log line names it)."""
        return self._stream.details if self._stream is not None else {}

    def switch_map(self, tile_map: TileMap, geometry: GridGeometry, store: TransitionLog, records: list[TransitionRecord]) -> None:
        """Take a new map with its opened log and the records restored from it."""
        if self.store is not None:
            self.store.close()
        self.tile_map, self.geometry, self.store = tile_map, geometry, store
        self.buffer.clear()
        for r in records:
            self.buffer.append(r)
        self.accepted = records[-1].seq + 1 if records else 0
        next_episode = max((r.episode for r in records), default=-1) + 1
        self._episodes_ended = 0
        self._stream = SampleStream(
            tile_map,
            geometry,
            PairingSettings.of(self.settings),
            rejected=self.rejected,
            next_episode=next_episode,
            **_stream_options(self.settings),
        )
        self.new_since_update = len(self.buffer)

    @property
    def task(self) -> int:
        """The task of the episodes that begin from now on (rule 5 of :mod:`irld_ros.core.pairing`)."""
        return self._stream.task if self._stream is not None else 0

    def set_task(self, task: int) -> None:
        """Set :attr:`task`."""
        if self._stream is not None:
            self._stream.task = int(task)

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
        if self._stream is not None:
            self._stream.restart()
        if self.store is not None:
            self.store.rewrite([])
        self.accepted = self.new_since_update = 0
        return n

    def sync_log(self) -> None:
        """fsync the transition log."""
        if self.store is not None:
            self.store.sync()

    def close(self) -> None:
        """fsync and close the transition log."""
        if self.store is not None:
            self.store.close()

    # ------------------------------------------------------------ messages

    def take_pose(
        self, frame_id: str, stamp_ns: int, values: Sequence[float], source_ns: int, *, now_ns: int, after_loss: bool = False
    ) -> None:
        """A pose message's header and its float64 (:meth:`SampleStream.pose`), published at
        ``source_ns`` (``after_loss``: a pose published before it was lost)."""
        self.received["pose"] += 1
        if self._node_admits():
            assert self._stream is not None
            self._last_sample_clock_ns, self._idle_reported = now_ns, False
            received = self.monotonic_ns()
            self._accept(
                self._stream.pose(frame_id, stamp_ns, values, source_ns, now_ns=now_ns, received_ns=received, after_loss=after_loss)
            )

    def take_action(self, frame_id: str, stamp_ns: int, values: Sequence[float], source_ns: int, *, now_ns: int) -> None:
        """An action message's header and its :data:`~irld_ros.node.stream.TWIST_VALUES` float64, published at ``source_ns``."""
        self.received["action"] += 1
        if self._node_admits():
            assert self._stream is not None
            self._last_sample_clock_ns, self._idle_reported = now_ns, False
            self._accept(self._stream.action(frame_id, stamp_ns, values, source_ns, now_ns=now_ns, received_ns=self.monotonic_ns()))

    def reject_malformed(self, kind: str) -> None:
        """A ``kind`` ("pose", "action") message whose bytes are no message of its type: counted, dropped."""
        self.received[kind] += 1
        self.rejected[I.MALFORMED] += 1

    def hold_command(self, text: str, source_ns: int) -> bool:
        """An episode command published at ``source_ns``; True if held (it applies later)."""
        self.received["episode"] += 1
        if not self._node_admits():
            return False
        assert self._stream is not None
        return self._stream.hold_command(text, source_ns, self.monotonic_ns())

    def release_due(self, clock_ns: int | None = None) -> None:
        """Apply the samples and episode commands whose reorder window has passed, and the
        samples stamped ahead of the node's clock (``clock_ns``) that it has passed (:meth:`SampleStream.release`)."""
        if self._stream is not None and self.active:
            self._accept(self._stream.release(self.monotonic_ns(), clock_ns=clock_ns))

    def _node_admits(self) -> bool:
        """The node takes input: it is active and knows a map (else counted)."""
        if not self.active or self._stream is None:
            self.rejected[I.INACTIVE if not self.active else I.NO_MAP] += 1
            return False
        return True

    def end_episode_after_gap(self, now_ns: int) -> None:
        """An episode that got no sample for longer than ``episode_gap`` (node clock) has ended
        as far as the update trigger goes (once per pause).  The episode itself is left to the
        stamps, as in the bag reader: the next sample continues it if stamped within
        ``episode_gap`` of the last one (it was only late on its way), else opens a new one."""
        if self._stream is None or not self.active or self._idle_reported:
            return
        if self._stream.in_episode and now_ns - self._last_sample_clock_ns > int(self.settings.episode_gap * 1e9):
            self._idle_reported = True
            self._episode_ended()

    def _accept(self, transitions: list[Transition]) -> None:
        """Transitions the stream formed (and the episodes it ended): each logged, then buffered.

        The transition is written to the log before it enters the buffer, so whatever an
        update may use is already on disk.
        """
        assert self._stream is not None and self.store is not None
        for tr in transitions:
            record = TransitionRecord(self.accepted, *tr)
            self.accepted += 1
            self.store.append([record])
            if self.settings.log_sync_period == 0:
                self.store.sync()
            self.buffer.append(record)
            self.new_since_update += 1
            self.check_count_trigger()
        if self._stream.episodes_ended > self._episodes_ended:
            self._episodes_ended = self._stream.episodes_ended
            self._episode_ended()

    # ------------------------------------------------------------ update triggers

    def check_count_trigger(self) -> None:
        """Update due after ``update_every`` new transitions."""
        n = self.settings.update_every
        if n > 0 and self.new_since_update >= n:
            self._on_update_due()

    def _episode_ended(self) -> None:
        if self.settings.update_on_episode_end and self.new_since_update > 0:
            self._on_update_due()


def _stream_options(settings: NodeSettings) -> dict:
    """The node settings' options of its :class:`~irld_ros.node.stream.SampleStream`."""
    return {
        "observation_model": settings.observation_model,
        "max_future_ns": int(settings.max_future * 1e9),
        "reorder_window_ns": int(settings.reorder_window * 1e9),
    }
