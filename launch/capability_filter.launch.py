"""nav2 keepout-filter wiring for the capability map: ``ros2 launch irld_ros capability_filter.launch.py``.

Starts nav2's ``costmap_filter_info_server`` (nav2_map_server) pointed at the estimator's
latched capability map, and a lifecycle manager that brings it up.  A costmap then uses
the person's capabilities with no code: add ``nav2_costmap_2d::KeepoutFilter`` to its
``filters`` with ``filter_info_topic`` = this file's ``filter_info_topic`` (docs/maps.md).

The capability map is already in the keepout filter's value convention (nav2
``filter_values.hpp`` type 0, base 0, multiplier 1): 0 = the person moves reliably (free),
100 = cannot move (lethal), values between become costs ``round(v * 254 / 100)``, and -1
(unknown) cells are left to the costmap's other layers.

Arguments (``--show-args``):

- ``mask_topic``: the mask, default ``/estimator/capability_map_fine`` (a building map's
  capability on its nav2 grid; ``/estimator/capability_map`` for a map on the person grid);
- ``filter_info_topic``: where the filter info is published (default ``/person_filter_info``);
- ``use_sim_time``: take time from ``/clock``.
"""

from __future__ import annotations

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

KEEPOUT_FILTER = 0
"""nav2_costmap_2d ``KEEPOUT_FILTER`` (filter_values.hpp)."""


def generate_launch_description() -> LaunchDescription:
    """The filter info server for the capability mask and its lifecycle manager."""
    use_sim_time = ParameterValue(LaunchConfiguration("use_sim_time"), value_type=bool)
    return LaunchDescription(
        [
            DeclareLaunchArgument("mask_topic", default_value="/estimator/capability_map_fine", description="capability mask topic"),
            DeclareLaunchArgument("filter_info_topic", default_value="/person_filter_info", description="CostmapFilterInfo topic"),
            DeclareLaunchArgument("use_sim_time", default_value="false", description="use /clock as the nodes' time"),
            Node(
                package="nav2_map_server",
                executable="costmap_filter_info_server",
                name="capability_filter_info_server",
                output="screen",
                parameters=[
                    {
                        "type": KEEPOUT_FILTER,
                        "filter_info_topic": LaunchConfiguration("filter_info_topic"),
                        "mask_topic": LaunchConfiguration("mask_topic"),
                        "base": 0.0,
                        "multiplier": 1.0,
                        "use_sim_time": use_sim_time,
                    }
                ],
            ),
            Node(
                package="nav2_lifecycle_manager",
                executable="lifecycle_manager",
                name="lifecycle_manager_capability_filter",
                output="screen",
                parameters=[{"autostart": True, "node_names": ["capability_filter_info_server"], "use_sim_time": use_sim_time}],
            ),
        ]
    )
