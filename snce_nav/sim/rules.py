"""CrowdSim's step rules as array functions: swept collision check, goal check, reward.

Written once and used by the simulator and by lookahead policies (which evaluate many candidate
actions at once), so both see exactly the same rules. Leading dimensions broadcast freely.
"""
from __future__ import annotations

import numpy as np

from snce_nav.sim.config import Reward, SimConfig
from snce_nav.sim.episode import Outcome

# The dense reward's constants (Social-NCE paper, appendix); its progress weight alpha is SimConfig.dense_alpha.
DENSE_COLLISION = -1.0
DENSE_SUCCESS = 1.0
DENSE_NEAR_DIST = 0.1  # m, body to body: closer than this costs 10 * d_min - 1 (from -1 at contact to 0)
DENSE_NEAR_SLOPE = 10.0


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


def unicycle_command(vel: np.ndarray, theta: np.ndarray, rotation_limit: float) -> np.ndarray:
    """The unicycle action (v, rotation) whose velocity (``robot_velocity``) is the world velocity ``vel``:
    exact when the turn is within ``rotation_limit``; beyond it the turn is clipped and the speed scaled by
    the cosine of the heading error left (0 when the robot would still face away). (..., 2) -> (..., 2)."""
    speed = np.hypot(vel[..., 0], vel[..., 1])
    want = np.arctan2(vel[..., 1], vel[..., 0]) - theta
    want = (want + np.pi) % (2 * np.pi) - np.pi
    turn = np.where(speed > 0, np.clip(want, -rotation_limit, rotation_limit), 0.0)
    return np.stack([speed * np.maximum(np.cos(want - turn), 0.0), turn], axis=-1)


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
    if config.reward is Reward.DENSE:
        progress = np.hypot(*np.moveaxis(robot_goal - robot_pos, -1, 0)) - np.hypot(*np.moveaxis(to_goal, -1, 0))
        return dense_reward(config.dense_alpha, progress, d_min, outcome), outcome, d_min
    return crowdnav_reward(config, d_min, outcome), outcome, d_min


def crowdnav_reward(config: SimConfig, d_min: np.ndarray, outcome: np.ndarray) -> np.ndarray:
    """CrowdNav's reward of steps from their d_min and Outcome codes: 0 on a timeout, the collision
    penalty, the success reward, else the discomfort penalty (d_min - discomfort_dist) * factor * dt."""
    discomfort = np.where(d_min < config.discomfort_dist,
                          (d_min - config.discomfort_dist) * config.discomfort_penalty_factor * config.dt, 0.0)
    return np.where(outcome == int(Outcome.TIMEOUT), 0.0, np.where(
        outcome == int(Outcome.COLLISION), config.collision_penalty,
        np.where(outcome == int(Outcome.SUCCESS), config.success_reward, discomfort)))


def dense_reward(alpha: float, progress: np.ndarray, d_min: np.ndarray, outcome: np.ndarray) -> np.ndarray:
    """The Social-NCE paper's dense reward of steps, from what ``step_outcome`` decides:

        r = alpha * (d_goal(t-1) - d_goal(t)) + { -1            collision (d_min < 0)
                                                  +1            goal reached
                                                  10 d_min - 1  d_min < 0.1
                                                  0             otherwise (and on a timeout) }

    progress: (...,) d_goal before minus after the step (m); d_min: (...,) closest body distance of the step;
    outcome: (...,) the step's Outcome codes. The cases are taken in the simulator's termination order
    (timeout, collision, goal, then the nearness penalty), so the reward agrees with the outcome: a step
    that reaches the goal while passing within 0.1 m of a human is a success and earns +1.
    """
    near = np.where(d_min < DENSE_NEAR_DIST, DENSE_NEAR_SLOPE * d_min - 1.0, 0.0)
    event = np.where(outcome == int(Outcome.TIMEOUT), 0.0, np.where(
        outcome == int(Outcome.COLLISION), DENSE_COLLISION,
        np.where(outcome == int(Outcome.SUCCESS), DENSE_SUCCESS, near)))
    return alpha * progress + event


def dense_rewards_of_path(alpha: float, robot_path: np.ndarray, robot_goal: np.ndarray, d_min: np.ndarray,
                          final_outcome: Outcome | int) -> np.ndarray:
    """The dense reward of every step of a recorded episode: robot_path (T+1, 2), robot_goal (2,),
    d_min (T,) -> (T,). Every step but the last is RUNNING; the last ends with ``final_outcome``."""
    dist = np.hypot(*np.moveaxis(np.asarray(robot_path, float) - np.asarray(robot_goal, float), -1, 0))
    T = len(dist) - 1
    outcome = np.full(T, int(Outcome.RUNNING))
    if T:
        outcome[-1] = int(final_outcome)
    return dense_reward(alpha, dist[:-1] - dist[1:], np.asarray(d_min, float), outcome)


def discounted_return(rewards: np.ndarray, gamma: float, dt: float, v_pref: float) -> float:
    """CrowdNav's reported reward: sum_t gamma^(t * dt * v_pref) * r_t, t the step index."""
    t = np.arange(len(rewards))
    return float(np.sum(np.power(gamma, t * dt * v_pref) * rewards))
