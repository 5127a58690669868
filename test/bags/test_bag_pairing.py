"""The shared pairing rule (irld_ros.core.pairing) on hand-built records."""

from __future__ import annotations

import numpy as np

from irld_ros.core.gridworld import designed_map, successors
from irld_ros.core.pairing import GapPairer, MarkerPairer, PairingStats, pair_by_stamp, pair_episode, to_transitions

S = 1_000_000_000  # one second in ns


def test_l_plus_one_samples_give_l_transitions():
    # person at (0,0) -> (0,1) -> (0,2), actions right, right, then the next intended action "stay"
    poses = [(0, (0, 0)), (S, (0, 1)), (2 * S, (0, 2))]
    actions = [(0, 1), (S, 1), (2 * S, 4)]
    eps = pair_episode(poses, actions)
    assert len(eps) == 1
    assert eps[0].triples == [((0, 0), 1, (0, 1)), ((0, 1), 1, (0, 2))]


def test_pose_without_action_breaks_the_chain_only_with_a_gap():
    poses = [(0, (0, 0)), (S, (0, 1)), (2 * S, (0, 2)), (3 * S, (0, 3))]
    actions = [(0, 1), (2 * S, 1), (3 * S, 4)]  # the action at t=1 s was dropped
    stats = PairingStats()
    eps = pair_episode(poses, actions, max_gap_ns=int(1.5 * S), stats=stats)
    # (0,0)@0 and (0,2)@2 are 2 s apart > 1.5 s: split; only (0,2)->(0,3) survives
    assert [e.triples for e in eps] == [[((0, 2), 1, (0, 3))]]
    assert stats.unpaired_poses == 1 and stats.gap_splits == 1 and stats.transitions == 1
    # without a gap limit the two non-consecutive samples would be joined
    joined = pair_episode(poses, actions)
    assert joined[0].triples[0] == ((0, 0), 1, (0, 2))


def test_off_grid_poses_and_bad_actions_are_dropped_and_counted():
    stats = PairingStats()
    samples = pair_by_stamp([(0, None), (S, (1, 1))], [(0, 2), (S, None)], stats=stats)
    assert samples == []
    assert stats.off_grid_poses == 1 and stats.invalid_actions == 1 and stats.paired == 0


def test_tolerance_pairs_nearest_stamp():
    poses = [(1000, (0, 0)), (S + 1000, (0, 1))]
    actions = [(0, 1), (S, 4), (S + 3000, 2)]
    assert pair_by_stamp(poses, actions) == []
    samples = pair_by_stamp(poses, actions, tolerance_ns=5000)
    assert [(p.stamp_ns, p.action) for p in samples] == [(1000, 1), (S + 1000, 4)]


def _feed(pairer, events):
    out = []
    for e in events:
        if e[0] == "pose":
            out += pairer.add_pose(e[1], e[2])
        elif e[0] == "action":
            out += pairer.add_action(e[1], e[2])
        else:
            out += pairer.marker(e[1])
    return out


def test_streaming_pairer_closes_an_episode_once_both_streams_pass_its_end():
    pairer = MarkerPairer(max_gap_ns=int(1.5 * S))
    first = [("marker", "start"), ("action", 0, 1), ("pose", 0, (0, 0)), ("pose", S, (0, 1)), ("action", S, 4), ("marker", "end")]
    assert _feed(pairer, first) == []  # the end is known, but a late record may still come
    second = [("marker", "start"), ("pose", 10 * S, (3, 3))]
    assert _feed(pairer, second) == []  # only the pose stream is past the end so far
    done = _feed(pairer, [("action", 10 * S, 0)])
    assert [e.triples for e in done] == [[((0, 0), 1, (0, 1))]]
    rest = _feed(pairer, [("pose", 11 * S, (2, 3)), ("action", 11 * S, 0)]) + pairer.flush()
    assert [e.triples for e in rest] == [[((3, 3), 0, (2, 3))]]
    assert pairer.stats.episodes == 2 and pairer.stats.transitions == 2


