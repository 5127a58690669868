"""The node's ROS-free parts: pairing, episodes, the bounded buffer, settings, capability."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import Estimate
from irld_ros.core.gridworld import designed_map, successors
from irld_ros.core.pairing import pair_episode, to_transitions
from irld_ros.node import buffers as B
from irld_ros.node.capability import capability_grid, tile_capability
from irld_ros.node.settings import NodeSettings, check_setting, parse_occupancy_tiles

MS = 1_000_000


def _pairer(tol_ms: float = 2.0, max_pending: int = 100) -> tuple[B.SamplePairer, Counter]:
    rejected: Counter = Counter()
    return B.SamplePairer(tolerance_ns=int(tol_ms * MS), max_pending=max_pending, rejected=rejected), rejected


def test_pairing_is_by_stamp_not_arrival_order():
    pairer, rejected = _pairer()
    out = [pairer.add_pose(10 * MS, 1), pairer.add_pose(20 * MS, 2), pairer.add_action(10 * MS + 500_000, 3), pairer.add_action(20 * MS, 4)]
    assert out[:2] == [None, None]
    assert [(s.stamp_ns, s.state, s.action) for s in out[2:]] == [(10 * MS, 1, 3), (20 * MS, 2, 4)]
    assert not rejected


def test_pairing_rejects_duplicates_old_stamps_and_unpartnered():
    pairer, rejected = _pairer()
    pairer.add_pose(10 * MS, 1)
    pairer.add_pose(10 * MS, 1)
    pairer.add_pose(5 * MS, 1)
    assert rejected == {B.DUPLICATE: 1, B.OUT_OF_ORDER: 1}
    pairer.add_action(30 * MS, 0)  # the pose at 10 ms can no longer pair
    assert rejected[B.POSE_WITHOUT_ACTION] == 1
    assert pairer.add_pose(30 * MS, 7) == B.PairedSample(30 * MS, 7, 0, 0)


def test_pairing_queue_is_bounded():
    pairer, rejected = _pairer(max_pending=5)
    for i in range(12):
        pairer.add_pose(i * 10 * MS, i)
    assert pairer.pending == (5, 0) and rejected[B.PENDING_OVERFLOW] == 7


def test_episodes_split_on_gaps_and_impossible_moves():
    tile_map = designed_map()
    rejected: Counter = Counter()
    asm = B.EpisodeAssembler(successors(tile_map), gap_ns=100 * MS, rejected=rejected)
    s = tile_map.state_of
    samples = [(0, s(0, 0), 1), (10, s(0, 1), 2), (20, s(1, 1), 4), (500, s(5, 5), 0), (510, s(3, 3), 0)]
    out = [asm.add(B.PairedSample(t * MS, st, a)) for t, st, a in samples]
    assert [tr[:4] if tr else None for tr, _ in out] == [None, (s(0, 0), 1, s(0, 1), 0), (s(0, 1), 2, s(1, 1), 0), None, None]
    assert [ended for _, ended in out] == [False, False, False, True, True]
    assert rejected[B.IMPOSSIBLE_MOVE] == 1 and asm.episodes_seen == 3


def test_streaming_pairing_matches_the_shared_batch_rule():
    """The node's streaming pairer gives the transitions core.pairing gives the bag reader."""
    tile_map = designed_map()
    succ = successors(tile_map)
    rng = np.random.default_rng(0)
    states = [tile_map.state_of(0, 0)]
    actions = rng.integers(0, 5, size=40)
    for a in actions[:-1]:
        states.append(int(succ[states[-1], a]))
    stamps = np.arange(40) * 100 * MS + rng.integers(-MS, MS, size=40)
    drop = {7, 21}  # lost actions
    poses = [(int(t), tile_map.cell_of(st)) for t, st in zip(stamps, states)]
    acts = [(int(t) + 300_000, int(a)) for i, (t, a) in enumerate(zip(stamps, actions)) if i not in drop]
    batch = to_transitions(pair_episode(poses, acts, max_gap_ns=250 * MS, tolerance_ns=2 * MS), width=7, succ=succ)

    rejected: Counter = Counter()
    pairer = B.SamplePairer(tolerance_ns=2 * MS, max_pending=100, rejected=rejected)
    asm = B.EpisodeAssembler(succ, gap_ns=250 * MS, rejected=rejected)
    got = []
    for (t, _cell), st in zip(poses, states):
        for sample in (pairer.add_pose(t, st),) + tuple(pairer.add_action(ta, a) for ta, a in acts if t - 50 * MS < ta <= t + MS):
            if sample is not None:
                tr, _ = asm.add(sample)
                if tr is not None:
                    got.append(tr[:3])
    assert got == list(zip(batch.s.tolist(), batch.a.tolist(), batch.s_next.tolist()))


def test_buffer_bound_and_forgetting_weights():
    rejected: Counter = Counter()
    buf = B.TransitionBuffer(3, rejected)
    for i in range(5):
        buf.append(B.TransitionRecord(i, i, 0, i + 1, 0, i))
    assert len(buf) == 3 and rejected[B.BUFFER_OVERFLOW] == 2 and buf.last_seq == 4
    data = buf.transitions(forgetting_factor=0.5)
    assert data.s.tolist() == [2, 3, 4]
    np.testing.assert_allclose(data.weight, [0.25, 0.5, 1.0])
    assert buf.transitions(forgetting_factor=1.0).weight.tolist() == [1.0, 1.0, 1.0]


def test_settings_validation_names_the_value():
    with pytest.raises(ParameterError, match=r"forgetting_factor must be >= 0.5, got 0.1"):
        check_setting("forgetting_factor", 0.1)
    with pytest.raises(ParameterError, match=r"update_every must be an integer, got 2.5"):
        check_setting("update_every", 2.5)
    with pytest.raises(ParameterError, match=r"occupancy_tiles entry 'x:land'"):
        NodeSettings(occupancy_tiles="0:land,x:land").validate()
    assert parse_occupancy_tiles("0:land, 100:pit,50:mud") == {0: "land", 100: "pit", 50: "mud"}


def _estimate(probs: np.ndarray, identifiable) -> Estimate:
    K = probs.shape[0]
    z = np.zeros(0)
    return Estimate("mle", ("land", "pit"), probs, probs, probs, np.ones(K), np.array(identifiable), z, z, z, z, {}, 0, True, 0.0)


def test_capability_mapping_is_as_documented():
    land = np.full((5, 5), 0.05)
    np.fill_diagonal(land, 0.8)
    pit = np.full((5, 5), 0.0)
    pit[:, 4] = 1.0
    probs = np.stack([land, pit])
    assert tile_capability(_estimate(probs, [True, True]), 2).tolist() == [20, 100]
    assert tile_capability(_estimate(probs, [True, False]), 2).tolist() == [20, -1]
    assert tile_capability(None, 2).tolist() == [-1, -1]
    grid = capability_grid(designed_map(), _estimate(probs, [True, True]))
    assert grid[3, 2] == 100 and grid[0, 0] == 20 and grid[3, 3] == 20
