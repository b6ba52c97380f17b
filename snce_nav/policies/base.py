"""The batched policy interface every runner (in-process, ROS, Zenoh) drives."""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import numpy as np

from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation


@runtime_checkable
class Policy(Protocol):
    """Maps a batched observation to a batched action (B, 2).

    Holonomic robots: world-frame (vx, vy) in m/s. Unicycle robots: (v, rotation per step).
    ``privileged`` says whether the policy reads ``obs.human_next_vel`` (not deployable).
    """

    name: str
    privileged: bool

    def reset(self, config: SimConfig, batch_size: int) -> None: ...

    def act(self, obs: CrowdObservation) -> np.ndarray: ...


def goal_action(obs: CrowdObservation, config: SimConfig) -> np.ndarray:
    """Straight to the goal at v_pref (slowing so as to stop on it), in the action form of the kinematics:
    (B, 2) world (vx, vy), or (v, rotation) for a unicycle: the turn towards the goal clipped to
    ``rotation_limit``, the speed scaled by how well the robot will face the goal after it."""
    to_goal = obs.robot_goal - obs.robot_pos
    dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
    speed = np.minimum(obs.robot_v_pref, dist / config.dt)
    bearing = np.arctan2(to_goal[:, 1], to_goal[:, 0])
    if config.kinematics is Kinematics.UNICYCLE:
        turn = np.clip((bearing - obs.robot_theta + np.pi) % (2 * np.pi) - np.pi,
                       -config.rotation_limit, config.rotation_limit)
        left = (bearing - obs.robot_theta - turn + np.pi) % (2 * np.pi) - np.pi
        return np.stack([speed * np.maximum(np.cos(left), 0.0), turn], axis=1)
    return np.stack([speed * np.cos(bearing), speed * np.sin(bearing)], axis=1)


def decide_with_crowd(obs: CrowdObservation, config: SimConfig,
                      decide: Callable[[CrowdObservation], np.ndarray]) -> np.ndarray:
    """``decide`` for the episodes with at least one person in view, ``goal_action`` for the others.

    The learned policies were trained with people in every state, and their networks (attention over the
    people) have nothing to attend to in an empty crowd, the common case on a real robot; there the best
    action is the straight path to the goal. With people in view in every episode, ``decide`` sees the
    observation as it is (so batched results are unchanged)."""
    present = obs.human_mask.any(axis=1) if obs.human_mask.shape[1] else np.zeros(obs.batch_size, dtype=bool)
    if present.all():
        return decide(obs)
    out = goal_action(obs, config)
    idx = np.flatnonzero(present)
    if len(idx):
        out[idx] = decide(obs.select(idx))
    return np.where(np.asarray(obs.active, dtype=bool)[:, None], out, 0.0)
