"""ORCA as a robot policy (CrowdNav's crowd_nav/policy/orca.py), batched over episodes."""
from __future__ import annotations

import numpy as np

from snce_nav.sim import step_kernels
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation
from snce_nav.sim.orca import OrcaParams, crowd_orca_velocities


class OrcaPolicy:
    """The robot solves the same ORCA problem as a human, from its own view.

    ``safety_space`` is added to every radius (0.15 m by default: the reference test script's value
    for the invisible robot, which breaks ORCA's reciprocity assumption).

    ``persistent_simulator`` reproduces how the reference runs this policy, for exact comparisons with
    published CrowdNav numbers. The reference's policy object lives across episodes and builds its RVO
    simulator once, at its first step, then only moves the agents to their new positions and
    velocities; it builds it again only when the number of agents changes. So later episodes solve
    their ORCA problem with the radii (+ 0.01 + safety space) of the humans, and the robot's radius and
    maximum speed, of the episode the simulator was built in. Invisible while every episode has the
    same attributes; with randomized humans it changes later episodes. Off by default: each episode
    then sees its own humans (``snce-nav evaluate --policy orca``); ``--policy orca-crowdnav`` turns
    it on. The kept attributes belong to this object: they survive ``reset``; a new object starts over.
    Episodes of one batch count as run one after the other in batch order (the first one sets the
    radii).

    ``compiled``: ``act`` solves the robots' problems in one compiled call (step_kernels.robot_orca_velocities, the
    same bits); False: the numpy assembly of crowd_orca_velocities' problem. Either way, outside the persistent mode
    the in-process runner plays this policy's episodes whole in compiled code (``compiled_rollout``).
    """

    privileged = False

    def __init__(self, safety_space: float = 0.15, params: OrcaParams | None = None,
                 persistent_simulator: bool = False, compiled: bool = True) -> None:
        self.safety_space = float(safety_space)
        self.params = params
        self.persistent_simulator = bool(persistent_simulator)
        self.compiled = bool(compiled)
        self.name = "orca-crowdnav" if self.persistent_simulator else "orca"
        # persistent mode: (human radii of the present humans, robot radius, robot max speed) the
        # simulator was built with, or None before the first step
        self._built: tuple[np.ndarray, float, float] | None = None

    def reset(self, config: SimConfig, batch_size: int) -> None:
        if config.kinematics is not Kinematics.HOLONOMIC:
            raise ValueError("the orca policy needs a holonomic robot (kinematics='holonomic')")
        if self.params is None:
            self.params = OrcaParams(config.orca_neighbor_dist, config.orca_max_neighbors,
                                     config.orca_time_horizon, config.orca_time_horizon_obst, config.dt)

    def _built_attributes(self, human_radius: np.ndarray, human_mask: np.ndarray, robot_radius: np.ndarray,
                          robot_v_pref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The radii and robot max speed the reference's kept simulator holds for each episode:
        (human radius (E, N), robot radius (E,), robot max speed (E,)), rebuilding it (keeping this
        episode's values) whenever an episode's number of present humans differs from the kept one."""
        counts = human_mask.sum(axis=1)
        human_radius, robot_radius, robot_v_pref = human_radius.copy(), robot_radius.copy(), robot_v_pref.copy()
        if self._built is None:
            self._built = (human_radius[0, human_mask[0]].copy(), float(robot_radius[0]), float(robot_v_pref[0]))
        if (counts == len(self._built[0])).all():  # the usual case: one simulator for every episode
            human_radius[human_mask] = np.tile(self._built[0], len(counts))
            robot_radius[:], robot_v_pref[:] = self._built[1], self._built[2]
            return human_radius, robot_radius, robot_v_pref
        for e in range(len(counts)):
            present = human_mask[e]
            if self._built is None or len(self._built[0]) != counts[e]:
                self._built = (human_radius[e, present].copy(), float(robot_radius[e]), float(robot_v_pref[e]))
            human_radius[e, present] = self._built[0]
            robot_radius[e], robot_v_pref[e] = self._built[1], self._built[2]
        return human_radius, robot_radius, robot_v_pref

    def compiled_rollout(self) -> tuple[OrcaParams, float] | None:
        """(ORCA parameters, safety space) with which sim.step_kernels.orca_rollout plays this policy's episodes
        exactly (the in-process runner's whole-episode path), or None where it cannot: the persistent mode, a
        subclass with its own ``act``, or no compiled kernels. Call after ``reset``."""
        if self.persistent_simulator or type(self).act is not OrcaPolicy.act or not step_kernels.compiled():
            return None
        return self.params or OrcaParams(), self.safety_space

    def act(self, obs: CrowdObservation) -> np.ndarray:
        params = self.params or OrcaParams()
        if self.compiled and not self.persistent_simulator and step_kernels.compiled():
            return step_kernels.robot_orca_velocities(
                obs.robot_pos, obs.robot_vel, obs.robot_goal, obs.robot_radius, obs.robot_v_pref, obs.human_pos,
                obs.human_vel, obs.human_radius, obs.human_mask, obs.active, self.safety_space, params)
        B, N = obs.human_pos.shape[:2]
        run = np.flatnonzero(obs.active)
        out = np.zeros((B, 2))
        if len(run) == 0:
            return out
        o = obs if len(run) == B else obs.select(run)
        E = len(run)
        human_radius, robot_radius, robot_v_pref = o.human_radius, o.robot_radius, o.robot_v_pref
        if self.persistent_simulator:
            human_radius, robot_radius, robot_v_pref = self._built_attributes(
                o.human_radius, o.human_mask, o.robot_radius, o.robot_v_pref)
        # agents: the humans, then the robot (which sees the humans in index order)
        pos = np.concatenate([o.human_pos, o.robot_pos[:, None]], axis=1)
        vel = np.concatenate([o.human_vel, o.robot_vel[:, None]], axis=1)
        goal = np.concatenate([np.zeros_like(o.human_pos), o.robot_goal[:, None]], axis=1)
        radius = np.concatenate([human_radius, robot_radius[:, None]], axis=1)
        valid = np.concatenate([o.human_mask, np.ones((E, 1), dtype=bool)], axis=1)
        solve = np.zeros((E, N + 1), dtype=bool)
        solve[:, N] = True
        vmax = np.concatenate([np.ones((E, N)), robot_v_pref[:, None]], axis=1)
        safety = np.full((E, N + 1), self.safety_space)
        out[run] = crowd_orca_velocities(pos, vel, goal, radius, valid, solve, vmax, safety, params)[:, N]
        return out
