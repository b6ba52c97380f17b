"""The ROS 2 layer: nodes' shared pieces, the recorder node, the graph launcher and the ROS evaluation backend.

Only this sub-package (and the node packages ``sim_node`` and ``policy_node``) may import rclpy; the modules
``cdr``, ``convert``, ``episodes`` and ``params`` do not, so they are tested without a ROS graph.
"""
