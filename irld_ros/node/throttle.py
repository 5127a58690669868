"""Throttled log lines of rejected inputs: one line per reason per period, with the counts.

Every rejection is counted (``rejected.<reason>`` in /diagnostics); a person reading the
log also needs to see them, but a tracker at 30 Hz in the wrong frame must not write 30
lines a second.  As nav2 and robot_localization do (``RCLCPP_WARN_THROTTLE``), the first
rejection of a reason is logged at once and then at most one line per ``period`` seconds
per reason, saying how many arrived since the last line and in all.  This module does not
import rclpy; the node calls :meth:`RejectionLog.line` where it counts a rejection.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from ..interfaces import REJECTION_REASONS

DEFAULT_PERIOD_S = 5.0
"""Seconds between two log lines of the same rejection reason."""


@dataclass
class RejectionLog:
    """When to log a rejection reason again, and the line to log.

    Attributes:
        period_s: least time between two lines of one reason [s].
        last_logged: reason -> time of its last line [s, any monotonic clock].
        logged_count: reason -> total count at its last line.
    """

    period_s: float = DEFAULT_PERIOD_S
    last_logged: dict[str, float] = field(default_factory=dict)
    logged_count: dict[str, int] = field(default_factory=dict)

    def line(self, reason: str, count: int, now: float) -> str | None:
        """The line to log for one more rejection of ``reason`` (its total now ``count``), or None.

        Args:
            reason: a key of :data:`irld_ros.interfaces.REJECTION_REASONS`.
            count: how many inputs were rejected for ``reason`` so far, this one included.
            now: the current time [s] on a monotonic clock.
        """
        last = self.last_logged.get(reason)
        if last is not None and now - last < self.period_s:
            return None
        new = count - self.logged_count.get(reason, 0)
        self.last_logged[reason], self.logged_count[reason] = now, count
        what = REJECTION_REASONS.get(reason, reason)
        if last is None:
            return f"rejected an input: {what} ({reason}, {count} in all; /diagnostics counts rejected.{reason}, logged at most every {self.period_s:g} s)"
        return f"rejected {new} more input{'s' if new != 1 else ''} in {now - last:.0f} s: {what} ({reason}, {count} in all)"


class CountingRejections(Counter):
    """The node's rejection counter (reason -> count) that reports every increase.

    A :class:`collections.Counter` whose ``counter[reason] += n`` also calls
    ``on_rejected(reason, new_count)``; the pairing, episode and buffer objects count into
    it as into any Counter.
    """

    def __init__(self, on_rejected: Callable[[str, int], None]) -> None:
        super().__init__()
        self._on_rejected = on_rejected

    def __setitem__(self, reason: str, count: int) -> None:
        increased = count > self.get(reason, 0)
        super().__setitem__(reason, count)
        if increased:
            self._on_rejected(reason, count)

    def copy(self) -> Counter[str]:
        """A plain Counter of the counts (no reporting)."""
        return Counter(self)
