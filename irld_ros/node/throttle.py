"""Throttled log lines of rejected inputs: one line per reason per period, with the counts.

Every rejection is counted (``rejected.<reason>`` in /diagnostics); a person reading the
log also needs to see them, but a tracker at 30 Hz in the wrong frame must not write 30
lines a second.  As nav2 and robot_localization do (``RCLCPP_WARN_THROTTLE``), the first
rejection of a reason is logged at once and then at most one line per ``period`` seconds
per reason, saying how many arrived since the last line and in all.  This module does not
import rclpy; the node passes its rejection counter to :meth:`RejectionLog.lines` on its
periodic tick and logs what comes back.
"""

from __future__ import annotations

from collections.abc import Mapping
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

    def lines(self, counts: Mapping[str, int], now: float, details: Mapping[str, str] | None = None) -> list[str]:
        """The lines to log now for the rejection counts ``counts`` (reason -> count so far).

        Called periodically (the node's tick) with its counter: every reason whose count
        grew since its last line gets :meth:`line`, so rejections that arrived within a
        period are reported once it is over, even when no more come.  ``details`` (reason
        -> what the latest rejected input had, e.g. its frame and the expected one) are
        added to their reason's line.
        """
        out = []
        for reason, count in counts.items():
            if count > self.logged_count.get(reason, 0):
                text = self.line(reason, count, now, (details or {}).get(reason, ""))
                if text is not None:
                    out.append(text)
        return out

    def line(self, reason: str, count: int, now: float, detail: str = "") -> str | None:
        """The line to log for one more rejection of ``reason`` (its total now ``count``), or None.

        Args:
            reason: a key of :data:`irld_ros.interfaces.REJECTION_REASONS`.
            count: how many inputs were rejected for ``reason`` so far, this one included.
            now: the current time [s] on a monotonic clock.
            detail: what the latest rejected input had ('' = nothing to add).
        """
        last = self.last_logged.get(reason)
        if last is not None and now - last < self.period_s:
            return None
        new = count - self.logged_count.get(reason, 0)
        self.last_logged[reason], self.logged_count[reason] = now, count
        what = REJECTION_REASONS.get(reason, reason) + (f" (the latest: {detail})" if detail else "")
        if last is None:
            return f"rejected an input: {what} ({reason}, {count} in all; /diagnostics counts rejected.{reason}, logged at most every {self.period_s:g} s)"
        return f"rejected {new} more input{'s' if new != 1 else ''} in {now - last:.0f} s: {what} ({reason}, {count} in all)"
