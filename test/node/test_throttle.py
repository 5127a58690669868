"""Throttled log lines of rejected inputs (irld_ros.node.throttle)."""

from __future__ import annotations

from collections import Counter

import pytest

from irld_ros import interfaces as I
from irld_ros.node.throttle import RejectionLog


def test_the_first_rejection_of_a_reason_is_logged_at_once_with_its_meaning():
    log = RejectionLog(period_s=5.0)
    line = log.line(I.POSE_OFF_MAP, 1, now=100.0)
    assert line is not None and I.REJECTION_REASONS[I.POSE_OFF_MAP] in line and "pose_off_map" in line and "1 in all" in line


def test_further_rejections_make_one_line_per_period_with_the_counts():
    log = RejectionLog(period_s=5.0)
    lines = [log.line(I.WRONG_FRAME, n, now=0.125 * n) for n in range(1, 101)]  # 8 rejections a second for 12.5 s
    logged = {n: text for n, text in enumerate(lines, start=1) if text is not None}
    assert sorted(logged) == [1, 41, 81]
    assert "rejected 40 more inputs in 5 s" in logged[41] and "(wrong_frame_id, 41 in all)" in logged[41]


def test_each_reason_has_its_own_period():
    log = RejectionLog(period_s=5.0)
    assert log.line(I.WRONG_FRAME, 1, now=0.0) is not None
    assert log.line(I.IN_FUTURE, 1, now=1.0) is not None  # another reason: logged at once
    assert log.line(I.WRONG_FRAME, 2, now=2.0) is None
    assert log.line(I.WRONG_FRAME, 3, now=5.0) == (
        f"rejected 2 more inputs in 5 s: {I.REJECTION_REASONS[I.WRONG_FRAME]} (wrong_frame_id, 3 in all)"
    )


@pytest.mark.parametrize("reason", sorted(I.REJECTION_REASONS))
def test_every_reason_has_a_line(reason):
    line = RejectionLog().line(reason, 7, now=0.0)
    assert line is not None and I.REJECTION_REASONS[reason] in line and "7 in all" in line


def test_polled_counts_are_logged_once_per_period_and_none_are_left_out():
    log = RejectionLog(period_s=5.0)
    counts: Counter[str] = Counter()
    counts[I.WRONG_FRAME] += 3
    assert len(log.lines(counts, now=0.0)) == 1
    counts[I.WRONG_FRAME] += 4
    counts[I.NO_MAP] += 1
    assert log.lines(counts, now=1.0) == [
        f"rejected an input: {I.REJECTION_REASONS[I.NO_MAP]} (no_map_yet, 1 in all;"
        " /diagnostics counts rejected.no_map_yet, logged at most every 5 s)"
    ]  # a new reason at once; wrong_frame_id waits for its period
    assert log.lines(counts, now=4.9) == []
    assert log.lines(counts, now=5.0) == [
        f"rejected 4 more inputs in 5 s: {I.REJECTION_REASONS[I.WRONG_FRAME]} (wrong_frame_id, 7 in all)"
    ]  # reported after the period although no more came
    assert log.lines(counts, now=60.0) == []  # nothing new
