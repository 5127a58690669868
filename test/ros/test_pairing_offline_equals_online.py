"""A bag read offline and the same bag replayed into the node give the same transitions.

The bag has pose noise (poses off the grid and in the wrong cell: impossible moves), lost
messages (poses and actions without a partner, time-gap splits) and irregular timing
(jittered sample periods, actions stamped a little before or after their poses).
``irld-ros replay`` runs as a subprocess over Fast DDS; the estimator node, at its
default pairing parameters, is in-process.  What the node accepted is read from its
transition log.  Every wait has a timeout.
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
from irld_ros.interfaces import ACTION_WITHOUT_POSE, IMPOSSIBLE_MOVE, POSE_OFF_MAP, POSE_WITHOUT_ACTION
from irld_ros.node.persistence import LOG_NAME, decode_records

pytestmark = [pytest.mark.ros, pytest.mark.slow]

_BOOT = "import sys, irld_ros.cli as c; c.COMMANDS = ('replay',); sys.exit(c.main(sys.argv[1:]))"
"""``irld-ros ARGS`` registering only ``replay`` (other subcommands may import heavy packages)."""


@pytest.fixture(scope="module")
def irregular_bag(tmp_path_factory):
    """12 designed-map episodes at about 2 Hz with noise, drops and jitter."""
    path = tmp_path_factory.mktemp("pairing") / "irregular.mcap"
    settings = SimulationSettings(
        map="designed", seed=4, demos=12, length=10, pose_noise=0.25, drop_rate=0.05, period_jitter=0.2, action_jitter_s=0.002
    )
    simulate_to_bag(settings, path)
    return path


@pytest.fixture
def spinner():
    s = Spinner()
    yield s
    s.close()


def test_offline_transitions_equal_what_the_node_accepts_from_the_replay(irregular_bag, spinner, tmp_path):
    from rclpy.parameter import Parameter

    from irld_ros.ros.estimator_node import EstimatorNode

    offline = read_demonstrations(irregular_bag)
    rejected = offline.stats.rejected
    for reason in (POSE_WITHOUT_ACTION, ACTION_WITHOUT_POSE, IMPOSSIBLE_MOVE, POSE_OFF_MAP):
        assert rejected.get(reason, 0) > 0, f"the bag does not exercise {reason}: {offline.stats.summary()}"
    assert offline.stats.gap_splits > 0

    map_file = tmp_path / "map.yaml"
    map_file.write_text(yaml.safe_dump(map_to_dict(offline.tile_map), sort_keys=False))
    state_dir = tmp_path / "state"
    overrides = [
        Parameter("map_file", value=str(map_file)),
        Parameter("state_dir", value=str(state_dir)),
        Parameter("update_on_episode_end", value=False),
        Parameter("diagnostics_period", value=0.2),
    ]
    spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
    listener = Listener(spinner.node("pairing_test_client"))
    replay = subprocess.run(
        [sys.executable, "-c", _BOOT, "replay", str(irregular_bag), "--rate", "10", "--wait-for-subscribers", "20", "--quiet"],
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert replay.returncode == 0, replay.stderr

    topics = BagReader(irregular_bag).topics
    sent = {kind: topics[f"/human/{kind}"].message_count for kind in ("pose", "action", "episode")}

    def received() -> dict[str, int]:
        diag = listener.diag()
        return {kind: int(diag.get(f"received.{kind}", 0)) for kind in sent}

    wait_for(lambda: received() == sent, 30, f"the node to receive every message the replay sent ({sent})", detail=received)

    records, _ = decode_records((state_dir / LOG_NAME).read_bytes())
    online = [(r.s, r.a, r.s_next, r.episode) for r in records]
    d = offline.transitions
    assert online == list(zip(d.s.tolist(), d.a.tolist(), d.s_next.tolist(), d.episode.tolist()))

    # the same rejections; offline also counts what still waited for a partner at the end
    diag = listener.fresh_diag()
    pending = {POSE_WITHOUT_ACTION: int(diag["pending_poses"]), ACTION_WITHOUT_POSE: int(diag["pending_actions"])}
    node_rejected = {k.removeprefix("rejected."): int(v) for k, v in diag.items() if k.startswith("rejected.") and int(v)}
    for reason in pending:
        node_rejected[reason] = node_rejected.get(reason, 0) + pending[reason]
    assert {k: v for k, v in node_rejected.items() if v} == rejected
