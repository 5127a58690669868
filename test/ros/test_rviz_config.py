"""The shipped RViz config (launch/rviz/estimator.rviz) shows what the node publishes.

Every display's topic, the message type its RViz class reads and the QoS it asks for are
checked against a running estimator node over Fast DDS (its publishers' names, types and
offered QoS) and against ``irld_ros.interfaces``; the file is installed with the package.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from ros_util import Spinner, wait_for

from irld_ros import interfaces as I
from irld_ros.ros.estimator_node import EstimatorNode

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "launch" / "rviz" / "estimator.rviz"
TYPE_OF_CLASS = {
    "rviz_default_plugins/Map": "nav_msgs/msg/OccupancyGrid",
    "rviz_default_plugins/MarkerArray": "visualization_msgs/msg/MarkerArray",
    "rviz_default_plugins/Pose": "geometry_msgs/msg/PoseStamped",
}
"""The message type each RViz display class subscribes to (rviz_default_plugins, Jazzy)."""


def displays() -> list[dict]:
    """The displays of the config that subscribe to a topic."""
    config = yaml.safe_load(CONFIG.read_text())
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"] == "map"
    return [d for d in config["Visualization Manager"]["Displays"] if "Topic" in d]


def test_the_config_shows_the_capability_map_its_std_the_markers_and_the_person():
    topics = {d["Topic"]["Value"]: d["Class"] for d in displays()}
    ours = {"/estimator/" + t.name.removeprefix("~/"): t.type for t in (I.CAPABILITY_MAP, I.CAPABILITY_STD, I.MARKERS)}
    ours["/" + I.POSE.name] = I.POSE.type
    assert {name: TYPE_OF_CLASS[cls] for name, cls in topics.items()} == ours
    for d in displays():
        latched = d["Topic"]["Value"] != "/" + I.POSE.name
        assert d["Topic"]["Durability Policy"] == ("Transient Local" if latched else "Volatile"), d["Name"]
        # the person's pose from a tracker (SensorDataQoS) or the contract's reliable writer: best effort hears both
        assert d["Topic"]["Reliability Policy"] == ("Reliable" if latched else "Best Effort"), d["Name"]
    setup = (ROOT / "setup.py").read_text()
    assert 'glob("launch/rviz/*.rviz")' in setup


def test_every_topic_of_the_config_is_one_the_running_node_publishes_with_that_type_and_qos(tmp_path):
    spinner = Spinner()
    try:
        overrides = [Parameter("map_file", value="designed"), Parameter("state_dir", value=str(tmp_path / "state"))]
        spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
        probe = spinner.node("rviz_probe")
        wanted = {d["Topic"]["Value"]: d for d in displays() if d["Topic"]["Value"].startswith("/estimator/")}
        wait_for(lambda: wanted.keys() <= dict(probe.get_topic_names_and_types()).keys(), 10, f"the node's topics {sorted(wanted)}")
        time.sleep(0.2)
        types = dict(probe.get_topic_names_and_types())
        for name, display in wanted.items():
            assert types[name] == [TYPE_OF_CLASS[display["Class"]]], name
            (offer,) = probe.get_publishers_info_by_topic(name)
            assert (
                offer.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                and offer.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            )
    finally:
        spinner.close()
