"""A bag read offline and the same bag replayed into the node give the same transitions.

The bag has pose noise (poses off the grid and in the wrong cell: impossible moves), lost
messages (poses and actions without a partner, time-gap splits) and irregular timing
(jittered sample periods, actions stamped a little before or after their poses).
``irld-ros replay`` runs as a subprocess over Fast DDS; the estimator node, at its
default pairing parameters, is in-process.  What the node accepted is read from its
transition log.  Every wait has a timeout.
"""

from __future__ import annotations

import pytest
from ros_util import Spinner, replay_into_node

from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.interfaces import ACTION_WITHOUT_POSE, IMPOSSIBLE_MOVE, POSE_OFF_MAP, POSE_WITHOUT_ACTION
from irld_ros.node.persistence import LOG_NAME, decode_records

pytestmark = [pytest.mark.ros, pytest.mark.slow]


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
    offline = read_demonstrations(irregular_bag)
    rejected = offline.stats.rejected
    for reason in (POSE_WITHOUT_ACTION, ACTION_WITHOUT_POSE, IMPOSSIBLE_MOVE, POSE_OFF_MAP):
        assert rejected.get(reason, 0) > 0, f"the bag does not exercise {reason}: {offline.stats.summary()}"
    assert offline.stats.gap_splits > 0

    listener, state_dir = replay_into_node(spinner, irregular_bag, offline.tile_map, tmp_path, rate="10", client="pairing_test_client")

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
