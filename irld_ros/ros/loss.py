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
  this is exact for one writer per topic; a sequence number at or below the previous
  one (another writer, a restarted one) starts counting afresh;
- ``queue.max_taken_at_once``: the most samples one executor wake-up found queued (a
  reader close to its depth, ``queue.depth.<topic>``, is about to lose samples).
"""

from __future__ import annotations

from collections import Counter

from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks


class ReaderLoss:
    """Counts of lost samples per input topic ("pose", "action")."""

    def __init__(self) -> None:
        self.middleware: Counter[str] = Counter()
        """Total lost samples the middleware reported, per topic."""
        self.sequence_gaps: Counter[str] = Counter()
        """Samples missing between consecutive publication sequence numbers, per topic."""
        self.max_taken_at_once = 0
        self._last_seq: dict[str, int] = {}

    def events(self, topic: str) -> SubscriptionEventCallbacks:
        """The event callbacks of ``topic``'s subscription (message lost)."""

        def lost(info: QoSMessageLostInfo) -> None:
            self.middleware[topic] = int(info.total_count)

        return SubscriptionEventCallbacks(message_lost=lost)

    def taken(self, topic: str, info: dict) -> None:
        """A sample of ``topic`` was taken with message info ``info``."""
        seq = info.get("publication_sequence_number")
        if not isinstance(seq, int) or seq <= 0:
            return
        last = self._last_seq.get(topic)
        if last is not None and seq > last + 1:
            self.sequence_gaps[topic] += seq - last - 1
        self._last_seq[topic] = seq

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
