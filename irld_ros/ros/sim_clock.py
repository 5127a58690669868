"""The node's clock as the inputs compare stamps with it: with ``use_sim_time``, up to the newest /clock received.

With ``use_sim_time`` an rclpy node's clock moves when its executor runs the time
source's /clock callback (a best-effort, depth-1 reader in the node's default callback
group).  The input readers are in a group of their own, so after a pause (an update
holding the interpreter, a loaded machine) they may take samples published after a
/clock message the time source has not applied yet, and compare their stamps with a
clock seconds of bag time behind.  :func:`clock_now_ns` applies the /clock message
already queued in that reader first, so a sample is compared with a clock at least as
new as the last /clock published before it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def clock_now_ns(node: Any, take: Callable[[Any], tuple[Any, dict] | None]) -> int:
    """``node``'s clock (ns), after applying the /clock message queued in its time source's reader, if any.

    ``take(subscription)`` takes a queued message without waiting
    (:func:`irld_ros.ros.inputs.take_queued_message`).  rclpy has no public call for this:
    the time source is ``node._time_source`` and its reader ``_clock_sub`` (None without
    ``use_sim_time``); the message goes to its public ``clock_callback``.  Without them,
    this is the node's clock as it is.
    """
    source = getattr(node, "_time_source", None)
    sub = getattr(source, "_clock_sub", None)
    if sub is not None:
        newest = None
        while (taken := take(sub)) is not None:
            newest = taken[0]
        if newest is not None:
            source.clock_callback(newest)
    return node.get_clock().now().nanoseconds
