"""irld_ros: Inverse Reinforcement Learning for Dynamics on ROS 2.

Watch a person pursue a known goal, infer the dynamics of their movement that nobody
observed directly, and publish a capability map for robot planners.

``irld_ros.core`` is ROS-free (numpy / scipy / torch); ``irld_ros.ros`` holds the rclpy
nodes; ``irld_ros.bags`` reads and writes rosbag2-compatible MCAP.
"""

__version__ = "0.1.0"
