"""The estimator node's logic without rclpy: settings, pairing state, the transition
buffer, the update worker, persistence, the capability map and the parameter docs.

Everything here is unit-tested without DDS; :mod:`irld_ros.ros` wires it to rclpy.
"""
