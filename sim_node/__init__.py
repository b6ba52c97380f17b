"""rclpy node around snce_nav.sim (publishes crowd state, odometry, goal, clock; serves resets).

The node itself arrives with the ROS 2 layer (issue 5); this package is in place so the layout,
setup.py and colcon see the final shape. Nothing here is run yet.
"""
