"""A gymnasium ``VectorEnv`` over the batched simulator: ``num_envs`` CrowdSim episodes stepped in one call."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from snce_nav.sim.config import Phase, SEED_OFFSETS, SimConfig
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome
from snce_nav.sim.gym_env import CrowdNavEnv


class CrowdNavVectorEnv(VectorEnv):
    """``num_envs`` copies of ``CrowdNavEnv`` (same observations, actions, rewards and info), simulated together.

    Cases: ``reset(seed=S)`` starts the cases S, S + 1, ..., S + num_envs - 1 (the seed *is* the first case
    seed; a sequence gives each sub-environment its case); ``reset()`` without a seed starts the next num_envs
    cases of ``phase``. Each sub-environment whose episode ends is restarted with the next case not handed out
    yet (after S + num_envs - 1, or the phase's next one), so a run is reproducible from its reset.

    Autoreset follows gymnasium's default (``AutoresetMode.NEXT_STEP``): the step that ends an episode returns
    its last observation with ``terminated`` (success, collision) or ``truncated`` (timeout); the next step
    ignores that sub-environment's action and returns the first observation of its next case, reward 0, neither
    flag set. ``infos`` holds, per sub-environment, "outcome" (Outcome codes), "d_min", "time" and "seed" (the
    case of the returned observation), each with its "_" mask (all True).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 500, config: SimConfig | None = None, phase: Phase | str = Phase.TEST) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.num_envs = num_envs
        self.config = config or SimConfig()
        self.phase = Phase(phase)
        single = CrowdNavEnv(self.config, self.phase)
        self.single_observation_space, self.single_action_space = single.observation_space, single.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.sim = CrowdSim(self.config)
        self._next_seed = SEED_OFFSETS[self.phase]
        self._autoreset = np.zeros(num_envs, dtype=bool)
        n = self.single_observation_space.shape[0]
        self._reward, self._d_min, self._flat = np.zeros(num_envs), np.zeros(num_envs), np.zeros((num_envs, n))

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seeds = np.arange(self._next_seed, self._next_seed + self.num_envs)
        elif np.ndim(seed) == 0:
            seeds = int(seed) + np.arange(self.num_envs)
        else:
            seeds = np.asarray([int(s) for s in seed], dtype=np.int64)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset: {len(seeds)} seeds for {self.num_envs} environments")
        self._next_seed = int(seeds.max()) + 1
        self.sim.reset(seeds)
        self._autoreset[:] = False
        self._d_min[:] = np.inf
        return self.sim.flat_observations(np.arange(self.num_envs)), self._infos()

    def step(self, actions):
        sim = self.sim
        if sim.batch_size != self.num_envs:
            raise RuntimeError("call reset() before step()")
        restart = np.flatnonzero(self._autoreset)  # ended at the last step: frozen (done) in the simulator
        stepped = ~sim.done
        sim.step_arrays(actions, self._reward, self._d_min, self._flat)
        outcome = sim.outcome
        terminated = stepped & ((outcome == Outcome.SUCCESS) | (outcome == Outcome.COLLISION))
        truncated = stepped & (outcome == Outcome.TIMEOUT)
        if len(restart):
            seeds = np.arange(self._next_seed, self._next_seed + len(restart))
            self._next_seed += len(restart)
            sim.reset_episodes(restart, seeds)
            self._flat[restart] = sim.flat_observations(restart)
            self._reward[restart] = 0.0
            self._d_min[restart] = np.inf
        self._autoreset = terminated | truncated
        return self._flat.copy(), self._reward.copy(), terminated, truncated, self._infos()

    def _infos(self) -> dict:
        everyone = np.ones(self.num_envs, dtype=bool)
        sim = self.sim
        return {"outcome": sim.outcome.copy(), "_outcome": everyone, "d_min": self._d_min.copy(), "_d_min": everyone,
                "time": sim.time.copy(), "_time": everyone, "seed": sim.seeds.copy(), "_seed": everyone}
