"""The ROS 2 layer, rclpy's side of the library: the nodes' shared pieces, the graph launcher and the ROS
evaluation backend (the nodes themselves are the top-level packages ``sim_node``, ``policy_node``,
``recorder_node`` and ``zenoh_bridge``).

Only this sub-package (and the node packages) may import rclpy; the modules
``cdr``, ``convert``, ``episodes`` and ``params`` do not, so they are tested without a ROS graph.
"""
