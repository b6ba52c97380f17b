"""CrowdSim's step rules as array functions: swept collision check, goal check, reward.

Written once and used by the simulator and by lookahead policies (which evaluate many candidate
actions at once), so both see exactly the same rules. Leading dimensions broadcast freely.
"""
from __future__ import annotations

import numpy as np

from snce_nav.sim.config import SimConfig
from snce_nav.sim.episode import Outcome


def swept_distance(rel_pos: np.ndarray, rel_vel: np.ndarray, dt: float) -> np.ndarray:
    """Distance from the origin to the segment rel_pos -> rel_pos + rel_vel*dt (point_to_segment_dist).

    rel_pos, rel_vel: (..., 2) -> (...,). Arithmetic in the reference's order.
    """
    x1 = rel_pos[..., 0]
    y1 = rel_pos[..., 1]
    ex = x1 + rel_vel[..., 0] * dt
    ey = y1 + rel_vel[..., 1] * dt
    px = ex - x1
    py = ey - y1
    seg_sq = px * px + py * py
    degenerate = seg_sq == 0
    u = ((0.0 - x1) * px + (0.0 - y1) * py) / np.where(degenerate, 1.0, seg_sq)
    u = np.minimum(np.maximum(u, 0.0), 1.0)
    u = np.where(degenerate, 0.0, u)
    x = x1 + u * px
    y = y1 + u * py
    return np.sqrt(x * x + y * y)


def robot_velocity(action: np.ndarray, theta: np.ndarray, holonomic: bool) -> np.ndarray:
    """World-frame velocity of an action. Holonomic: (vx, vy). Unicycle: (v, rotation) applied to theta."""
    if holonomic:
        return action
    heading = theta + action[..., 1]
    return np.stack([action[..., 0] * np.cos(heading), action[..., 0] * np.sin(heading)], axis=-1)


def step_outcome(
    config: SimConfig,
    time: np.ndarray,
    robot_pos: np.ndarray,
    robot_goal: np.ndarray,
    robot_theta: np.ndarray,
    robot_radius: np.ndarray,
    action: np.ndarray,
    human_pos: np.ndarray,
    human_vel: np.ndarray,
    human_radius: np.ndarray,
    human_mask: np.ndarray | None = None,
):
    """Reward, outcome code and d_min of taking ``action``, as CrowdSim.step decides them.

    time, robot_theta, robot_radius: (...,); robot_pos, robot_goal, action: (..., 2);
    human_pos, human_vel: (..., N, 2); human_radius, human_mask: (..., N).
    Returns (reward (...,), outcome (...,) int codes of ``Outcome``, d_min (...,)), d_min = inf without humans.
    """
    holonomic = config.kinematics.value == "holonomic"
    vel = robot_velocity(action, robot_theta, holonomic)
    # collision on the swept segment: humans move with their current velocity, the robot with the action
    dist = swept_distance(human_pos - robot_pos[..., None, :], human_vel - vel[..., None, :], config.dt)
    dist = dist - human_radius - robot_radius[..., None]
    if human_mask is not None:
        dist = np.where(human_mask, dist, np.inf)
    d_min = dist.min(axis=-1) if dist.shape[-1] else np.full(dist.shape[:-1], np.inf)
    collision = d_min < 0
    end = robot_pos + vel * config.dt
    to_goal = end - robot_goal
    reaching_goal = np.sqrt(to_goal[..., 0] ** 2 + to_goal[..., 1] ** 2) < robot_radius
    timeout = time >= config.time_limit - 1
    # termination in the reference's order: timeout, collision, goal; then the discomfort penalty
    outcome = np.where(timeout, int(Outcome.TIMEOUT), np.where(collision, int(Outcome.COLLISION),
                       np.where(reaching_goal, int(Outcome.SUCCESS), int(Outcome.RUNNING))))
    discomfort = np.where(d_min < config.discomfort_dist,
                          (d_min - config.discomfort_dist) * config.discomfort_penalty_factor * config.dt, 0.0)
    reward = np.where(timeout, 0.0, np.where(collision, config.collision_penalty,
                      np.where(reaching_goal, config.success_reward, discomfort)))
    return reward, outcome, d_min


def discounted_return(rewards: np.ndarray, gamma: float, dt: float, v_pref: float) -> float:
    """CrowdNav's reported reward: sum_t gamma^(t * dt * v_pref) * r_t, t the step index."""
    t = np.arange(len(rewards))
    return float(np.sum(np.power(gamma, t * dt * v_pref) * rewards))
