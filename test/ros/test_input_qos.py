"""Inputs from reliable and best-effort publishers over Fast DDS, and the standard QoS overrides.

The node's pose and action readers are best effort (``irld_ros.interfaces.SAMPLE_READER``),
so both a reliable publisher (the contract, ``irld-ros simulate``, bags) and a tracker's
best-effort one (SensorDataQoS, ``ros2 topic pub --qos-reliability best_effort``) are
matched and heard; ``qos_overrides.<topic>.subscription.reliability`` makes them reliable.
Rejected inputs are logged, throttled, on /rosout.
"""

from __future__ import annotations

import threading
import time

import pytest
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from ros_util import Listener, Spinner, wait_for

from irld_ros import interfaces as I
from irld_ros.core.geometry import GridGeometry
from irld_ros.node.throttle import DEFAULT_PERIOD_S
from irld_ros.ros.convert import rclpy_qos
from irld_ros.ros.estimator_node import EstimatorNode

pytestmark = pytest.mark.ros

WRITERS = {"reliable": rclpy_qos(I.SAMPLE_WRITER), "best_effort": qos_profile_sensor_data}


@pytest.fixture
def spinner():
    spinner = Spinner()
    yield spinner
    spinner.close()


def estimator(spinner: Spinner, ns: str, tmp_path, *extra: Parameter) -> EstimatorNode:
    overrides = [Parameter("map_file", value="designed"), Parameter("state_dir", value=str(tmp_path / ns.strip("/"))), *extra]
    overrides.append(Parameter("diagnostics_period", value=0.1))
    return spinner.add(EstimatorNode(namespace=ns, context=spinner.context, parameter_overrides=overrides))


def pose(frame: str = "map", stamp_ns: int = 0) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.pose.position.x, msg.pose.position.y = GridGeometry(7, 7).cell_center(3, 1)
    msg.pose.orientation.w = 1.0
    return msg


@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_poses_of_a_reliable_and_of_a_best_effort_publisher_are_heard(writer, spinner, tmp_path):
    ns = f"/qos_{writer}"
    node = estimator(spinner, ns, tmp_path)
    client = spinner.node(f"tracker_{writer}")
    listener = Listener(client, f"{ns}/estimator")
    pub = client.create_publisher(PoseStamped, f"{ns}/{I.POSE.name}", WRITERS[writer])
    wait_for(lambda: pub.get_subscription_count() == 1, 10, f"the node's pose reader to match a {writer} publisher")
    clock = node.get_clock()
    published = 0

    def heard() -> int:
        return int(listener.diag().get("received.pose", "0"))

    def publish_until_heard() -> bool:
        nonlocal published
        pub.publish(pose(stamp_ns=clock.now().nanoseconds))  # best effort: keep sending until one arrives
        published += 1
        return heard() > 0

    wait_for(publish_until_heard, 10, f"a pose from the {writer} publisher in the node's diagnostics", interval=0.05)
    assert 0 < heard() <= published


def test_qos_overrides_set_the_readers_reliability(spinner, tmp_path):
    ns = "/qos_override"
    key = f"qos_overrides.{ns}/{I.POSE.name}.subscription.reliability"
    node = estimator(spinner, ns, tmp_path, Parameter(key, value="reliable"))
    assert node.get_parameter(key).value == "reliable"
    probe = spinner.node("qos_probe")

    def reliability(topic: str) -> ReliabilityPolicy | None:
        infos = [i for i in probe.get_subscriptions_info_by_topic(topic) if i.node_namespace == ns]
        return infos[0].qos_profile.reliability if infos else None

    wait_for(lambda: reliability(f"{ns}/{I.POSE.name}") is not None, 10, "the node's pose reader in the graph")
    wait_for(lambda: reliability(f"{ns}/{I.ACTION.name}") is not None, 10, "the node's action reader in the graph")
    assert reliability(f"{ns}/{I.POSE.name}") == ReliabilityPolicy.RELIABLE  # overridden
    assert reliability(f"{ns}/{I.ACTION.name}") == ReliabilityPolicy.BEST_EFFORT  # default
    # a best-effort publisher no longer matches the overridden reader; a reliable one does
    best_effort = probe.create_publisher(PoseStamped, f"{ns}/{I.POSE.name}", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    reliable = probe.create_publisher(PoseStamped, f"{ns}/{I.POSE.name}", WRITERS["reliable"])
    wait_for(lambda: reliable.get_subscription_count() == 1, 10, "the reliable publisher to match")
    assert best_effort.get_subscription_count() == 0


def test_rejected_inputs_are_logged_once_per_reason_with_the_count(spinner, tmp_path):
    ns = "/qos_rejections"
    node = estimator(spinner, ns, tmp_path)
    client = spinner.node("wrong_frame_tracker")
    lines: list[str] = []
    lock = threading.Lock()

    def on_log(msg: Log) -> None:
        if msg.name.endswith("qos_rejections.estimator") and "rejected" in msg.msg:
            with lock:
                lines.append(msg.msg)

    client.create_subscription(Log, "/rosout", on_log, 100)
    listener = Listener(client, f"{ns}/estimator")
    pub = client.create_publisher(PoseStamped, f"{ns}/{I.POSE.name}", qos_profile_sensor_data)
    wait_for(lambda: pub.get_subscription_count() == 1, 10, "the node's pose reader to match")
    clock = node.get_clock()

    def rejected() -> int:
        return int(listener.diag().get(f"rejected.{I.WRONG_FRAME}", "0"))

    def publish_until(n: int):
        def step() -> bool:
            pub.publish(pose(frame="odom", stamp_ns=clock.now().nanoseconds))
            return rejected() >= n

        return step

    started = time.monotonic()
    wait_for(publish_until(50), 30, "50 wrong-frame poses counted", interval=0.01)
    elapsed = time.monotonic() - started
    wait_for(lambda: lines, 5, "a log line of the rejections")
    with lock:
        assert I.REJECTION_REASONS[I.WRONG_FRAME] in lines[0] and I.WRONG_FRAME in lines[0]
        assert len(lines) <= 1 + elapsed // DEFAULT_PERIOD_S, lines  # one line per reason per period, not one per rejection
