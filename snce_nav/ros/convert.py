"""Simulator arrays <-> the CrowdState wire form (``cdr.CrowdStateData``), for one episode (B = 1).

No rclpy here: the nodes call these functions and publish the bytes.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from snce_nav.data.conventions import FRAME_ID
from snce_nav.ros.cdr import AGENT_DOUBLES, CrowdStateData
from snce_nav.sim.config import SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation, CrowdSim, human_velocities


def state_from_sim(sim: CrowdSim, b: int, *, episode_id: int, stamp_ns: int) -> CrowdStateData:
    """The CrowdState of batch index ``b`` of ``sim`` (before its next step)."""
    n = sim.human_pos.shape[1]
    robot = np.zeros(AGENT_DOUBLES)
    robot[0:2] = sim.robot_pos[b]
    robot[3:5] = sim.robot_vel[b]
    robot[6] = sim.robot_radius[b]
    robot[7] = sim.robot_v_pref[b]
    robot[8] = sim.robot_theta[b]
    robot[9:11] = sim.robot_goal[b]
    humans = np.zeros((n, AGENT_DOUBLES))
    humans[:, 0:2] = sim.human_pos[b]
    humans[:, 3:5] = sim.human_vel[b]
    humans[:, 6] = sim.human_radius[b]
    humans[:, 7] = sim.human_v_pref[b]
    humans[:, 9:11] = sim.human_goal[b]
    return CrowdStateData(stamp_ns=int(stamp_ns), frame_id=FRAME_ID, episode_id=int(episode_id),
                          step=int(sim.steps[b]), seed=int(sim.seeds[b]), robot_id=0, robot=robot,
                          human_ids=np.arange(1, n + 1, dtype=np.int32), humans=humans)


@lru_cache(maxsize=8)
def _time_table(dt: float, length: int) -> tuple[float, ...]:
    table, t = [0.0], 0.0
    for _ in range(length):
        t += dt  # the simulator's clock accumulates dt step by step; keep its rounding
        table.append(t)
    return tuple(table)


def episode_time(step: int, dt: float) -> float:
    """Simulated time after ``step`` steps, rounded exactly as CrowdSim accumulates it."""
    step = int(step)
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    length = 1 << max(8, step.bit_length())
    return _time_table(float(dt), length)[step]


def observation_from_state(state: CrowdStateData, dt: float) -> CrowdObservation:
    """The (B = 1) observation a policy sees for ``state``; humans all present, episode running."""
    n = len(state.humans)
    return CrowdObservation(
        robot_pos=state.robot_pos[None].copy(), robot_vel=state.robot_vel[None].copy(),
        robot_theta=np.array([state.robot_theta]), robot_goal=state.robot_goal[None].copy(),
        robot_radius=np.array([state.robot_radius]), robot_v_pref=np.array([state.robot_v_pref]),
        human_pos=state.human_pos[None].copy(), human_vel=state.human_vel[None].copy(),
        human_radius=state.human_radius[None].copy(), human_mask=np.ones((1, n), dtype=bool),
        time=np.array([episode_time(state.step, dt)]), active=np.ones(1, dtype=bool))


def human_next_velocities(config: SimConfig, state: CrowdStateData) -> np.ndarray:
    """The humans' ORCA velocities for the coming step, (1, N, 2), computed from the state alone.

    Privileged policies (``policy.privileged``, e.g. SARL's oracle lookahead) read these; in process the
    simulator hands them over, through ROS the policy node recomputes them with the simulator's own
    function (``snce_nav.sim.crowd_sim.human_velocities``), which needs the humans' goals and v_pref that
    CrowdState carries. Only meaningful against the simulator.
    """
    n = len(state.humans)
    if n == 0:
        return np.zeros((1, 0, 2))
    return human_velocities(config, state.human_pos[None], state.human_vel[None], state.human_goal[None],
                            state.human_radius[None], state.human_v_pref[None], np.ones((1, n), dtype=bool),
                            state.robot_pos[None], state.robot_vel[None], state.robot_goal[None],
                            np.array([state.robot_radius]), np.array([state.robot_v_pref]))


def executed_action(prev: CrowdStateData, nxt: CrowdStateData, holonomic: bool) -> np.ndarray:
    """The action the simulator executed between two consecutive states, (2,).

    Holonomic: the robot's new velocity is the action itself (exact). Unicycle: v along the new heading
    and the heading change wrapped to [-pi, pi) (equal to the command up to rounding).
    """
    if holonomic:
        return nxt.robot_vel.copy()
    heading = nxt.robot_theta
    v = float(nxt.robot_vel[0] * np.cos(heading) + nxt.robot_vel[1] * np.sin(heading))
    rotation = (heading - prev.robot_theta + np.pi) % (2 * np.pi) - np.pi
    return np.array([v, rotation])
