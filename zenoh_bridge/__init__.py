"""rclpy node that bridges the graph's topics and reset service between DDS and Zenoh (see zenoh_bridge.node).
Run it as ``zenoh_bridge`` (pip) or ``ros2 run snce_nav zenoh_bridge`` (colcon)."""
