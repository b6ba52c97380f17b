"""How simulator quantities map onto ROS 2 messages: topic names, frame, and action <-> Twist.

Actions are (T, 2) arrays. Their meaning depends on the robot's kinematics (CrowdNav's two action spaces):

- holonomic: (vx, vy), a world-frame velocity. On `geometry_msgs/Twist` this is
  linear.x = vx, linear.y = vy (world frame `map`, not `base_link`), angular.z = 0.
- unicycle: (v, rotation), forward speed and the heading change over one step (rad).
  On Twist: linear.x = v, linear.y = 0, angular.z = rotation / dt (rad/s).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from snce_nav.sim.config import Kinematics
from snce_nav.sim.episode import Outcome

TOPIC_CROWD_STATE = "/crowd/state"
TOPIC_CMD_VEL = "/cmd_vel"
TOPIC_EXPERT_CMD_VEL = "/expert/cmd_vel"
TOPIC_EPISODE_STATUS = "/episode/status"
TOPIC_CLOCK = "/clock"  # rosgraph_msgs/msg/Clock: the simulator's time, recorded by recorder_node
FRAME_ID = "map"
# Where a bag keeps snce_nav's JSON metadata: metadata.yaml custom_data[CUSTOM_DATA_KEY] and a sidecar file.
CUSTOM_DATA_KEY = "snce_nav"
SIDECAR_NAME = "snce_nav_meta.json"

# The QoS each topic is published with in the graph (snce_nav/ros/qos.py; sim_node's default state_qos_depth),
# as plain data so that snce_nav.data stays free of rclpy. The bag writer lists them per topic in
# metadata.yaml (`offered_qos_profiles`, rosbag2 v9) and in the MCAP channel metadata, so `ros2 bag play`
# replays /episode/status transient-local like the live graph. Deadline, lifespan and liveliness lease are
# the ROS defaults (infinite), liveliness automatic.
TOPIC_QOS: dict[str, dict[str, str | int]] = {
    TOPIC_CROWD_STATE: {"history": "keep_last", "depth": 1000, "reliability": "reliable", "durability": "volatile"},
    TOPIC_CMD_VEL: {"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile"},
    TOPIC_EXPERT_CMD_VEL: {"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile"},
    TOPIC_EPISODE_STATUS: {"history": "keep_last", "depth": 100, "reliability": "reliable",
                           "durability": "transient_local"},
    TOPIC_CLOCK: {"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile"},
}


def outcome_to_status(outcome: Outcome | int | str, status_type: Any) -> int:
    """The EpisodeStatus constant (``status_type.SUCCESS``, ...) of an outcome, matched by name.

    ``status_type`` is any generated snce_nav_msgs/msg/EpisodeStatus class (rclpy's or rosbags').
    """
    return int(getattr(status_type, Outcome.parse(outcome).name))


def outcome_from_status(code: int, status_type: Any) -> Outcome:
    """The Outcome of an EpisodeStatus ``outcome`` field; ValueError for a code the type does not define."""
    for member in Outcome:
        if int(getattr(status_type, member.name)) == int(code):
            return member
    raise ValueError(f"EpisodeStatus outcome {code!r} is none of {[o.name for o in Outcome]}")


def actions_to_twists(actions: np.ndarray, kinematics: Kinematics | str, dt: float) -> np.ndarray:
    """actions: (T, 2) -> (T, 3) columns (linear.x, linear.y, angular.z)."""
    actions = np.asarray(actions, dtype=np.float64)
    twists = np.zeros((len(actions), 3))
    if Kinematics(kinematics) is Kinematics.HOLONOMIC:
        twists[:, 0:2] = actions
    else:
        twists[:, 0] = actions[:, 0]
        twists[:, 2] = actions[:, 1] / dt
    return twists


def twists_to_actions(twists: np.ndarray, kinematics: Kinematics | str, dt: float) -> np.ndarray:
    """twists: (T, 3) columns (linear.x, linear.y, angular.z) -> actions (T, 2); inverse of actions_to_twists."""
    twists = np.asarray(twists, dtype=np.float64).reshape(-1, 3)
    if Kinematics(kinematics) is Kinematics.HOLONOMIC:
        return twists[:, 0:2].copy()
    return np.stack([twists[:, 0], twists[:, 2] * dt], axis=1)
