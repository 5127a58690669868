"""A tracker on its own clock (irld_ros.bags.simulate.tracker_schedule): the person's
steps come irregularly, the tracker's poses regularly, and the node's step thinning reads
the bag back (the rate classes of irld-ros calibrate, irld_ros.experiments.tracker_inputs)."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.reader import BagReader
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag, tracker_schedule
from irld_ros.core.pairing import PairingSettings


def test_regular_steps_give_the_poses_of_the_step_locked_tracker():
    steps = np.array([0, 500, 1000, 1500])
    schedule = tracker_schedule(steps, 500, 5)
    assert [t for t, _, _ in schedule] == list(range(0, 1500, 100)) + [1500]
    assert [j for _, j, _ in schedule] == [0] * 5 + [1] * 5 + [2] * 5 + [3]
    assert [f for _, _, f in schedule[:5]] == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8])


def test_irregular_steps_are_seen_part_way_along_a_move():
    steps = np.array([0, 600, 1050])  # a slow step, then a fast one; the tracker at 100 per step period of 500
    schedule = tracker_schedule(steps, 500, 5)
    assert [t for t, _, _ in schedule] == [0, 100, 200, 300, 400, 500, 600, 700, 800, 900, 1000, 1100]
    by_stamp = {t: (j, f) for t, j, f in schedule}
    assert by_stamp[500] == (0, pytest.approx(500 / 600))  # the thinned step-1 pose is still on the first move
    assert by_stamp[700] == (1, pytest.approx(100 / 450))
    assert by_stamp[1100] == (2, 0.0)  # the last cell at the tracker's first pose after the last step


def test_a_jittered_walk_at_20_hz_keeps_a_regular_tracker_clock_and_reads_back(tmp_path):
    settings = SimulationSettings(map="designed", seed=3, demos=6, length=10, pose_rate=20.0, period_jitter=0.1)
    report = simulate_to_bag(settings, tmp_path / "walk.mcap")
    stamps = np.array([m.log_time_ns for m in BagReader(tmp_path / "walk.mcap").messages(["/human/pose"], decode=False)])
    gaps = np.diff(stamps)
    assert np.any(gaps == 50_000_000) and np.all((gaps == 50_000_000) | (gaps > 2_000_000_000 - 1))  # 20 Hz within an episode
    demos = read_demonstrations(tmp_path / "walk.mcap", pairing=PairingSettings(step_period=0.5), estimate_pose_noise=False)
    truth = report.simulation.transitions
    pairs = set(zip(truth.s.tolist(), truth.s_next.tolist()))
    read = list(zip(demos.transitions.s.tolist(), demos.transitions.s_next.tolist()))
    assert len(read) > 0.5 * len(truth)  # a drifting step may end an episode early, never join cells one move does not
    assert sum(p in pairs for p in read) > 0.8 * len(read)
