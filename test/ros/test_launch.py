"""The launch files: both declare the same arguments, are installed, and (where the launch
packages are importable) load and start the node, whose capability map arrives over DDS."""

from __future__ import annotations

import ast
import importlib.util
import os
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAUNCH_PY = ROOT / "launch" / "estimator.launch.py"
LAUNCH_XML = ROOT / "launch" / "estimator.launch.xml"
HAVE_LAUNCH = all(importlib.util.find_spec(m) is not None for m in ("launch", "launch_ros"))
NO_LAUNCH = "launch and launch_ros are not installed (they are not on PyPI; a ROS 2 Jazzy machine has them)"


def _py_arguments() -> dict[str, str]:
    """name -> default of every DeclareLaunchArgument in the Python launch file (read with ast)."""
    out = {}
    for node in ast.walk(ast.parse(LAUNCH_PY.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "DeclareLaunchArgument":
            name = node.args[0].value
            default = next(k.value for k in node.keywords if k.arg == "default_value")
            out[name] = default.value if isinstance(default, ast.Constant) else "<computed>"
    return out


def test_python_and_xml_launch_files_declare_the_same_arguments():
    py = _py_arguments()
    xml = {a.get("name"): a.get("default") for a in ET.parse(LAUNCH_XML).getroot().iter("arg")}
    names = {"namespace", "node_name", "map_file", "params_file", "use_sim_time", "lifecycle", "log_level", "fastdds_profile"}
    assert set(py) == set(xml) == names
    for name, default in py.items():
        if default != "<computed>":
            assert xml[name] == default, name
    assert xml["params_file"].endswith("/config/estimator.yaml")
    assert xml["fastdds_profile"].endswith("/config/fastdds_estimator.xml")


def test_launch_files_give_the_node_the_participant_profile_and_it_outlasts_fast_ddss_default_lease():
    from ros_util import FASTDDS_PROFILE, PROFILE_ENV, fastdds_lease_s

    for node in ET.parse(LAUNCH_XML).getroot().iter("node"):
        env = {e.get("name"): e.get("value") for e in node.iter("env")}
        assert env == dict.fromkeys(PROFILE_ENV, "$(var fastdds_profile)"), env
    source = LAUNCH_PY.read_text()
    assert all(f'"{name}": profile' in source for name in PROFILE_ENV) and '"additional_env"' in source
    assert 'glob("config/*.xml")' in (ROOT / "setup.py").read_text()
    assert fastdds_lease_s(FASTDDS_PROFILE) > 20.0  # Fast DDS's default leaseDuration (DiscoverySettings)


def test_launch_files_are_installed_and_start_the_packages_executable():
    setup = (ROOT / "setup.py").read_text()
    assert '"share/" + package_name + "/launch"' in setup and 'glob("launch/*.launch.*")' in setup
    nodes = list(ET.parse(LAUNCH_XML).getroot().iter("node"))
    assert {(n.get("pkg"), n.get("exec")) for n in nodes} == {("irld_ros", "estimator")}
    assert "--lifecycle" in {n.get("args") for n in nodes}
    assert '"estimator = irld_ros.ros.estimator_node:main"' in setup


RUNNER = """
import sys
import launch
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import AnyLaunchDescriptionSource
args = dict(a.split(":=", 1) for a in sys.argv[2:])
include = IncludeLaunchDescription(AnyLaunchDescriptionSource(sys.argv[1]), launch_arguments=args.items())
service = launch.LaunchService(argv=[])
service.include_launch_description(launch.LaunchDescription([include]))
sys.exit(service.run())
"""
"""What ``ros2 launch FILE k:=v ...`` does: a LaunchService in its own process's main thread."""


@pytest.mark.ros
@pytest.mark.skipif(not HAVE_LAUNCH, reason=NO_LAUNCH)
@pytest.mark.parametrize("launch_file", [LAUNCH_PY, LAUNCH_XML], ids=["py", "xml"])
def test_launch_starts_the_node_in_a_namespace(launch_file, tmp_path):
    import rclpy
    from nav_msgs.msg import OccupancyGrid
    from ros_util import wait_for

    from irld_ros import interfaces
    from irld_ros.ros.convert import rclpy_qos

    args = ["namespace:=/launched", "map_file:=designed", f"params_file:={ROOT / 'config' / 'estimator.yaml'}"]
    env = dict(os.environ, ROS_HOME=str(tmp_path))
    proc = subprocess.Popen(
        [sys.executable, "-c", RUNNER, str(launch_file), *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    rclpy.init()
    try:
        probe = rclpy.create_node("launch_probe")
        got: list[OccupancyGrid] = []
        probe.create_subscription(OccupancyGrid, "/launched/estimator/capability_map", got.append, rclpy_qos(interfaces.LATCHED))
        wait_for(lambda: rclpy.spin_once(probe, timeout_sec=0.1) or bool(got), 30, "the launched node's capability map")
        assert got[0].info.width == 7
    finally:
        rclpy.try_shutdown()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "process has finished cleanly" in out, out


FILTER_PY = ROOT / "launch" / "capability_filter.launch.py"


def _filter_nodes() -> dict[str, dict]:
    """executable -> {"package", "name", "parameters"} of each Node in capability_filter.launch.py (read with ast)."""
    out = {}
    for node in ast.walk(ast.parse(FILTER_PY.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "Node":
            kw = {k.arg: k.value for k in node.keywords}
            params = {}
            for key, value in zip(kw["parameters"].elts[0].keys, kw["parameters"].elts[0].values):
                params[key.value] = ast.literal_eval(value) if isinstance(value, (ast.Constant, ast.List)) else ast.unparse(value)
            out[kw["executable"].value] = {"package": kw["package"].value, "name": kw["name"].value, "parameters": params}
    return out


def test_the_nav2_filter_launch_points_a_keepout_filter_info_server_at_the_capability_mask():
    from irld_ros import interfaces as I

    nodes = _filter_nodes()
    server, manager = nodes["costmap_filter_info_server"], nodes["lifecycle_manager"]
    assert (server["package"], manager["package"]) == ("nav2_map_server", "nav2_lifecycle_manager")
    p = server["parameters"]
    assert p["type"] == "KEEPOUT_FILTER" and "KEEPOUT_FILTER = 0" in FILTER_PY.read_text()  # nav2 filter_values.hpp
    assert (p["base"], p["multiplier"]) == (0.0, 1.0)  # mask value v -> v: the capability value itself
    assert p["mask_topic"] == "LaunchConfiguration('mask_topic')" and p["filter_info_topic"] == "LaunchConfiguration('filter_info_topic')"
    defaults = {
        n.args[0].value: next(k.value.value for k in n.keywords if k.arg == "default_value")
        for n in ast.walk(ast.parse(FILTER_PY.read_text()))
        if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "DeclareLaunchArgument"
    }
    assert defaults["mask_topic"] == "/estimator/" + I.CAPABILITY_MAP_FINE.name.removeprefix("~/")
    assert manager["parameters"]["node_names"] == [server["name"]] and manager["parameters"]["autostart"] is True
    # the mask's values and QoS are nav2's: 0 free, 100 lethal, -1 unknown, latched as map_server publishes masks
    assert (I.FREE, I.CANNOT_MOVE, I.UNKNOWN) == (0, 100, -1)
    assert I.CAPABILITY_MAP_FINE.qos == I.CAPABILITY_MAP.qos == I.LATCHED and I.LATCHED.durability == "transient_local"
    assert I.CAPABILITY_MAP_FINE.type == "nav_msgs/msg/OccupancyGrid"
