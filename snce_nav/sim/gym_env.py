"""A single-episode gymnasium ``Env`` over the batched simulator (B = 1)."""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from snce_nav.sim.config import Phase, SEED_OFFSETS, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation, CrowdSim
from snce_nav.sim.episode import Outcome


def flatten_observation(obs: CrowdObservation, b: int = 0) -> np.ndarray:
    """Robot full state [px, py, vx, vy, r, gx, gy, v_pref, theta] then each human [px, py, vx, vy, r]."""
    robot = np.concatenate([obs.robot_pos[b], obs.robot_vel[b], [obs.robot_radius[b]], obs.robot_goal[b],
                            [obs.robot_v_pref[b], obs.robot_theta[b]]])
    humans = np.concatenate([obs.human_pos[b], obs.human_vel[b], obs.human_radius[b][:, None]], axis=1)
    return np.concatenate([robot, humans.reshape(-1)]).astype(np.float64)


class CrowdNavEnv(gym.Env):
    """CrowdSim as a gymnasium environment.

    ``reset(seed=S)`` plays case S exactly as CrowdNav would (the seed *is* the case seed);
    ``reset()`` without a seed plays the next case of ``phase`` (val 0.., test 1000.., train 2000..).
    Actions: holonomic (vx, vy) in m/s, world frame; unicycle (v, rotation). ``terminated`` is set on
    success and collision, ``truncated`` on timeout; ``info`` has outcome, d_min, time and the seed.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: SimConfig | None = None, phase: Phase | str = Phase.TEST) -> None:
        self.config = config or SimConfig()
        self.phase = Phase(phase)
        self._sim = CrowdSim(self.config)
        self._next_case = 0
        n = self.config.human_num
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(9 + 5 * n,), dtype=np.float64)
        vmax = self.config.robot_v_pref
        if self.config.kinematics.value == "holonomic":
            self.action_space = spaces.Box(-vmax, vmax, shape=(2,), dtype=np.float64)
        else:
            lim = self.config.rotation_limit
            self.action_space = spaces.Box(np.array([0.0, -lim]), np.array([vmax, lim]), dtype=np.float64)
        # the step's outputs, written in place by the simulator's compiled step
        self._reward, self._d_min, self._flat = np.zeros(1), np.zeros(1), np.zeros((1, 9 + 5 * n))

    @property
    def last_observation(self) -> CrowdObservation | None:
        """The simulator's observation of the current state (None before the first reset)."""
        return self._sim.observe() if self._sim.batch_size else None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = SEED_OFFSETS[self.phase] + self._next_case
            self._next_case += 1
        obs = self._sim.reset([int(seed)])
        return flatten_observation(obs), {"seed": int(seed)}

    def step(self, action):
        sim = self._sim
        sim.step_arrays(np.asarray(action, dtype=np.float64).reshape(1, 2), self._reward, self._d_min, self._flat)
        outcome = _OUTCOMES[int(sim.outcome[0])]
        return self._flat[0].copy(), float(self._reward[0]), outcome in _TERMINAL, outcome is Outcome.TIMEOUT, {
            "outcome": outcome.label, "d_min": float(self._d_min[0]), "time": float(sim.time[0]),
            "seed": int(sim.seeds[0])}


_OUTCOMES = tuple(Outcome)  # by code
_TERMINAL = (Outcome.SUCCESS, Outcome.COLLISION)
