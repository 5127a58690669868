"""ROS-free core of irld_ros: grid worlds, dynamics, soft value iteration, estimators.

Imports numpy, scipy and (for the neural method only) torch; never rclpy.
"""
