"""rclpy node around snce_nav.policies: subscribes crowd state, publishes cmd_vel (see policy_node.node).
Run it as ``policy_node`` (pip) or ``ros2 run snce_nav policy_node`` (colcon)."""
