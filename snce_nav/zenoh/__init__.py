"""The Zenoh layer: ROS 2's wire dialects over Zenoh (``dialect``), session configuration and authentication
(``session``), and on top of them the headless serve command and the remote evaluator.

Nothing in this sub-package imports rclpy: a client machine needs only ``eclipse-zenoh``, numpy and
snce_nav's core. The rclpy side of the link is the bridge node, ``snce_nav.ros.zenoh_bridge``.
"""
