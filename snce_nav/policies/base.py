"""The batched policy interface every runner (in-process, ROS, Zenoh) drives."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from snce_nav.sim.config import SimConfig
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
