"""rclpy node that records the graph's episodes to a rosbag2 bag (see recorder_node.node). Run it as
``recorder_node`` (pip) or ``ros2 run snce_nav recorder_node`` (colcon)."""
