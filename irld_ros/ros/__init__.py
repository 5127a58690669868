"""Everything that imports rclpy: the estimator node, its lifecycle variant, conversions.

``settings``, ``buffers``, ``persistence`` and ``capability`` are ROS-free and importable
without rclpy; import the node modules explicitly (``irld_ros.ros.estimator_node``).
"""
