"""A 20 Hz person-tracker stream over Fast DDS is ingested without loss, into the same
transitions as the offline read of its bag (one step per ``step_period``).

``irld-ros replay`` publishes a 20 Hz bag (poses and actions at 20 Hz, the person stepping
at 2 Hz, no action after an episode's last pose) in real time from a subprocess; the
estimator node, with ``step_period`` 0.5 s, is in-process.  What the node accepted is read
from its transition log.  Every wait has a timeout.
"""

from __future__ import annotations

import pytest
from ros_util import Spinner, replay_into_node, wait_for

from irld_ros.bags import BagReader
from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.pairing import PairingSettings
from irld_ros.node.persistence import LOG_NAME, decode_records

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def spinner():
    s = Spinner()
    yield s
    s.close()


@pytest.mark.parametrize("pose_only", [False, True])
def test_a_20_hz_tracker_stream_is_ingested_without_loss(spinner, tmp_path, pose_only):
    """With ``pose_only`` the node ignores the actions: the same steps, the actions unobserved (-1)."""
    from rclpy.parameter import Parameter

    bag = tmp_path / "tracker.mcap"
    report = simulate_to_bag(
        SimulationSettings(map="designed", seed=5, demos=2, length=8, pose_rate=20.0, final_action=False, episode_gap_s=1.0), bag
    )
    offline = read_demonstrations(bag, pairing=PairingSettings(step_period=0.5, pose_only=pose_only))
    truth = report.simulation.transitions
    actions = [-1] * len(truth) if pose_only else truth.a.tolist()
    expected = list(zip(truth.s.tolist(), actions, truth.s_next.tolist(), truth.episode.tolist()))
    d = offline.transitions
    assert list(zip(d.s.tolist(), d.a.tolist(), d.s_next.tolist(), d.episode.tolist())) == expected

    params = [Parameter("step_period", value=0.5), Parameter("pose_only", value=pose_only)]
    listener, state_dir = replay_into_node(spinner, bag, offline.tile_map, tmp_path, rate="1", params=params, client="tracker_rate_client")
    assert BagReader(bag).topics["/human/pose"].message_count > 9 * len(expected)
    wait_for(
        lambda: len(decode_records((state_dir / LOG_NAME).read_bytes())[0]) == len(expected),
        10,
        f"the node to accept the {len(expected)} transitions",
        detail=lambda: len(decode_records((state_dir / LOG_NAME).read_bytes())[0]),
    )
    records, _ = decode_records((state_dir / LOG_NAME).read_bytes())
    assert [(r.s, r.a, r.s_next, r.episode) for r in records] == expected
