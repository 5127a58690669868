"""What the readers tell of lost samples (irld_ros.ros.loss), without DDS: sequence gaps per writer."""

from __future__ import annotations

from irld_ros.ros.loss import MAX_WRITERS, ReaderLoss, writer_gap


def test_one_writer_counts_every_missing_number():
    loss = ReaderLoss()
    gaps = [loss.taken("pose", {"publication_sequence_number": n}) for n in (1, 2, 5, 6, 10)]
    assert gaps == [0, 0, 2, 0, 3] and loss.sequence_gaps["pose"] == 5
    assert loss.taken("pose", {}) == 0, "no number: nothing can be told"


def test_interleaved_writers_are_told_apart_by_their_numbers():
    lasts: list[int] = []
    tracker = iter(range(5000, 6000))
    hostile = iter(range(1, 20_000))
    gaps = [writer_gap(lasts, next(tracker))]
    for i in range(6000):  # a flood from a second writer whose numbers overtake the first's
        gaps.append(writer_gap(lasts, next(hostile)))
        if i % 30 == 0:
            gaps.append(writer_gap(lasts, next(tracker)))
    assert sum(gaps) == 0
    next(tracker)  # one of the tracker's samples lost
    assert writer_gap(lasts, next(tracker)) == 1
    late = [5]
    assert writer_gap(late, 900) == 894, "a writer first seen above another's last reads once as that one's loss"


def test_a_new_writer_is_no_loss_and_the_writers_kept_are_bounded():
    lasts: list[int] = []
    for start in range(0, 100 * (MAX_WRITERS + 4), 100):
        assert writer_gap(lasts, 1000 - start) == 0  # each below every writer seen: a new one
    assert len(lasts) == MAX_WRITERS
