"""rclpy node around snce_nav.policies (subscribes crowd state, publishes cmd_vel).

The node itself arrives with the ROS 2 layer (issue 5); this package is in place so the layout,
setup.py and colcon see the final shape. Nothing here is run yet.
"""
