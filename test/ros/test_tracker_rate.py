"""A 20 Hz person-tracker stream over Fast DDS is ingested without loss, into the same
transitions as the offline read of its bag (one step per ``step_period``).

``irld-ros replay`` publishes a 20 Hz bag (poses and actions at 20 Hz, the person stepping
at 2 Hz, no action after an episode's last pose) in real time from a subprocess; the
estimator node, with ``step_period`` 0.5 s, is in-process.  What the node accepted is read
from its transition log.  Every wait has a timeout.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml
from ros_util import Listener, Spinner, wait_for

from irld_ros.bags import BagReader
from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.gridworld import map_to_dict
from irld_ros.core.pairing import PairingSettings
from irld_ros.node.persistence import LOG_NAME, decode_records

pytestmark = [pytest.mark.ros, pytest.mark.slow]

_BOOT = "import sys, irld_ros.cli as c; c.COMMANDS = ('replay',); sys.exit(c.main(sys.argv[1:]))"
"""``irld-ros ARGS`` registering only ``replay`` (other subcommands may import heavy packages)."""


@pytest.fixture
def spinner():
    s = Spinner()
    yield s
    s.close()


@pytest.mark.parametrize("pose_only", [False, True])
def test_a_20_hz_tracker_stream_is_ingested_without_loss(spinner, tmp_path, pose_only):
    """With ``pose_only`` the node ignores the actions: the same steps, the actions unobserved (-1)."""
    from rclpy.parameter import Parameter

    from irld_ros.ros.estimator_node import EstimatorNode

    bag = tmp_path / "tracker.mcap"
    report = simulate_to_bag(
        SimulationSettings(map="designed", seed=5, demos=4, length=8, pose_rate=20.0, final_action=False, episode_gap_s=1.0), bag
    )
    offline = read_demonstrations(bag, pairing=PairingSettings(step_period=0.5, pose_only=pose_only))
    truth = report.simulation.transitions
    actions = [-1] * len(truth) if pose_only else truth.a.tolist()
    expected = list(zip(truth.s.tolist(), actions, truth.s_next.tolist(), truth.episode.tolist()))
    d = offline.transitions
    assert list(zip(d.s.tolist(), d.a.tolist(), d.s_next.tolist(), d.episode.tolist())) == expected

    map_file = tmp_path / "map.yaml"
    map_file.write_text(yaml.safe_dump(map_to_dict(offline.tile_map), sort_keys=False))
    state_dir = tmp_path / "state"
    overrides = [
        Parameter("map_file", value=str(map_file)),
        Parameter("state_dir", value=str(state_dir)),
        Parameter("step_period", value=0.5),
        Parameter("pose_only", value=pose_only),
        Parameter("update_on_episode_end", value=False),
        Parameter("diagnostics_period", value=0.2),
    ]
    spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
    listener = Listener(spinner.node("tracker_rate_client"))
    replay = subprocess.run(
        [sys.executable, "-c", _BOOT, "replay", str(bag), "--rate", "1", "--wait-for-subscribers", "20", "--quiet"],
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert replay.returncode == 0, replay.stderr

    topics = BagReader(bag).topics
    sent = {kind: topics[f"/human/{kind}"].message_count for kind in ("pose", "action", "episode")}
    assert sent["pose"] > 9 * len(expected)

    def received() -> dict[str, int]:
        diag = listener.diag()
        return {kind: int(diag.get(f"received.{kind}", 0)) for kind in sent}

    wait_for(lambda: received() == sent, 30, f"the node to receive every message the replay sent ({sent})", detail=received)
    wait_for(
        lambda: len(decode_records((state_dir / LOG_NAME).read_bytes())[0]) == len(expected),
        10,
        f"the node to accept the {len(expected)} transitions",
        detail=lambda: len(decode_records((state_dir / LOG_NAME).read_bytes())[0]),
    )
    records, _ = decode_records((state_dir / LOG_NAME).read_bytes())
    assert [(r.s, r.a, r.s_next, r.episode) for r in records] == expected
