"""Bags over Fast DDS: replay into the running node, replay -> record round trip, /clock.

``irld-ros replay`` and ``irld-ros record`` run as subprocesses (ROS_DOMAIN_ID is passed
on); the estimator node and the probes are in-process rclpy nodes.  Every wait has a
timeout.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_util import Listener, Spinner, call_trigger, wait_for

from irld_ros.bags import BagReader, parse_qos
from irld_ros.bags.demonstrations import read_demonstrations, read_truth
from irld_ros.bags.estimate import estimate_bag
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.maps.grid_yaml import map_to_dict

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "bags" / "designed.mcap"
ATOL = {"mle": 1e-9, "ed": 1e-6}
"""MLE is closed-form; ED's optimiser may take another path when the node sums its counts in another order."""


_BOOT = "import sys, irld_ros.cli as c; c.COMMANDS = ('simulate', 'estimate', 'replay', 'record'); sys.exit(c.main(sys.argv[1:]))"


def _cli(*args: str) -> list[str]:
    """``irld-ros ARGS`` through ``irld_ros.cli.main``, registering only the bag subcommands
    (other subcommands' registration may import heavy packages such as torch)."""
    return [sys.executable, "-c", _BOOT, *args]


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(args, env=dict(os.environ), capture_output=True, text=True, timeout=timeout, check=False)


@pytest.fixture
def spinner():
    s = Spinner()
    yield s
    s.close()


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    """A 10-episode designed-map bag (100 s of bag time)."""
    path = tmp_path_factory.mktemp("ros_bags") / "small.mcap"
    simulate_to_bag(SimulationSettings(seed=5, demos=10), path)
    return path


@pytest.mark.parametrize("method", ["mle", "ed"])
@pytest.mark.slow
def test_replaying_the_sample_bag_into_the_node_gives_the_offline_estimate(spinner, tmp_path, method):
    from rclpy.parameter import Parameter

    from irld_ros.ros.estimator_node import EstimatorNode

    offline = estimate_bag(SAMPLE, method, uncertainty="none")
    truth = read_truth(BagReader(SAMPLE))
    map_file = tmp_path / "map.yaml"
    map_file.write_text(yaml.safe_dump(map_to_dict(truth.tile_map), sort_keys=False))
    overrides = [
        Parameter("map_file", value=str(map_file)),
        Parameter("method", value=method),
        Parameter("uncertainty", value="none"),
        Parameter("state_dir", value=str(tmp_path / "state")),
        Parameter("update_on_episode_end", value=False),
        Parameter("diagnostics_period", value=0.2),
    ]
    spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
    client = spinner.node("bag_test_client")
    listener = Listener(client)
    outputs = tmp_path / "outputs"  # irld-ros record of the node's outputs (default prefix /estimator/), a bag directory
    recorder = subprocess.Popen(
        _cli("record", "--out", str(outputs), "--quiet"), env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        replay = _run(_cli("replay", str(SAMPLE), "--rate", "100", "--wait-for-subscribers", "20", "--quiet"), timeout=90)
        assert replay.returncode == 0, replay.stderr
        assert "replayed 1702 messages" in replay.stdout
        _check_node_estimate(listener, client, offline)
        time.sleep(1.0)
    finally:
        recorder.send_signal(signal.SIGINT)
        _, stderr = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, stderr
    bag = BagReader(outputs)
    model = bag.topics["/estimator/person_model"]
    assert model.type == "irld_msgs/msg/PersonModel"
    assert parse_qos(model.offered_qos_profiles)[0].durability == "transient_local"
    last = [m.msg for m in bag.messages([model.name], decode=True)][-1]
    np.testing.assert_allclose(
        np.array(last.probs).reshape(-1, 5, 5), np.array(offline["estimate"]["theta_probs"]), rtol=0, atol=ATOL[method]
    )
    assert list(last.tile_types) == offline["estimate"]["tile_names"] and last.n_transitions == offline["data"]["transitions"]
    # an independent reader, from the definition in the bag alone: every field as the node published it
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from irld_ros.ros.convert import fields_of_person_model

    with AnyReader([outputs], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == model.name]
        read = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)][-1]
    published = fields_of_person_model(listener.person_model[-1])
    assert json.dumps(fields_of_person_model(read), sort_keys=True) == json.dumps(published, sort_keys=True)
    assert read.header.stamp.sec == listener.person_model[-1].header.stamp.sec
    assert "/estimator/capability_map" in bag.topics


def _check_node_estimate(listener, client, offline) -> None:
    """The node accepted as many transitions as the offline read, and fits what offline fits."""
    from ros_util import model_probs

    expected = offline["data"]["transitions"]
    wait_for(
        lambda: listener.diag().get("accepted_transitions") == str(expected),
        30,
        f"the node to accept {expected} transitions (diag: {listener.diag()})",
    )
    n = len(listener.person_model)
    assert call_trigger(client, "/estimator/update_now").success
    msg = wait_for(
        lambda: len(listener.person_model) > n and np.isfinite(listener.person_model[-1].probs).all() and listener.person_model[-1],
        60,
        "an estimate on ~/person_model",
    )
    probs, _, names = model_probs(msg)
    assert names == tuple(offline["estimate"]["tile_names"])
    np.testing.assert_allclose(probs, np.array(offline["estimate"]["theta_probs"]), rtol=0, atol=ATOL[offline["method"]])


