"""The node's health report (irld_ros.node.diagnostics): loss makes it WARN while it lasts."""

from __future__ import annotations

from irld_ros.node.diagnostics import OK, WARN, DiagnosticReport, LossWatch


def report(lost: int, level: str = OK) -> DiagnosticReport:
    return DiagnosticReport(level, "estimate from 10 accepted transitions", {"lost.pose.sequence_gaps": lost, "lost.action.middleware": 0})


def test_the_level_is_warn_while_samples_are_lost_and_ok_again_after():
    watch = LossWatch()
    assert watch.apply(report(0)).level == OK
    lossy = watch.apply(report(40))
    assert lossy.level == WARN and lossy.message.startswith("losing samples: 40 lost since the last status")
    assert watch.apply(report(40)).level == OK  # no new loss in this period
    assert watch.apply(report(41)).level == WARN


def test_a_worse_level_is_kept_and_a_first_report_with_old_losses_is_not_a_warning():
    watch = LossWatch()
    assert watch.apply(report(7)).level == OK  # losses counted before the first status: nothing new since
    assert watch.apply(report(9, level="ERROR")).level == "ERROR"


def test_a_report_already_warn_for_another_reason_says_samples_are_being_lost_too():
    watch = LossWatch()
    watch.apply(report(0, level=WARN))
    lossy = watch.apply(report(5, level=WARN))
    assert lossy.level == WARN and lossy.message.startswith("losing samples: 5 lost since the last status")
    assert not watch.apply(report(5, level=WARN)).message.startswith("losing samples")
