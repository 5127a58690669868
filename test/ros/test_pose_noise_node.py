"""The observation model in the node: noisy poses replayed over Fast DDS give the offline fit.

A designed-map bag with pose noise 0.3 m (0.3 cell widths) at 2 Hz is replayed at 100x by
``irld-ros replay`` (a subprocess) into an in-process estimator node with
``pose_noise_std:=0.3``; one ``~/update_now`` then fits EM over the hidden cells from the
node's own log of poses.  The published parameters equal the offline
``run_bag(pose_noise_std=0.3)`` fit of the same bag, and the land error stays within 2x of
the noise-free fit where the nearest-cell reading is far off.  The same poses recorded as
PoseWithCovarianceStamped (covariance 0.09 m^2 in x and y) give the same fit with
``pose_with_covariance:=true`` and no ``pose_noise_std``, offline and in the node.
"""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_util import Spinner, call_trigger, model_probs, replay_into_node, wait_for

from irld_ros.bags import BagReader, BagWriter
from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.estimate import bag_config, fit_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.metrics import tile_tv
from irld_ros.interfaces import POSE_WITH_COVARIANCE_TYPE
from irld_ros.node.persistence import LOG_NAME, decode_records

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NOISE = 0.3


@pytest.fixture(scope="module")
def noisy_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("pose_noise_node") / "noisy.mcap"
    simulate_to_bag(SimulationSettings(map="designed", seed=0, demos=30, pose_noise=NOISE), path)
    return path


@pytest.fixture(scope="module")
def covariance_bag(noisy_bag):
    """The noisy bag with ``human/pose`` rewritten as PoseWithCovarianceStamped (variance NOISE**2 in x and y)."""
    path = noisy_bag.with_name("covariance.mcap")
    source = BagReader(noisy_bag)
    writer = BagWriter(path)
    for name, info in source.topics.items():
        kind = POSE_WITH_COVARIANCE_TYPE if name == "/human/pose" else info.type
        writer.add_topic(name, kind, info.offered_qos_profiles)
    for name, entries in source.metadata.items():
        if name != "rosbag2":
            writer.add_metadata(name, entries)
    for m in source.messages(decode=True):
        if m.topic == "/human/pose":
            p = m.msg.pose.position
            covariance = [0.0] * 36
            covariance[0] = covariance[7] = NOISE**2
            header = {"stamp": {"sec": m.msg.header.stamp.sec, "nanosec": m.msg.header.stamp.nanosec}, "frame_id": m.msg.header.frame_id}
            pose = {"position": {"x": p.x, "y": p.y, "z": p.z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
            writer.write(m.topic, {"header": header, "pose": {"pose": pose, "covariance": covariance}}, log_time_ns=m.log_time_ns)
        else:
            writer.write(m.topic, m.data, log_time_ns=m.log_time_ns)
    writer.close()
    return path


@pytest.fixture
def spinner():
    s = Spinner()
    yield s
    s.close()


def _offline(bag, pose_noise_std=0.0, estimate_pose_noise=True):
    """The offline ED fit of a bag (``irld-ros estimate``'s): (demonstrations, estimate)."""
    demos = read_demonstrations(bag, pose_noise_std=pose_noise_std, estimate_pose_noise=estimate_pose_noise)
    return demos, fit_demonstrations(demos, bag_config(demos, "ed"))[1]


def _node_fit(spinner, bag, tile_map, tmp_path, params):
    listener, state_dir = replay_into_node(spinner, bag, tile_map, tmp_path, rate="100", params=params, client="pose_noise_client")
    seen = len(listener.person_model)
    assert call_trigger(spinner.node("pose_noise_caller"), "/estimator/update_now", timeout=60).success
    wait_for(lambda: len(listener.person_model) > seen, 120, "the estimate of the update", detail=listener.diag)
    records, _ = decode_records((state_dir / LOG_NAME).read_bytes())
    return model_probs(listener.person_model[-1])[0], records


def test_the_node_fits_noisy_poses_as_the_offline_observation_model(noisy_bag, spinner, tmp_path):
    demos, offline = _offline(noisy_bag, NOISE)
    exact = _offline(noisy_bag, estimate_pose_noise=False)[1]  # every pose in its nearest cell
    truth = demos.truth.true_probs
    land = demos.tile_map.tile_names.index("land")
    assert tile_tv(exact.probs, truth)[land] > 2 * tile_tv(offline.probs, truth)[land]  # the model matters here

    probs, records = _node_fit(spinner, noisy_bag, demos.tile_map, tmp_path, [Parameter("pose_noise_std", value=NOISE)])
    np.testing.assert_allclose(probs, offline.probs, rtol=0, atol=1e-6)
    assert all(np.isfinite(r.pose.x) and np.isfinite(r.pose_next.y) for r in records)  # the log keeps every pose


def test_by_default_the_node_estimates_the_noise_as_the_offline_fit_does(noisy_bag, spinner, tmp_path):
    demos, offline = _offline(noisy_bag)  # the defaults: the noise estimated from the poses
    assert offline.extra["em_rounds"] > 0 and 0.5 * NOISE < offline.extra["pose_noise_std"] < 1.5 * NOISE
    probs, _ = _node_fit(spinner, noisy_bag, demos.tile_map, tmp_path, [])
    np.testing.assert_allclose(probs, offline.probs, rtol=0, atol=1e-6)


def test_poses_with_covariance_set_their_own_noise(noisy_bag, covariance_bag, spinner, tmp_path):
    reference = _offline(noisy_bag, NOISE)[1]
    offline, estimate = _offline(covariance_bag)  # no pose_noise_std: the covariances turn the model on
    assert offline.episodes and all(np.allclose(ep.stds, NOISE) for ep in offline.episodes)
    np.testing.assert_allclose(estimate.probs, reference.probs, rtol=0, atol=1e-9)

    params = [Parameter("pose_with_covariance", value=True)]
    probs, records = _node_fit(spinner, covariance_bag, offline.tile_map, tmp_path, params)
    np.testing.assert_allclose(probs, reference.probs, rtol=0, atol=1e-6)
    assert all(abs(r.pose.std - NOISE) < 1e-12 for r in records)
