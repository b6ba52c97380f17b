"""rclpy node around snce_nav.sim: publishes crowd state, episode status, odometry, goal and clock; serves
resets (see sim_node.node). Run it as ``sim_node`` (pip) or ``ros2 run snce_nav sim_node`` (colcon)."""
