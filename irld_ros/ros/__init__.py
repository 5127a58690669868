"""The rclpy wiring of the estimator: the plain and lifecycle nodes, their subscriptions,
publishers, services and parameters, message conversions, replay, record and the demo.

The node's logic without rclpy (settings, ingest, the update worker, persistence, the
capability map) is in :mod:`irld_ros.node`; import the node modules explicitly
(``irld_ros.ros.estimator_node``).
"""
