"""Tracker-rate streams (irld_ros.core.pairing rule 2): the same episodes at 2 Hz and at
20 Hz give the same transitions, with and without an action after the last pose."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.errors import ParameterError
from irld_ros.core.pairing import PairingSettings


def _triples(demos) -> list[tuple[int, int, int, int]]:
    d = demos.transitions
    return list(zip(d.s.tolist(), d.a.tolist(), d.s_next.tolist(), d.episode.tolist()))


@pytest.mark.parametrize("final_action", [True, False])
def test_the_same_episodes_at_2_hz_and_20_hz_give_the_same_transitions(tmp_path, final_action):
    common = dict(map="designed", seed=3, demos=12, length=15, final_action=final_action)
    simulate_to_bag(SimulationSettings(**common), tmp_path / "2hz.mcap")
    report = simulate_to_bag(SimulationSettings(**common, pose_rate=20.0), tmp_path / "20hz.mcap")
    slow = read_demonstrations(tmp_path / "2hz.mcap")
    fast = read_demonstrations(tmp_path / "20hz.mcap", pairing=PairingSettings(step_period=0.5))
    truth = report.simulation.transitions
    expected = list(zip(truth.s.tolist(), truth.a.tolist(), truth.s_next.tolist(), truth.episode.tolist()))
    assert _triples(slow) == expected  # 15 transitions per episode, the last completed by the last pose
    assert _triples(fast) == expected
    assert fast.stats.poses > 9 * slow.stats.poses and fast.stats.gap_splits == 0
    # the step rule does not depend on the rate: 2 Hz read with the same step period
    assert _triples(read_demonstrations(tmp_path / "2hz.mcap", pairing=PairingSettings(step_period=0.5))) == expected


def test_a_20_hz_pose_only_track_gives_the_steps_with_the_actions_unobserved(tmp_path):
    simulate_to_bag(SimulationSettings(map="designed", seed=3, demos=4, length=10, pose_rate=20.0), tmp_path / "20hz.mcap")
    both = read_demonstrations(tmp_path / "20hz.mcap", pairing=PairingSettings(step_period=0.5))
    poses = read_demonstrations(tmp_path / "20hz.mcap", pairing=PairingSettings(step_period=0.5, pose_only=True))
    assert np.array_equal(poses.transitions.s, both.transitions.s) and np.array_equal(poses.transitions.s_next, both.transitions.s_next)
    assert set(poses.transitions.a.tolist()) == {-1}


def test_a_pose_rate_must_be_a_multiple_of_the_sample_rate():
    with pytest.raises(ParameterError, match=r"pose rate 3.0 Hz must be 0 or a multiple of the sample rate \(2.0 Hz\)"):
        SimulationSettings(pose_rate=3.0).validate()
