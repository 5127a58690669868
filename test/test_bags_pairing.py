"""The shared pairing rule (irld_ros.core.pairing) on hand-built records."""

from __future__ import annotations

import numpy as np

from irld_ros.core.gridworld import designed_map, successors
from irld_ros.core.pairing import PairingStats, TransitionPairer, pair_by_stamp, pair_episode, to_transitions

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


def test_streaming_pairer_splits_on_markers_in_arrival_order():
    pairer = TransitionPairer(max_gap_ns=int(1.5 * S))
    out = pairer.marker("start")
    assert out == []
    for t, cell, a in [(0, (0, 0), 1), (S, (0, 1), 4)]:
        pairer.add_action(t, a)  # actions may arrive before their pose
        pairer.add_pose(t, cell)
    first = pairer.marker("end")
    pairer.marker("start")
    pairer.add_pose(10 * S, (3, 3))
    pairer.add_action(10 * S, 0)
    pairer.add_pose(11 * S, (2, 3))
    pairer.add_action(11 * S, 0)
    second = pairer.flush()
    assert [e.triples for e in first] == [[((0, 0), 1, (0, 1))]]
    assert [e.triples for e in second] == [[((3, 3), 0, (2, 3))]]
    assert pairer.stats.episodes == 2 and pairer.stats.transitions == 2


def test_to_transitions_drops_impossible_moves():
    tile_map = designed_map()
    W = tile_map.shape[1]
    eps = pair_episode([(0, (0, 0)), (S, (0, 1)), (2 * S, (4, 4))], [(0, 1), (S, 2), (2 * S, 4)])
    stats = PairingStats(transitions=2)
    data = to_transitions(eps, width=W, succ=successors(tile_map), stats=stats)
    assert len(data) == 1 and stats.impossible == 1 and stats.transitions == 1
    np.testing.assert_array_equal(data.s, [0])
    np.testing.assert_array_equal(data.s_next, [1])
