"""The node's input side without DDS: admission, pairing, episodes, buffer, log, triggers.

Each test builds an :class:`Ingest` on the designed 7 x 7 map with a real transition log
in ``tmp_path`` and feeds it the plain values the ROS callbacks take from messages.
"""

from __future__ import annotations

import math

from irld_ros import interfaces as I
from irld_ros.core.geometry import GridGeometry, velocity_of_action
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.ingest import Ingest
from irld_ros.node.persistence import TransitionLog, decode_records, map_fingerprint
from irld_ros.node.settings import NodeSettings
from irld_ros.node.stream import PARTNER_WAIT_NS
from irld_ros.node.throttle import RejectionLog

MS = 1_000_000
NOW = 1_000_000 * 1_000_000_000  # the node's clock (ns)
RIGHT, STAY = 1, 4
ROW0 = [(0, c) for c in range(7)]  # land cells of the top row, left to right
TILE_MAP = designed_map()
GEOMETRY = GridGeometry(7, 7)


class Feed:
    """An Ingest on the designed map, its log in ``directory``, and the update requests it made."""

    def __init__(self, directory, **settings) -> None:
        self.directory = directory
        self.due = 0
        settings.setdefault("reorder_window", 0.0)  # applied as received; the window's own tests set it
        self.ingest = Ingest(NodeSettings().with_updates(**settings), on_update_due=self._due)
        self.clock_ns = 0
        self.ingest.monotonic_ns = lambda: self.clock_ns  # when each message is received
        self.open_map()

    def _due(self) -> None:
        self.due += 1

    def open_map(self) -> None:
        store = TransitionLog(self.directory, map_fingerprint(TILE_MAP))
        self.ingest.switch_map(TILE_MAP, GEOMETRY, store, store.open())

    def pose(self, cell: tuple[int, int], stamp_ns: int, source_ns: int = 0) -> None:
        self.ingest.take_pose("map", stamp_ns, pose_values(GEOMETRY.cell_center(*cell)), source_ns, now_ns=NOW)

    def action(self, action: int, stamp_ns: int, source_ns: int = 0) -> None:
        self.ingest.take_action("map", stamp_ns, twist_values(action), source_ns, now_ns=NOW)

    def walk(self, cells, *, t0_ns: int = NOW - 10**9, dt_ns: int = 10 * MS, source0: int = 1) -> list[int]:
        """Poses along ``cells`` moving right, each paired with its action; the source stamps used."""
        sources = []
        for i, cell in enumerate(cells):
            t, src = t0_ns + i * dt_ns, source0 + 2 * i
            self.pose(cell, t, src)
            self.action(RIGHT, t, src + 1)
            sources.append(src)
        return sources

    def log(self) -> list:
        return decode_records((self.directory / "transitions.log").read_bytes())[0]


def pose_values(point: tuple[float, float] | None) -> tuple[float, ...]:
    """A pose message's float64 at map-frame ``point`` (None: NaN)."""
    x, y = point if point is not None else (math.nan, math.nan)
    return (x, y, 0.0, 0.0, 0.0, 0.0, 1.0)


def twist_values(action: int | None) -> tuple[float, ...]:
    """A twist message's float64 of ``action`` at 1 m/s (None: NaN)."""
    vx, vy = velocity_of_action(action, speed=1.0) if action is not None else (math.nan, 0.0)
    return (vx, vy, 0.0, 0.0, 0.0, 0.0)


def test_admission_refuses_with_the_reason_in_check_order(tmp_path):
    ing = Ingest(NodeSettings(), on_update_due=lambda: None)
    ing.take_pose("map", NOW, pose_values((0.5, 0.5)), 0, now_ns=NOW)  # before any map
    assert ing.rejected == {I.NO_MAP: 1}
    feed = Feed(tmp_path, max_future=1.0, estimate_pose_noise=False)  # on the wrapping map the observation model wraps a pose in
    ing = feed.ingest
    cases = [
        (("odom", NOW, (0.5, 0.5)), I.WRONG_FRAME),
        (("map", NOW + 2 * 10**9, (0.5, 0.5)), I.IN_FUTURE),
        (("map", NOW, None), I.POSE_NOT_FINITE),
        (("map", NOW, (-1.0, 0.5)), I.POSE_OFF_MAP),
        (("map", NOW, (0.5, 99.0)), I.POSE_OFF_MAP),
        (("odom", NOW, None), I.WRONG_FRAME),  # the frame is checked before the values
    ]
    for (frame, stamp, point), reason in cases:
        before = ing.rejected[reason]
        ing.take_pose(frame, stamp, pose_values(point), 0, now_ns=NOW)
        assert ing.rejected[reason] == before + 1, reason
    ing.take_action("map", NOW, twist_values(None), 0, now_ns=NOW)
    assert ing.rejected[I.ACTION_NOT_FINITE] == 1
    ing.take_pose("map", NOW + 10**9, pose_values(GEOMETRY.cell_center(0, 3)), 1, now_ns=NOW)  # at max_future: admitted
    ing.take_action("map", NOW + 10**9, twist_values(STAY), 2, now_ns=NOW)
    assert ing.pending == (0, 0) and sum(ing.rejected.values()) == len(cases) + 1  # the pair at max_future was admitted
    ing.active = False
    ing.take_pose("odom", NOW, pose_values(None), 3, now_ns=NOW)  # inactive comes first
    ing.take_action("map", NOW, twist_values(STAY), 4, now_ns=NOW)
    assert not ing.hold_command("start", 0)
    assert ing.rejected[I.INACTIVE] == 3
    assert ing.received == {"pose": len(cases) + 2, "action": 3, "episode": 1}


