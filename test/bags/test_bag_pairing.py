"""The bag reader pairs by the one rule of irld_ros.core.pairing, on hand-built bags.

Positions in log-time order stand for publication times (a replay publishes in that
order); samples are admitted as the node admits them; every refusal is counted under an
interface reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hand_bag import MS, HandBag, S

from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.core.errors import BagError
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.pairing import UNOBSERVED, PairingSettings
from irld_ros.interfaces import (
    ACTION_NOT_FINITE,
    ACTION_WITHOUT_POSE,
    DUPLICATE,
    IMPOSSIBLE_MOVE,
    OUT_OF_ORDER,
    POSE_NOT_FINITE,
    POSE_OFF_MAP,
    POSE_WITHOUT_ACTION,
    WRONG_FRAME,
)

MAP = designed_map()  # 7 x 7, wraps; cell (r, c) has its centre at x = c + 0.5, y = 6.5 - r


class Bag(HandBag):
    """A hand-built bag read with the designed map."""

    def read(self, tmp_path, estimate_pose_noise=True, **pairing):
        path = self.write(tmp_path / "hand.mcap")
        return read_demonstrations(path, tile_map=MAP, pairing=PairingSettings(**pairing), estimate_pose_noise=estimate_pose_noise)


def _triples(demos) -> list[tuple[int, int, int, int]]:
    d = demos.transitions
    return list(zip(d.s.tolist(), d.a.tolist(), d.s_next.tolist(), d.episode.tolist()))


st = MAP.state_of


def test_an_episode_of_l_plus_one_samples_gives_l_transitions(tmp_path):
    demos = Bag().command("start").sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1).sample(S, (0, 2), 4).command("end").read(tmp_path)
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0), (st(0, 1), 1, st(0, 2), 0)]
    assert demos.stats.paired == 3 and demos.stats.episodes == 1 and demos.stats.rejected == {}


def test_commands_apply_by_log_time_position_not_by_when_a_pair_completes(tmp_path):
    # the "end" is logged after the last pose but before its action: the sample was published
    # (its pose) before the end, so it still closes the first episode; the next one starts after
    bag = Bag().command("start").sample(0, (0, 0), 1).pose(S // 2, (0, 1)).command("end").action(S // 2, 4)
    bag.command("start").sample(S, (0, 2), 2).sample(3 * S // 2, (1, 2), 4).command("end")
    demos = bag.read(tmp_path)
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0), (st(0, 2), 2, st(1, 2), 1)]  # 0.5 s apart: only the commands split


def test_a_start_without_an_end_also_opens_a_new_episode(tmp_path):
    demos = (
        Bag()
        .sample(0, (0, 0), 1)
        .sample(S // 2, (0, 1), 1)
        .command("start")
        .sample(S, (0, 2), 1)
        .sample(3 * S // 2, (0, 3), 4)
        .read(tmp_path)
    )
    assert [e for *_, e in _triples(demos)] == [0, 1]


def test_a_lost_pose_splits_the_episode_at_the_time_gap(tmp_path):
    bag = Bag().sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1).action(S, 1)  # the pose at 1 s was lost
    demos = bag.sample(3 * S // 2, (0, 2), 1).sample(2 * S, (0, 3), 4).read(tmp_path)
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0), (st(0, 2), 1, st(0, 3), 1)]
    assert demos.stats.gap_splits == 1 and demos.stats.rejected == {ACTION_WITHOUT_POSE: 1}
    joined = bag.read(tmp_path, episode_gap=1.5)  # a longer gap joins two samples 1 s apart: a false transition
    assert (st(0, 1), 1, st(0, 2), 0) in _triples(joined)


def test_a_lost_action_costs_only_the_transition_it_starts(tmp_path):
    bag = Bag().sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1).pose(S, (0, 2))  # the action at 1 s was lost
    demos = bag.sample(3 * S // 2, (0, 3), 1).sample(2 * S, (0, 4), 4).read(tmp_path)
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0), (st(0, 1), 1, st(0, 2), 0), (st(0, 3), 1, st(0, 4), 0)]
    assert demos.stats.gap_splits == 0 and demos.stats.rejected == {POSE_WITHOUT_ACTION: 1}


def test_the_last_pose_of_an_episode_completes_its_last_transition(tmp_path):
    """A writer that sends no action after the last pose (a tracker): L + 1 poses, L actions, L transitions."""
    bag = Bag().command("start").sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1).pose(S, (0, 2)).command("end")
    bag.command("start").sample(3 * S, (2, 2), 2).pose(7 * S // 2, (3, 2)).command("end")
    demos = bag.read(tmp_path)
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0), (st(0, 1), 1, st(0, 2), 0), (st(2, 2), 2, st(3, 2), 1)]


def test_a_bag_without_actions_is_a_pose_only_track(tmp_path):
    bag = Bag().command("start").pose(0, (0, 0)).pose(S // 2, (0, 1)).pose(S, (1, 1)).command("end")
    path = bag.write(tmp_path / "poses.mcap", topics=("human/pose", "human/episode"))
    demos = read_demonstrations(path, tile_map=MAP)
    assert _triples(demos) == [(st(0, 0), UNOBSERVED, st(0, 1), 0), (st(0, 1), UNOBSERVED, st(1, 1), 0)]
    assert demos.pairing.pose_only and demos.stats.rejected == {}


def test_impossible_moves_split_the_episode_and_are_counted(tmp_path):
    bag = Bag().sample(0, (0, 0), 1).sample(S // 2, (0, 1), 2).sample(S, (4, 4), 1).sample(3 * S // 2, (4, 5), 4)
    demos = bag.read(tmp_path, estimate_pose_noise=False)  # each pose read as its nearest cell
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0), (st(4, 4), 1, st(4, 5), 1)]
    assert demos.stats.impossible == 1 and demos.stats.rejected == {IMPOSSIBLE_MOVE: 1}
    noisy = bag.read(tmp_path)  # by default a jump is evidence of pose noise: the episode keeps the step for EM
    assert _triples(noisy) == [(st(0, 0), 1, st(0, 1), 0), (st(4, 4), 1, st(4, 5), 0)]
    assert noisy.estimate_pose_noise and sum(len(e.actions) for e in noisy.episodes) == 3
    assert noisy.stats.rejected == {IMPOSSIBLE_MOVE: 1}


def test_samples_are_admitted_as_the_node_admits_them(tmp_path):
    bag = Bag().sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1)
    bag.pose(S, (0, 2), frame="odom").action(S, 1)  # wrong frame: the action is left without a pose
    bag.pose(3 * S // 2, (math.nan, 3)).action(3 * S // 2, 1)
    bag.pose(2 * S, (0, 7.5)).action(2 * S, 1)  # x = 8: off the 7 x 7 grid
    bag.pose(5 * S // 2, (0, 3)).action(5 * S // 2, 1, speed=math.inf)
    demos = bag.read(tmp_path, estimate_pose_noise=False)  # the node with estimate_pose_noise false
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0)]
    assert demos.stats.rejected == {
        WRONG_FRAME: 1,
        POSE_NOT_FINITE: 1,
        POSE_OFF_MAP: 1,
        ACTION_NOT_FINITE: 1,
        ACTION_WITHOUT_POSE: 3,
    }  # the pose at 2.5 s lost its action, but no step of its episode follows it: no transition lost
    assert demos.stats.summary() == (
        "6 poses (2 off the grid), 6 actions (1 unusable), 2 paired samples, 3 actions without a pose, "
        "0 transitions lost to a pose without its action, "
        "1 episodes (1 ended by a time gap), 1 transitions (0 impossible moves dropped); also rejected: wrong_frame_id 1"
    )


def test_duplicate_and_out_of_order_stamps_are_rejected(tmp_path):
    bag = Bag().sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1).sample(S // 2, (0, 1), 1).sample(S // 4, (0, 1), 1)
    demos = bag.sample(S, (0, 2), 4).read(tmp_path)
    assert _triples(demos) == [(st(0, 0), 1, st(0, 1), 0), (st(0, 1), 1, st(0, 2), 0)]
    assert demos.stats.rejected == {DUPLICATE: 2, OUT_OF_ORDER: 2}
    assert "also rejected: duplicate 2, stamp_out_of_order 2" in demos.stats.summary()


def test_pairing_settings_apply_tolerance_and_stay_speed(tmp_path):
    bag = Bag().pose(0, (0, 0)).action(3 * MS, 1).pose(S // 2, (0, 1)).action(S // 2 + 3 * MS, 1, speed=0.08)
    bag.pose(S, (0, 1)).action(S + 3 * MS, 4)
    default = bag.read(tmp_path)  # within the 5 ms tolerance; 0.08 m/s is above the 0.05 m/s stay speed
    assert _triples(default) == [(st(0, 0), 1, st(0, 1), 0), (st(0, 1), 1, st(0, 1), 0)]
    slow = bag.read(tmp_path, stay_speed=0.1)
    assert _triples(slow)[1][1] == 4
    with pytest.raises(
        BagError,
        match=r"yields no usable transitions: 3 poses .* 0 paired samples, 3 actions without a pose, 2 transitions lost to a pose without its action.*pairing_tolerance 0.002 s",
    ):
        bag.read(tmp_path, pairing_tolerance=0.002)


def test_stats_go_into_the_result_as_reason_counts(tmp_path):
    demos = Bag().sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1).pose(S, (0, 2)).read(tmp_path)
    assert vars(demos.stats) == {
        "poses": 3,
        "actions": 2,
        "paired": 2,
        "episodes": 1,
        "transitions": 2,
        "gap_splits": 0,
        "rejected": {},  # the last pose has no action and completes the episode's last transition: nothing lost
    }
    assert np.array_equal(demos.transitions.weight, [1.0, 1.0])