def test_markers_overtaking_the_samples_they_bracket_do_not_cut_episodes():
    # "end" arrives before the last pose and action of its episode, "start" after the next first pose
    events = [
        ("marker", "start"),
        ("pose", 0, (0, 0)),
        ("action", 0, 1),
        ("pose", S, (0, 1)),
        ("marker", "end"),
        ("action", S, 1),
        ("pose", 2 * S, (0, 2)),
        ("action", 2 * S, 4),
        ("pose", 9 * S, (5, 5)),
        ("marker", "start"),
        ("action", 9 * S, 2),
        ("pose", 10 * S, (6, 5)),
        ("action", 10 * S, 4),
        ("marker", "end"),
    ]
    pairer = MarkerPairer(max_gap_ns=int(1.5 * S))
    episodes = _feed(pairer, events) + pairer.flush()
    assert [e.triples for e in episodes] == [[((0, 0), 1, (0, 1)), ((0, 1), 1, (0, 2))], [((5, 5), 2, (6, 5))]]
    assert pairer.stats.unpaired_poses == pairer.stats.unpaired_actions == 0


def test_without_a_gap_limit_end_cuts_at_the_largest_stamp_seen():
    pairer = MarkerPairer()
    events = [
        ("pose", 0, (0, 0)),
        ("action", 0, 1),
        ("pose", S, (0, 1)),
        ("marker", "end"),
        ("action", S, 1),
        ("pose", 2 * S, (0, 2)),
        ("action", 2 * S, 4),
    ]
    episodes = _feed(pairer, events) + pairer.flush()
    assert [e.triples for e in episodes] == [[((0, 0), 1, (0, 1))]]  # (0,2) alone after the end: no transition


def test_to_transitions_drops_impossible_moves():
    tile_map = designed_map()
    W = tile_map.shape[1]
    eps = pair_episode([(0, (0, 0)), (S, (0, 1)), (2 * S, (4, 4))], [(0, 1), (S, 2), (2 * S, 4)])
    stats = PairingStats(transitions=2)
    data = to_transitions(eps, width=W, succ=successors(tile_map), stats=stats)
    assert len(data) == 1 and stats.impossible == 1 and stats.transitions == 1
    np.testing.assert_array_equal(data.s, [0])
    np.testing.assert_array_equal(data.s_next, [1])


def _episodes_sim(rng, n_episodes=4, length=5, period=S // 2, gap=3 * S):
    """Pose/action streams of a walk along row 0 (+ markers), with exact stamps."""
    poses, actions, markers, t = [], [], [], 0
    for _ in range(n_episodes):
        markers.append((t - period // 4, "start"))
        for i in range(length + 1):
            poses.append((t, (0, i)))
            actions.append((t, 1 if i < length else int(rng.integers(5))))
            t += period
        markers.append((t - period + period // 4, "end"))
        t += gap
    return poses, actions, markers


def test_gap_pairer_equals_the_batch_rule_for_any_interleaving_of_the_streams():
    rng = np.random.default_rng(0)
    poses, actions, markers = _episodes_sim(rng)
    expected = [e.triples for e in pair_episode(poses, actions, max_gap_ns=int(0.75 * S))]
    assert len(expected) == 4 and all(len(t) == 5 for t in expected)
    streams = {"pose": list(poses), "action": list(actions), "marker": list(markers)}
    for trial in range(30):
        queues = {k: list(v) for k, v in streams.items()}
        pairer = GapPairer(max_gap_ns=int(0.75 * S))
        got = []
        while any(queues.values()):  # each stream in order, the streams in random order
            k = rng.choice([k for k, q in queues.items() if q])
            item = queues[k].pop(0)
            got += pairer.add_pose(*item) if k == "pose" else pairer.add_action(*item) if k == "action" else pairer.marker(item[1])
        got += pairer.flush()
        assert [e.triples for e in got] == expected, trial
        assert pairer.stats.paired == len(poses) and pairer.markers == len(markers)


def test_gap_pairer_emits_a_run_as_soon_as_both_streams_pass_its_gap():
    pairer = GapPairer(max_gap_ns=int(1.5 * S))
    for t, cell in [(0, (0, 0)), (S, (0, 1))]:
        assert pairer.add_pose(t, cell) == [] and pairer.add_action(t, 1) == []
    assert pairer.add_pose(5 * S, (3, 3)) == []  # the action stream has not passed the gap yet
    done = pairer.add_action(5 * S, 0)
    assert [e.triples for e in done] == [[((0, 0), 1, (0, 1))]]


def test_gap_pairer_sorts_in_an_out_of_order_record():
    pairer = GapPairer(max_gap_ns=int(1.5 * S))
    pairer.add_pose(S, (0, 1))
    pairer.add_pose(0, (0, 0))  # late
    pairer.add_action(0, 1)
    pairer.add_action(S, 4)
    assert [e.triples for e in pairer.flush()] == [[((0, 0), 1, (0, 1))]]