def test_paired_samples_become_logged_and_buffered_transitions(tmp_path):
    feed = Feed(tmp_path, update_on_episode_end=False)
    feed.walk(ROW0[:4])
    ing = feed.ingest
    s = [TILE_MAP.state_of(*c) for c in ROW0[:4]]
    records = ing.buffer.records()
    assert [(r.seq, r.s, r.a, r.s_next) for r in records] == [(i, s[i], RIGHT, s[i + 1]) for i in range(3)]
    assert len({r.episode for r in records}) == 1 and ing.episodes == 1
    assert records[-1].stamp_ns == NOW - 10**9 + 3 * 10 * MS
    assert repr(feed.log()) == repr(records), "every accepted transition is in the log at once"  # repr: NaN stds compare equal
    assert ing.accepted == ing.new_since_update == 3 and ing.pending == (0, 0)
    assert feed.due == 0
    data = ing.transitions()
    assert data.s.tolist() == s[:3] and data.s_next.tolist() == s[1:]


def test_an_impossible_move_splits_the_episode(tmp_path):
    feed = Feed(tmp_path, update_on_episode_end=False, estimate_pose_noise=False)
    feed.walk([(0, 0), (0, 1), (0, 4), (0, 5)])  # (0, 1) -> (0, 4) is no single move
    ing = feed.ingest
    assert ing.rejected[I.IMPOSSIBLE_MOVE] == 1
    assert [r.episode for r in ing.buffer.records()] == [0, 1] and ing.episodes == 2


def test_by_default_an_impossible_move_stays_in_the_episode_as_evidence_of_pose_noise(tmp_path):
    feed = Feed(tmp_path, update_on_episode_end=False)
    feed.walk([(0, 0), (0, 1), (0, 4), (0, 5)])
    assert [r.episode for r in feed.ingest.buffer.records()] == [0, 0, 0] and feed.ingest.episodes == 1


def test_a_held_end_applies_before_the_first_sample_published_after_it(tmp_path):
    feed = Feed(tmp_path)
    ing = feed.ingest
    feed.walk(ROW0[:3], source0=10)  # samples published at source stamps 10, 12, 14
    assert ing.hold_command("  END ", 15) and ing.held_commands
    assert feed.due == 0, "held, not applied yet"
    feed.walk(ROW0[3:6], t0_ns=NOW - 10**9 + 30 * MS, source0=16)
    assert not ing.held_commands
    assert [r.episode for r in ing.buffer.records()] == [0, 0, 1, 1]
    assert feed.due == 1, "the episode end asked for an update"
    assert not ing.hold_command("restart", 20) and ing.rejected[I.BAD_EPISODE_COMMAND] == 1
    assert ing.hold_command("start", 30)
    ing.release_due()  # no later sample: applied by the drain's end
    feed.walk(ROW0[5:7], t0_ns=NOW - 10**9 + 60 * MS, source0=40)
    assert [r.episode for r in ing.buffer.records()][-1:] == [2]


def test_a_gap_on_the_node_clock_ends_the_episode(tmp_path):
    feed = Feed(tmp_path, episode_gap=2.0)
    feed.walk(ROW0[:3])
    ing = feed.ingest
    ing.end_episode_after_gap(NOW + 1 * 10**9)
    assert feed.due == 0
    ing.end_episode_after_gap(NOW + 3 * 10**9)
    assert feed.due == 1
    ing.end_episode_after_gap(NOW + 9 * 10**9)
    assert feed.due == 1, "an ended episode ends once"


