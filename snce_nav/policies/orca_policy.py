"""ORCA as a robot policy (CrowdNav's crowd_nav/policy/orca.py), batched over episodes."""
from __future__ import annotations

import numpy as np

from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation
from snce_nav.sim.orca import OrcaParams, crowd_orca_velocities


class OrcaPolicy:
    """The robot solves the same ORCA problem as a human, from its own view.

    ``safety_space`` is added to every radius (0.15 m by default: the reference test script's value
    for the invisible robot, which breaks ORCA's reciprocity assumption).
    """

    name = "orca"
    privileged = False

    def __init__(self, safety_space: float = 0.15, params: OrcaParams | None = None) -> None:
        self.safety_space = float(safety_space)
        self.params = params

    def reset(self, config: SimConfig, batch_size: int) -> None:
        if config.kinematics is not Kinematics.HOLONOMIC:
            raise ValueError("the orca policy needs a holonomic robot (kinematics='holonomic')")
        if self.params is None:
            self.params = OrcaParams(config.orca_neighbor_dist, config.orca_max_neighbors,
                                     config.orca_time_horizon, config.orca_time_horizon_obst, config.dt)

    def act(self, obs: CrowdObservation) -> np.ndarray:
        params = self.params or OrcaParams()
        B, N = obs.human_pos.shape[:2]
        run = np.flatnonzero(obs.active)
        out = np.zeros((B, 2))
        if len(run) == 0:
            return out
        o = obs if len(run) == B else obs.select(run)
        E = len(run)
        # agents: the humans, then the robot (which sees the humans in index order)
        pos = np.concatenate([o.human_pos, o.robot_pos[:, None]], axis=1)
        vel = np.concatenate([o.human_vel, o.robot_vel[:, None]], axis=1)
        goal = np.concatenate([np.zeros_like(o.human_pos), o.robot_goal[:, None]], axis=1)
        radius = np.concatenate([o.human_radius, o.robot_radius[:, None]], axis=1)
        valid = np.concatenate([o.human_mask, np.ones((E, 1), dtype=bool)], axis=1)
        solve = np.zeros((E, N + 1), dtype=bool)
        solve[:, N] = True
        vmax = np.concatenate([np.ones((E, N)), o.robot_v_pref[:, None]], axis=1)
        safety = np.full((E, N + 1), self.safety_space)
        out[run] = crowd_orca_velocities(pos, vel, goal, radius, valid, solve, vmax, safety, params)[:, N]
        return out
