"""Per-episode records: the single currency between runners (in-process, ROS, Zenoh) and metrics."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class Outcome(str, Enum):
    """How an episode ended (CrowdNav's ReachGoal / Collision / Timeout)."""

    SUCCESS = "success"
    COLLISION = "collision"
    TIMEOUT = "timeout"


@dataclass
class EpisodeRecord:
    """Everything measured about one finished episode.

    Arrays carry their shapes in the names' comments; T is the number of steps taken.
    """

    seed: int
    outcome: Outcome
    time: float  # seconds of sim time when the episode ended (steps * dt)
    ret: float  # CrowdNav's discounted return: sum_t gamma^(t*dt*v_pref) * r_t
    rewards: np.ndarray  # (T,) per-step rewards
    d_min: np.ndarray  # (T,) per-step closest body-to-body distance (swept segment), inf when no human
    robot_path: np.ndarray  # (T+1, 2) robot positions, start included
    human_paths: np.ndarray  # (T+1, N, 2) human positions, start included
    human_starts: np.ndarray  # (N, 2)
    human_goals: np.ndarray  # (N, 2)
    robot_goal: np.ndarray  # (2,)
    robot_radius: float
    human_radius: np.ndarray  # (N,)
    dt: float
    v_pref: float
    robot_vel: np.ndarray | None = None  # (T+1, 2) robot velocity before each step (world frame)
    robot_theta: np.ndarray | None = None  # (T+1,) robot heading
    human_vel: np.ndarray | None = None  # (T+1, N, 2)
    actions: np.ndarray | None = None  # (T, 2) executed commands (holonomic: world vx, vy; unicycle: v, rot)
    labels: np.ndarray | None = None  # (T, 2) clean expert action when exploration noise was added
    phase: str = "test"
    extra: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(len(self.rewards))

    @property
    def min_separation(self) -> float:
        """Smallest body-to-body distance to any human over the episode (m); negative means overlap."""
        return float(np.min(self.d_min)) if len(self.d_min) else float("inf")