@pytest.mark.slow
def test_replay_then_record_round_trip_keeps_transitions_and_latched_qos(small_bag, tmp_path):
    out = tmp_path / "recorded"
    recorder = subprocess.Popen(
        _cli("record", "--out", str(out), "--inputs", "--prefix", "", "--quiet"),
        env=dict(os.environ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        replay = _run(_cli("replay", str(small_bag), "--rate", "50", "--wait-for-subscribers", "30", "--quiet"), timeout=90)
        assert replay.returncode == 0, replay.stderr
        time.sleep(0.5)
    finally:
        recorder.send_signal(signal.SIGINT)
        stdout, stderr = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, stderr
    assert (out / "metadata.yaml").is_file()
    source = read_demonstrations(small_bag)
    recorded = read_demonstrations(out, tile_map=source.tile_map)
    for k in ("s", "a", "s_next", "episode"):
        np.testing.assert_array_equal(getattr(recorded.transitions, k), getattr(source.transitions, k))
    bag = BagReader(out)
    assert {t: i.message_count for t, i in bag.topics.items()} == {t: i.message_count for t, i in BagReader(small_bag).topics.items()}
    assert parse_qos(bag.topics["/map"].offered_qos_profiles)[0].durability == "transient_local"
    assert parse_qos(bag.topics["/human/pose"].offered_qos_profiles)[0].durability == "volatile"


@pytest.mark.slow
def test_replay_rate_topics_remap_and_clock(spinner, small_bag):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    probe = spinner.node("bag_probe")
    markers: list[tuple[float, str]] = []
    clocks: list[int] = []
    lock = threading.Lock()

    def on_marker(m: String) -> None:
        with lock:
            markers.append((time.monotonic(), m.data))

    def on_clock(m: Clock) -> None:
        with lock:
            clocks.append(m.clock.sec * 1_000_000_000 + m.clock.nanosec)

    probe.create_subscription(String, "/renamed/episode", on_marker, 10)
    probe.create_subscription(Clock, "/clock", on_clock, 10)
    bag = BagReader(small_bag)
    rate = 20.0
    args = _cli(
        "replay",
        str(small_bag),
        "--rate",
        str(rate),
        "--topics",
        "human/episode",
        "--remap",
        "/human/episode:=/renamed/episode",
        "--clock",
        "50",
        "--wait-for-subscribers",
        "20",
        "--quiet",
    )
    result = _run(args, timeout=60)
    assert result.returncode == 0, result.stderr
    wait_for(lambda: len(markers) == 20, 10, "20 episode markers on /renamed/episode")
    assert [m for _, m in markers] == ["start", "end"] * 10
    # the first "start" and the last "end" are (bag time) apart / rate in wall time
    first, last = [ns for ns in (m.log_time_ns for m in bag.messages(["/human/episode"]))][::19]
    expected = (last - first) / 1e9 / rate
    assert abs((markers[-1][0] - markers[0][0]) - expected) < 0.25 * expected
    with lock:
        seen = list(clocks)
    assert len(seen) > 10 * expected  # about 50 Hz while waiting
    assert all(b >= a for a, b in zip(seen[:-1], seen[1:]))
    assert bag.start_ns <= seen[0] and seen[-1] <= bag.end_ns


def test_replay_of_a_missing_topic_fails_with_one_line(small_bag):
    result = _run(_cli("replay", str(small_bag), "--topics", "nope"), timeout=30)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "has no topic 'nope'" in result.stderr


def test_record_stops_after_duration_with_a_finished_bag(tmp_path):
    out = tmp_path / "quiet.mcap"
    result = _run(_cli("record", "--out", str(out), "--topics", "/nobody/publishes/this", "--duration", "0.5", "--quiet"), timeout=30)
    assert result.returncode == 0, result.stderr
    assert "recorded 0 messages on 0 topics" in result.stdout
    assert BagReader(out).topics == {} and [p.name for p in tmp_path.iterdir()] == ["quiet.mcap"]


def _interruptible() -> None:
    """In the child before exec: SIGINT back to its default, so that Python turns it into
    KeyboardInterrupt as at a terminal (a suite started in the background, ``cmd &``, has
    SIGINT ignored, and an ignored signal stays ignored across exec)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_replay_loop_repeats_until_interrupted(spinner, small_bag):
    from std_msgs.msg import String

    probe = spinner.node("loop_probe")
    markers: list[str] = []
    probe.create_subscription(String, "/human/episode", lambda m: markers.append(m.data), 100)
    proc = subprocess.Popen(
        _cli("replay", str(small_bag), "--rate", "200", "--loop", "--topics", "human/episode", "--wait-for-subscribers", "20", "--quiet"),
        env=dict(os.environ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_interruptible,
    )
    try:
        wait_for(lambda: len(markers) > 40, 30, "more than two passes of 20 episode markers")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, stderr = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()  # a replay left looping would publish into every later test of the session
            proc.communicate()
            pytest.fail("replay --loop was still running 20 s after SIGINT")
    assert proc.returncode == 130 and "interrupted" in stderr
    assert markers[:40] == ["start", "end"] * 20
