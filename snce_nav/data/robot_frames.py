"""Frames and people tracking of the standard robot interface, as plain numpy (no rclpy): REP-103/105
conversions between the simulator's actions and body-frame twists, and ``PeopleTracker``, the velocity
filter for people seen as positions only. policy_node (``snce_nav.ros.standard``) and the robot-topic bag
converter (``snce_nav.data.robot_topics``) use the same code, so a converted demonstration sees the people
as the policy node does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from snce_nav.sim.config import Kinematics


# ---------------------------------------------------------------------------------------- frames
def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The heading (rotation about z) of a quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def quaternion_of(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def to_body(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """A world (global-frame) vector in the body frame of a robot heading ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


def to_world(bx: float, by: float, yaw: float) -> tuple[float, float]:
    """Inverse of ``to_body``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * bx - s * by, s * bx + c * by


def action_to_body(action: np.ndarray, kinematics: Kinematics | str, yaw: float,
                   dt: float) -> tuple[float, float, float]:
    """The body-frame twist (linear.x, linear.y, angular.z) of a simulator action."""
    a0, a1 = float(action[0]), float(action[1])
    if Kinematics(kinematics) is Kinematics.HOLONOMIC:
        bx, by = to_body(a0, a1, yaw)
        return bx, by, 0.0
    return a0, 0.0, a1 / dt


def body_to_action(linear_x: float, linear_y: float, angular_z: float, kinematics: Kinematics | str, yaw: float,
                   dt: float) -> np.ndarray:
    """The simulator action of a body-frame twist (inverse of ``action_to_body``; a unicycle ignores
    ``linear_y``, which it cannot execute)."""
    if Kinematics(kinematics) is Kinematics.HOLONOMIC:
        return np.array(to_world(linear_x, linear_y, yaw))
    return np.array([linear_x, angular_z * dt])


# ---------------------------------------------------------------------------------------- people
@dataclass
class PeopleTracker:
    """Velocities for people seen as positions only (a PoseArray), by a documented filter.

    Each detection is matched to the track of the previous detections nearest it (greedy, closest pairs
    first, within ``gate`` metres); a matched track's velocity is the displacement over the time between
    the two detections, blended with its previous estimate: v = alpha * (dp / dt) + (1 - alpha) * v_prev.
    A new track starts at rest; a track unseen for ``max_age`` seconds is dropped. With alpha = 1 (the
    default) this is CrowdNav's observation exactly: a person's observed velocity is the step it just made,
    and a person seen for the first time stands still.
    """

    gate: float = 1.0
    alpha: float = 1.0
    max_age: float = 1.0
    _pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    _vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    _seen: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def reset(self) -> None:
        self._pos, self._vel, self._seen = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)

    def update(self, positions: np.ndarray, t: float) -> np.ndarray:
        """The velocity estimate (M, 2) of each of the M detections ``positions`` (M, 2) made at time ``t``
        (seconds)."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        keep = t - self._seen <= self.max_age
        pos, vel, seen = self._pos[keep], self._vel[keep], self._seen[keep]
        out = np.zeros_like(positions)
        matched = np.full(len(positions), -1)
        if len(pos) and len(positions):
            dist = np.hypot(positions[:, None, 0] - pos[None, :, 0], positions[:, None, 1] - pos[None, :, 1])
            used = np.zeros(len(pos), dtype=bool)
            for flat in np.argsort(dist, axis=None, kind="stable"):
                i, j = divmod(int(flat), len(pos))
                if dist[i, j] > self.gate:
                    break
                if matched[i] >= 0 or used[j]:
                    continue
                matched[i], used[j] = j, True
                elapsed = t - seen[j]
                if elapsed > 0:
                    out[i] = self.alpha * (positions[i] - pos[j]) / elapsed + (1 - self.alpha) * vel[j]
                else:
                    out[i] = vel[j]
        self._pos, self._vel, self._seen = positions.copy(), out.copy(), np.full(len(positions), float(t))
        return out


__all__ = ["PeopleTracker", "action_to_body", "body_to_action", "quaternion_of", "to_body", "to_world", "yaw_of"]
