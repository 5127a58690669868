"""What the node's pose and action readers can tell of samples lost before the node took them.

Three signs, each in the diagnostics (``docs/node.md``):

- ``lost.<topic>.middleware``: the rmw "message lost" event (rclpy
  ``SubscriptionEventCallbacks(message_lost=...)``, ``QoSMessageLostInfo.total_count``).
  rmw_fastrtps_cpp (Jazzy) offers the event, but Fast DDS raises it only for samples that
  never reached the reader (gaps it sees in a writer's sequence numbers); a sample
  replaced in a full ``keep_last`` reader history, the usual loss of a reader that is
  not taken fast enough, is not reported by it;
- ``lost.<topic>.sequence_gaps``: gaps in the ``publication_sequence_number`` of the
  samples taken, which counts both kinds.  The message info carries no writer id, so
  writers are told apart by their numbers (:func:`writer_gap`): exact for one writer per
  topic, and for several as long as each one's next number is one above its last;
- ``queue.max_taken_at_once``: the most samples one executor wake-up found queued (a
  reader close to its depth, ``queue.depth.<topic>``, is about to lose samples).
"""

from __future__ import annotations

from collections import Counter

from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks

MAX_WRITERS = 16
"""Writers per topic whose last sequence numbers are kept (the least recently seen is forgotten)."""


def writer_gap(lasts: list[int], seq: int) -> int:
    """Samples lost just before the one numbered ``seq``, given the last numbers of the
    writers seen (``lasts``, most recent last; updated).

    The sample continues the writer whose last number is ``seq - 1`` (no loss), else the
    one whose last number is the largest below ``seq`` (the numbers between were lost),
    else it is a writer not seen before (a new or restarted one: no loss known).  A writer
    first seen with numbers above another's last reads once as that one's loss (an episode
    ended early, never one joined).
    """
    below = [i for i, last in enumerate(lasts) if last < seq]
    exact = [i for i in below if lasts[i] == seq - 1]
    gap = 0
    if exact or below:
        i = exact[0] if exact else max(below, key=lasts.__getitem__)
        gap = seq - lasts.pop(i) - 1
    lasts.append(seq)
    del lasts[:-MAX_WRITERS]
    return gap


class ReaderLoss:
    """Counts of lost samples per input topic ("pose", "action")."""

    def __init__(self) -> None:
        self.middleware: Counter[str] = Counter()
        """Total lost samples the middleware reported, per topic."""
        self.sequence_gaps: Counter[str] = Counter()
        """Samples missing between consecutive publication sequence numbers, per topic."""
        self.max_taken_at_once = 0
        self._writers: dict[str, list[int]] = {}

    def events(self, topic: str) -> SubscriptionEventCallbacks:
        """The event callbacks of ``topic``'s subscription (message lost)."""

        def lost(info: QoSMessageLostInfo) -> None:
            self.middleware[topic] = int(info.total_count)

        return SubscriptionEventCallbacks(message_lost=lost)

    def taken(self, topic: str, info: dict) -> int:
        """A sample of ``topic`` was taken with message info ``info``; how many samples of its
        writer were lost just before it (0 where that cannot be told)."""
        seq = info.get("publication_sequence_number")
        if not isinstance(seq, int) or seq <= 0:
            return 0
        gap = writer_gap(self._writers.setdefault(topic, []), seq)
        self.sequence_gaps[topic] += gap
        return gap

    def drained(self, taken: int) -> None:
        """One executor wake-up handled ``taken`` samples."""
        self.max_taken_at_once = max(self.max_taken_at_once, taken)

    def values(self, depths: dict[str, str]) -> dict[str, object]:
        """The diagnostics keys: ``lost.<topic>.{middleware,sequence_gaps}``, ``queue.*``."""
        out: dict[str, object] = {}
        for topic in ("pose", "action"):
            out[f"lost.{topic}.middleware"] = self.middleware[topic]
            out[f"lost.{topic}.sequence_gaps"] = self.sequence_gaps[topic]
        out |= {f"queue.depth.{topic}": depth for topic, depth in depths.items()}
        out["queue.max_taken_at_once"] = self.max_taken_at_once
        return out
