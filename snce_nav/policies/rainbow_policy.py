"""The Rainbow policies: greedy over the 81 holonomic actions of a trained ``RainbowNetwork``.

``rainbow`` (no auxiliary task) and ``rainbow-snce`` (Social-NCE, social negatives) are the shipped
checkpoints (snce_nav/checkpoints/rainbow*.pt, model cards next to them; docs/rainbow.md). The network is
evaluated at its mean weights (noisy layers without noise), one forward for the whole batch; it sees
only the current state (deployable: not privileged).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from snce_nav.errors import SnceNavError
from snce_nav.policies import single
from snce_nav.policies.base import decide_with_crowd
from snce_nav.policies.layers import load_checked_state_dict
from snce_nav.policies.registry import CHECKPOINT_DIR, register_policy
from snce_nav.policies.sarl import NUM_ACTIONS, holonomic_actions, observation_state
from snce_nav.policies.rainbow_net import RainbowNetwork, world_actions
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation

SHIPPED = {"rainbow": "rainbow.pt", "rainbow-snce": "rainbow-snce.pt"}


class RainbowCheckpointError(SnceNavError):
    """A file that is not a Rainbow network's state_dict (names the file and what is wrong)."""


class RainbowPolicy:
    """Greedy action of the expected return under the network's return distribution, per episode.

    ``explore``: act as in training instead (noisy layers on, their noise drawn anew at every step from a
    generator seeded with ``seed``): the free-exploration episodes of offline-RL datasets.
    """

    privileged = False

    def __init__(self, model: RainbowNetwork, name: str = "rainbow", explore: bool = False, seed: int = 0,
                 frozen: bool = False) -> None:
        self.model = model.train(explore)
        self.name = name
        self.explore = explore
        self.generator = torch.Generator().manual_seed(seed)
        self.config: SimConfig | None = None
        # weights that never change (a loaded checkpoint, greedy): one observation goes through policies.single
        self.single = (single.RainbowArrays(single.Weights(model), model.config.atoms, NUM_ACTIONS, model.support)
                       if frozen and not explore else None)

    def reset(self, config: SimConfig, batch_size: int) -> None:
        if config.kinematics is not Kinematics.HOLONOMIC:
            raise ValueError(f"the {self.name} policy has holonomic actions only (kinematics='holonomic')")
        self.config = config

    def act(self, obs: CrowdObservation) -> np.ndarray:
        """World-frame (vx, vy) per episode (B, 2); finished episodes get (0, 0), an episode with nobody in
        view the straight path to the goal."""
        if self.config is None:
            raise RuntimeError(f"{self.name}: act called before reset(config, batch_size)")
        return decide_with_crowd(obs, self.config, self._decide)

    def _decide(self, obs: CrowdObservation) -> np.ndarray:
        if self.single is not None and obs.batch_size == 1:
            if not obs.active[0]:
                return np.zeros((1, 2))
            state, cos, sin = single.observation_joint_state(obs)
            best = self.single.greedy(state, obs.human_mask[0])
            vx, vy = holonomic_actions(obs.robot_v_pref[0])[best]  # world_actions' operations
            return np.array([single.from_goal_frame(vx, vy, cos, sin)])
        out = np.zeros((obs.batch_size, 2))
        active = np.flatnonzero(obs.active)
        if len(active):
            sub = obs.select(active)
            state, mask = observation_state(sub)
            if self.explore:
                self.model.reset_noise(self.generator)
            with torch.inference_mode():
                best = self.model.q_values(torch.from_numpy(state), torch.from_numpy(mask)).argmax(1).numpy()
            out[active] = world_actions(best, sub.robot_pos, sub.robot_goal, sub.robot_v_pref)
        return out


def load_rainbow_network(checkpoint: Path | str) -> RainbowNetwork:
    """A ``RainbowNetwork`` with the weights at ``checkpoint`` (weights only, every key and shape checked)."""
    model = load_checked_state_dict(checkpoint, RainbowNetwork(), RainbowCheckpointError, "a Rainbow network",
                                    hint=" (train one with `snce-nav train-rainbow`)")
    return model.eval()


def _factory(name: str):
    def make(checkpoint: Path | None) -> RainbowPolicy:
        return RainbowPolicy(load_rainbow_network(checkpoint or CHECKPOINT_DIR / SHIPPED[name]), name=name,
                             frozen=True)
    return make


for _name in SHIPPED:
    register_policy(_name, _factory(_name))
# exploration with a Rainbow checkpoint (default: the shipped vanilla one), for `snce-nav collect`
register_policy("rainbow-explore", lambda checkpoint: RainbowPolicy(
    load_rainbow_network(checkpoint or CHECKPOINT_DIR / SHIPPED["rainbow"]), name="rainbow-explore", explore=True))