def test_a_sample_late_on_the_node_clock_still_continues_its_episode(tmp_path):
    """The node-clock pause asks for the update; the stamps decide the episode, as offline."""
    feed = Feed(tmp_path, episode_gap=0.5)
    feed.walk(ROW0[:3])
    feed.ingest.end_episode_after_gap(NOW + 10**9)  # the next sample is late on its way
    assert feed.due == 1
    feed.walk(ROW0[3:5], t0_ns=NOW - 10**9 + 30 * MS, source0=10)  # stamped 10 ms after the last one
    assert [r.episode for r in feed.ingest.buffer.records()] == [0, 0, 0, 0]


def test_update_every_counts_new_transitions_since_the_estimate(tmp_path):
    feed = Feed(tmp_path, update_every=2, update_on_episode_end=False)
    feed.walk(ROW0[:2])
    assert feed.due == 0
    feed.walk(ROW0[2:3], t0_ns=NOW - 10**9 + 20 * MS, source0=20)
    assert feed.due == 1
    feed.ingest.fitted_through(feed.ingest.buffer.last_seq)
    assert feed.ingest.new_since_update == 0
    feed.walk(ROW0[3:4], t0_ns=NOW - 10**9 + 30 * MS, source0=30)
    assert feed.due == 1 and feed.ingest.new_since_update == 1


def test_the_buffer_bound_drops_the_oldest_from_memory_never_from_the_log(tmp_path):
    feed = Feed(tmp_path, max_transitions=2, update_on_episode_end=False)
    feed.walk(ROW0)  # 6 transitions
    ing = feed.ingest
    assert len(ing.buffer) == 2 and ing.rejected[I.BUFFER_OVERFLOW] == 4
    assert [r.seq for r in ing.buffer.records()] == [4, 5] and ing.accepted == 6
    assert [r.seq for r in feed.log()] == [0, 1, 2, 3, 4, 5]  # max_transitions bounds memory: the log keeps every one
    ing.configure(ing.settings.with_updates(max_transitions=100))  # set back: the older ones come back from the log
    assert [r.seq for r in ing.buffer.records()] == [0, 1, 2, 3, 4, 5] and ing.new_since_update == 6
    ing.configure(ing.settings.with_updates(max_transitions=3))
    assert [r.seq for r in ing.buffer.records()] == [3, 4, 5] and len(feed.log()) == 6


def test_reset_clears_buffer_and_log(tmp_path):
    feed = Feed(tmp_path, update_on_episode_end=False)
    feed.walk(ROW0[:4])
    assert feed.ingest.reset() == 3
    assert len(feed.ingest.buffer) == 0 and feed.ingest.accepted == 0 and feed.log() == []
    feed.walk(ROW0[4:7], t0_ns=NOW - 10**9 + 50 * MS, source0=50)
    assert [r.seq for r in feed.log()] == [0, 1]


def test_a_new_map_restores_the_log_and_continues_its_numbering(tmp_path):
    feed = Feed(tmp_path, update_on_episode_end=False)
    feed.walk(ROW0[:4])
    feed.ingest.close()
    again = Feed(tmp_path, update_on_episode_end=False)
    ing = again.ingest
    assert [r.seq for r in ing.buffer.records()] == [0, 1, 2] and ing.accepted == 3
    assert ing.new_since_update == 3
    ing.fitted_through(1)
    assert ing.new_since_update == 1
    again.walk(ROW0[4:7], t0_ns=NOW - 10**9 + 50 * MS, source0=50)
    assert [(r.seq, r.episode) for r in ing.buffer.records()][3:] == [(3, 1), (4, 1)]


def test_new_settings_apply_to_the_next_message(tmp_path):
    feed = Feed(tmp_path, pairing_tolerance=0.0, update_on_episode_end=False)
    ing = feed.ingest
    feed.pose(ROW0[0], NOW - 10**9, 1)
    feed.action(RIGHT, NOW - 10**9 + 2 * MS, 2)  # 2 ms apart: no pair at tolerance 0
    assert ing.pending == (0, 1)  # the pose went on unpaired
    ing.configure(ing.settings.with_updates(pairing_tolerance=0.005, max_transitions=1))
    feed.pose(ROW0[1], NOW - 10**9 + 10 * MS, 3)
    feed.action(RIGHT, NOW - 10**9 + 12 * MS, 4)  # 2 ms apart: a pair at tolerance 5 ms
    feed.pose(ROW0[2], NOW - 10**9 + 20 * MS, 5)
    feed.action(RIGHT, NOW - 10**9 + 20 * MS, 6)
    assert [(r.s, r.s_next) for r in ing.buffer.records()] == [(TILE_MAP.state_of(*ROW0[1]), TILE_MAP.state_of(*ROW0[2]))]
    assert ing.buffer.bound == 1


