"""A bag read offline and the same bag replayed into the node give the same transitions.

The bag has pose noise (poses off the grid and in the wrong cell: impossible moves), lost
messages (poses and actions without a partner, time-gap splits) and irregular timing
(jittered sample periods, actions stamped a little before or after their poses).
``irld-ros replay`` runs as a subprocess over Fast DDS; the estimator node, at its
default pairing parameters, is in-process.  What the node accepted is read from its
transition log.  Every wait has a timeout.
"""

from __future__ import annotations

import math

import pytest
from hand_bag import MS, HandBag, S
from rclpy.parameter import Parameter
from ros_util import Spinner, replay_into_node

from irld_ros.bags.demonstrations import BagTruth, read_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.interfaces import (
    ACTION_NOT_FINITE,
    ACTION_WITHOUT_POSE,
    BAD_EPISODE_COMMAND,
    DUPLICATE,
    IMPOSSIBLE_MOVE,
    OUT_OF_ORDER,
    POSE_NOT_FINITE,
    POSE_OFF_MAP,
    POSE_WITHOUT_ACTION,
    WRONG_FRAME,
)
from irld_ros.node.persistence import LOG_NAME, decode_records

pytestmark = [pytest.mark.ros, pytest.mark.slow]

MAP = designed_map()
NEAREST = [Parameter("estimate_pose_noise", value=False)]
"""The nearest-cell reading (on the wrapping designed map the default observation model wraps
a pose off the grid in and keeps impossible moves in their episodes, so these would not occur)."""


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
    offline = read_demonstrations(irregular_bag, estimate_pose_noise=False)
    rejected = offline.stats.rejected
    for reason in (POSE_WITHOUT_ACTION, ACTION_WITHOUT_POSE, IMPOSSIBLE_MOVE, POSE_OFF_MAP):
        assert rejected.get(reason, 0) > 0, f"the bag does not exercise {reason}: {offline.stats.summary()}"
    assert offline.stats.gap_splits > 0

    listener, state_dir = replay_into_node(
        spinner, irregular_bag, offline.tile_map, tmp_path, rate="10", params=NEAREST, client="pairing_test_client"
    )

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


def every_bad_sample_class() -> HandBag:
    """Two episodes with one sample of every class the admission or the pairing refuses."""
    bag = HandBag().command("start").sample(0, (0, 0), 1).sample(S // 2, (0, 1), 1)
    bag.pose(S, (0, 2), frame="odom").action(S, 1, frame="odom")  # wrong frame, both
    bag.pose(3 * S // 2, (0, 2), z=math.nan).action(3 * S // 2, 1)  # a NaN in the pose's z
    bag.pose(2 * S, (0, 2)).action(2 * S, 1, z=math.nan)  # a NaN in the twist's linear.z: the action is unusable
    bag.pose(5 * S // 2, (0, 2)).action(5 * S // 2, 1, angular=math.inf)  # a non-finite angular velocity
    bag.pose(3 * S, (0, 2)).action(3 * S, 1, speed=1e9)  # faster than anyone intends
    bag.pose(7 * S // 2, (0, 99)).action(7 * S // 2, 1)  # off the map
    bag.command("restart")  # not a command
    bag.command("start").sample(10 * S, (2, 2), 1).sample(10 * S, (2, 3), 1)  # duplicate stamps
    bag.sample(19 * S // 2, (2, 3), 1)  # out of order
    bag.sample(21 * S // 2, (2, 3), 1).pose(11 * S, (2, 4)).sample(23 * S // 2, (2, 5), 2)  # a pose without its action
    bag.action(47 * S // 4, 2).sample(12 * S, (5, 5), 2)  # an action without a pose, then an impossible move
    return bag.sample(25 * S // 2, (6, 5), 4).pose(13 * S, (0, 5)).command("end")  # the last pose: no action


def test_every_bad_sample_class_is_refused_alike_offline_and_online(spinner, tmp_path):
    """Admission and pairing are one stream (irld_ros.node.stream): the same transitions, the same counts."""
    truth = BagTruth(MAP, None, {}, GridGeometry(*MAP.shape))
    path = every_bad_sample_class().write(tmp_path / "bad.mcap", truth=truth, period_ns=20 * MS)
    offline = read_demonstrations(path, estimate_pose_noise=False)
    expected = {
        WRONG_FRAME,
        POSE_NOT_FINITE,
        ACTION_NOT_FINITE,
        POSE_OFF_MAP,
        BAD_EPISODE_COMMAND,
        DUPLICATE,
        OUT_OF_ORDER,
        POSE_WITHOUT_ACTION,
        ACTION_WITHOUT_POSE,
        IMPOSSIBLE_MOVE,
    }
    assert set(offline.stats.rejected) == expected, offline.stats.rejected
    assert offline.stats.rejected[ACTION_NOT_FINITE] == 3  # linear.z, angular and the speed

    listener, state_dir = replay_into_node(spinner, path, MAP, tmp_path, rate="1", params=NEAREST, client="bad_samples_client")
    records, _ = decode_records((state_dir / LOG_NAME).read_bytes())
    d = offline.transitions
    assert [(r.s, r.a, r.s_next, r.episode) for r in records] == list(
        zip(d.s.tolist(), d.a.tolist(), d.s_next.tolist(), d.episode.tolist())
    )
    diag = listener.fresh_diag()
    assert diag["pending_poses"] == diag["pending_actions"] == "0"
    node_rejected = {k.removeprefix("rejected."): int(v) for k, v in diag.items() if k.startswith("rejected.") and int(v)}
    assert node_rejected == offline.stats.rejected
