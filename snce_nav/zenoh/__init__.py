"""The Zenoh layer: ROS 2's wire dialects over Zenoh (``dialect``), session configuration and authentication
(``session``), the keys and codecs of a lane (``wire``) and its endpoints, and on top of them the lanes server,
the bridge's forwarding, ``snce-nav serve`` as a child process and the remote evaluator (the command itself
is ``snce_nav.cli.serve``).

Nothing in this sub-package imports rclpy: a client machine needs only ``eclipse-zenoh``, numpy and
snce_nav's core. The rclpy side of the link is the bridge node, ``zenoh_bridge.node``.
"""
