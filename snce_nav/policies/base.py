"""The batched policy interface every runner (in-process, ROS, Zenoh) drives."""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import numpy as np

from snce_nav.sim import rules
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
    (B, 2) world (vx, vy), or for a unicycle the (v, rotation) of that velocity (``rules.unicycle_command``:
    the turn towards the goal clipped to ``rotation_limit``, the speed scaled by how well the robot will face
    the goal after it)."""
    to_goal = obs.robot_goal - obs.robot_pos
    dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
    speed = np.minimum(obs.robot_v_pref, dist / config.dt)
    bearing = np.arctan2(to_goal[:, 1], to_goal[:, 0])
    vel = np.stack([speed * np.cos(bearing), speed * np.sin(bearing)], axis=1)
    if config.kinematics is Kinematics.UNICYCLE:
        return rules.unicycle_command(vel, obs.robot_theta, config.rotation_limit)
    return vel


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
