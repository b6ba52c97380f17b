"""sim_node's people topic as a sensor reports it (interface standard): range, dropout and noise (the module
docstring of sim_node.node)."""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Pose, PoseArray

from snce_nav.ros import cdr
from snce_nav.ros.standard import quaternion_of


class PeopleSensor:
    """SimNode's people messages (a mixin: it uses the node's parameters, people_rng, people_cache, _stamp)."""

    def people_message(self, state: cdr.CrowdStateData) -> PoseArray:
        """The people of ``state`` as a sensor reports them (range, dropout, noise; module docstring), drawn
        once per state: a re-published state goes out with the same message."""
        if self.people_cache is not None and self.people_cache[0] == state.stamp_ns:
            return self.people_cache[1]
        pos, vel = state.human_pos.copy(), state.human_vel
        keep = np.ones(len(pos), dtype=bool)
        if self.p["people_range"] > 0:
            keep &= np.hypot(*(pos - state.robot_pos).T) <= self.p["people_range"]
        if self.people_rng is not None:  # the same draws for every message, whoever is in range
            dropped = self.people_rng.random(len(pos)) < self.p["people_dropout"]
            pos += self.people_rng.standard_normal(pos.shape) * self.p["people_noise"]
            keep &= ~dropped
        msg = PoseArray()
        self._stamp(msg.header, self.global_frame)
        poses = []
        for (x, y), (vx, vy) in zip(pos[keep].tolist(), vel[keep].tolist()):
            pose = Pose()
            pose.position.x, pose.position.y = x, y
            if vx or vy:  # heading of the (true) velocity; identity at rest
                _, _, pose.orientation.z, pose.orientation.w = quaternion_of(math.atan2(vy, vx))
            poses.append(pose)
        msg.poses = poses
        self.people_cache = (state.stamp_ns, msg)
        return msg

