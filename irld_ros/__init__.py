"""irld_ros: Inverse Reinforcement Learning for Dynamics on ROS 2.

Watch a person pursue a known goal, infer the dynamics of their movement that nobody
observed directly, and publish a capability map for robot planners.

``irld_ros.core`` is ROS-free (numpy / scipy / torch); ``irld_ros.node`` is the node's
logic without rclpy and ``irld_ros.ros`` its rclpy wiring; ``irld_ros.bags`` reads and
writes rosbag2-compatible MCAP; ``irld_ros.interfaces`` names topics, QoS and codes.
"""

__version__ = "0.1.0"