def test_a_wrong_frame_rejection_logs_the_frame_that_came_and_the_expected_one(tmp_path):
    feed = Feed(tmp_path)
    feed.ingest.take_pose("odom", NOW, pose_values((0.5, 0.5)), 1, now_ns=NOW)
    (line,) = RejectionLog().lines(feed.ingest.rejected, 0.0, feed.ingest.rejection_details)
    assert "wrong_frame_id" in line and "frame_id 'odom', expected 'map'" in line, line


def test_a_last_pose_without_action_completes_the_episode_and_is_no_rejection(tmp_path):
    feed = Feed(tmp_path)
    feed.walk(ROW0[:3])
    t = NOW - 10**9 + 3 * 10 * MS
    feed.pose(ROW0[3], t, 7)  # the last pose: no action follows it
    assert feed.ingest.accepted == 2  # the last pose waits for its action
    assert feed.ingest.hold_command("end", 8)
    feed.clock_ns = PARTNER_WAIT_NS - 1
    feed.ingest.release_due()
    assert feed.ingest.accepted == 2, "the end waits for the action of the pose before it"
    feed.clock_ns = PARTNER_WAIT_NS
    feed.ingest.release_due()
    assert feed.ingest.accepted == 3 and not feed.ingest.rejected, dict(feed.ingest.rejected)


def one_step_episodes(feed: Feed, order: list[str]) -> None:
    """Two one-step episodes on the top row, (0, 0) stay (0, 0) and (0, 1) stay (0, 1),
    bracketed by "end" published between them at source stamp 25; ``order`` is the order in
    which the node receives the messages ("end" and the sample names a1 a2 b1 b2), 1 ms apart."""
    t0 = NOW - 2 * 10**9
    samples = {
        "a1": (ROW0[0], t0, 10),
        "a2": (ROW0[0], t0 + 500 * MS, 20),
        "b1": (ROW0[1], t0 + 10**9, 30),
        "b2": (ROW0[1], t0 + 1500 * MS, 40),
    }
    for name in order:
        feed.clock_ns += MS
        if name == "end":
            assert feed.ingest.hold_command("end", 25)
            continue
        cell, t, src = samples[name]
        feed.pose(cell, t, src)
        feed.action(STAY, t, src + 1)


def test_an_end_received_after_the_sample_published_after_it_still_applies_first(tmp_path):
    """The race of two topics: "end" published before b1 but received after it.  Held for the
    reorder window, b1 waits; the late "end" arrives within the window and applies first."""
    for window, joined in ((0.2, 0), (0.0, 1)):  # without a window b1 joins the first episode
        (tmp_path / str(window)).mkdir()
        feed = Feed(tmp_path / str(window), reorder_window=window, update_on_episode_end=False)
        one_step_episodes(feed, ["a1", "a2", "b1", "end", "b2"])
        feed.clock_ns += 10**9  # the window has passed: the node's tick releases what waits
        feed.ingest.release_due()
        records = feed.ingest.buffer.records()
        assert sum(r.s != r.s_next for r in records) == joined, records
        if not joined:
            assert [(r.s, r.s_next, r.episode) for r in records] == [(0, 0, 0), (1, 1, 1)]


def test_samples_and_commands_wait_the_reorder_window_then_the_tick_applies_them(tmp_path):
    feed = Feed(tmp_path, reorder_window=0.2)
    one_step_episodes(feed, ["a1", "a2", "end"])
    ing = feed.ingest
    assert ing.accepted == 0 and ing.waiting == 2 and ing.held_commands and feed.due == 0
    feed.clock_ns += 150 * MS
    ing.release_due()
    assert ing.accepted == 0, "still inside the window"
    feed.clock_ns += 100 * MS
    ing.release_due()
    assert ing.accepted == 1 and ing.waiting == 0 and not ing.held_commands
    assert feed.due == 1, "the end applied once its window passed, and asked for an update"


def test_a_pose_after_a_lost_one_opens_a_new_episode_whatever_its_cell(tmp_path):
    feed = Feed(tmp_path, update_on_episode_end=False)  # the observation model on: no impossible-move split
    ing = feed.ingest
    t0 = NOW - 2 * 10**9
    for i, (cell, lost) in enumerate([(ROW0[0], False), (ROW0[1], False), (ROW0[3], True), (ROW0[4], False)]):
        t = t0 + i * 500 * MS
        ing.take_pose("map", t, pose_values(GEOMETRY.cell_center(*cell)), 2 * i, now_ns=NOW, after_loss=lost)
        feed.action(RIGHT, t, 2 * i + 1)
    s = [TILE_MAP.state_of(*c) for c in (ROW0[0], ROW0[1], ROW0[3], ROW0[4])]
    assert [(r.s, r.s_next, r.episode) for r in ing.buffer.records()] == [(s[0], s[1], 0), (s[2], s[3], 1)]
