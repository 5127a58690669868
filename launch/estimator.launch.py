"""Launch the irld_ros estimator: ``ros2 launch irld_ros estimator.launch.py``.

Arguments (``ros2 launch irld_ros estimator.launch.py --show-args``):

- ``namespace``: the person's namespace (``/person1``); inputs are read relative to it.
- ``node_name``: the node's name (default ``estimator``).
- ``map_file``: a map YAML file or a built-in map name; empty = the ``map`` and ``goal`` topics.
- ``params_file``: a ``ros__parameters`` file (default: the package's ``config/estimator.yaml``,
  whose ``/**:`` key applies to any node name).
- ``use_sim_time``: take time from ``/clock`` (replayed bags, simulators).
- ``lifecycle``: start the managed (lifecycle) variant, for nav2's lifecycle manager.
- ``log_level``: the node's logger level.
- ``fastdds_profile``: the Fast DDS XML profile of the node's participant, given to it as
  ``FASTRTPS_DEFAULT_PROFILES_FILE`` (and ``FASTDDS_DEFAULT_PROFILES_FILE``); default: the
  package's ``config/fastdds_estimator.xml``, a 60 s participant lease, so that a node paused
  longer than Fast DDS's default 20 s lease is not dropped by its writers with the samples
  it had not acknowledged.  Empty: Fast DDS's defaults.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description() -> LaunchDescription:
    """The estimator node (plain or lifecycle) with the arguments above."""
    share = get_package_share_directory("irld_ros")
    default_params = os.path.join(share, "config", "estimator.yaml")
    default_profile = os.path.join(share, "config", "fastdds_estimator.xml")
    args = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node (one per person)"),
        DeclareLaunchArgument("node_name", default_value="estimator", description="name of the node"),
        DeclareLaunchArgument("map_file", default_value="", description="map YAML file or built-in map name; empty: map and goal topics"),
        DeclareLaunchArgument("params_file", default_value=default_params, description="ros__parameters YAML file"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="use /clock as the node's time"),
        DeclareLaunchArgument("lifecycle", default_value="false", description="start the lifecycle (managed) variant"),
        DeclareLaunchArgument("log_level", default_value="info", description="logger level of the node"),
        DeclareLaunchArgument(
            "fastdds_profile", default_value=default_profile, description="Fast DDS XML profile of the node's participant (its lease)"
        ),
    ]
    profile = LaunchConfiguration("fastdds_profile")
    parameters = [
        LaunchConfiguration("params_file"),
        {
            "use_sim_time": ParameterValue(LaunchConfiguration("use_sim_time"), value_type=bool),
            "map_file": ParameterValue(LaunchConfiguration("map_file"), value_type=str),
        },
    ]
    common = {
        "package": "irld_ros",
        "executable": "estimator",
        "name": LaunchConfiguration("node_name"),
        "namespace": LaunchConfiguration("namespace"),
        "parameters": parameters,
        "ros_arguments": ["--log-level", LaunchConfiguration("log_level")],
        "output": "screen",
        "emulate_tty": True,
        "additional_env": {"FASTRTPS_DEFAULT_PROFILES_FILE": profile, "FASTDDS_DEFAULT_PROFILES_FILE": profile},
    }
    lifecycle = LaunchConfiguration("lifecycle")
    return LaunchDescription(
        [
            *args,
            Node(condition=UnlessCondition(lifecycle), **common),
            LifecycleNode(condition=IfCondition(lifecycle), arguments=["--lifecycle"], **common),
        ]
    )
