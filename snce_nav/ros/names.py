"""Topic and service names of the graph, relative so that a namespace (``--ros-args -r __ns:=/robot1``) moves
the whole graph; in the root namespace they resolve to the names the bags use (``snce_nav.data.conventions``).
"""
from __future__ import annotations

from snce_nav.data.conventions import TOPIC_CMD_VEL, TOPIC_CROWD_STATE, TOPIC_EPISODE_STATUS

CROWD_STATE = TOPIC_CROWD_STATE.lstrip("/")  # snce_nav_msgs/msg/CrowdState, every step
EPISODE_STATUS = TOPIC_EPISODE_STATUS.lstrip("/")  # snce_nav_msgs/msg/EpisodeStatus, at reset and at the end
CMD_VEL = TOPIC_CMD_VEL.lstrip("/")  # geometry_msgs/msg/Twist (or TwistStamped)
ODOM = "odom"  # nav_msgs/msg/Odometry, every step
MARKERS = "crowd/markers"  # visualization_msgs/msg/MarkerArray, throttled (markers_rate)
PEOPLE = "people"  # geometry_msgs/msg/PoseArray, every step (sim_node with interface standard)
GOAL_POSE = "goal_pose"  # geometry_msgs/msg/PoseStamped, once per episode (latched)
CLOCK = "/clock"  # rosgraph_msgs/msg/Clock, every step (absolute: rclpy's time source listens there)
RESET_SERVICE = "crowd/reset"  # snce_nav_msgs/srv/ResetEpisode
