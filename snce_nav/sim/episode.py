"""How an episode ended, and the record of one finished episode: the single currency of the project.

The simulator's outcome codes, the in-process runner, the ROS episode assembler, the bag reader and
writer, and the metrics all use these two types. Message types (snce_nav_msgs/EpisodeStatus) carry the
outcome as a uint8 constant; the conversion happens at the message edge
(``snce_nav.data.conventions.outcome_to_status`` / ``outcome_from_status``), by the constants' names.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class Outcome(IntEnum):
    """How an episode ended (CrowdNav's ReachGoal / Collision / Timeout); RUNNING until then.

    The integer values are the codes the batched simulator stores per episode (``CrowdSim.outcome``).
    A record read from a bag whose stream stopped before the episode ended keeps RUNNING. ABORTED is an
    episode the ROS graph ended because the policy stopped answering (``snce_nav.ros.lockstep``); the
    simulator itself never produces it.
    """

    RUNNING = 0
    SUCCESS = 1
    COLLISION = 2
    TIMEOUT = 3
    ABORTED = 4

    @property
    def label(self) -> str:
        """The lower-case name used in JSON, tables and bags' summaries: "success", ..."""
        return self.name.lower()

    @property
    def final(self) -> bool:
        return self is not Outcome.RUNNING

    @classmethod
    def parse(cls, value: "Outcome | int | str") -> "Outcome":
        """An Outcome from itself, its code or its label (case-insensitive); ValueError otherwise."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls[value.upper()]
            except KeyError:
                raise ValueError(f"unknown outcome {value!r}; one of {[o.label for o in cls]}") from None
        return cls(int(value))


FINISHED = (Outcome.SUCCESS, Outcome.COLLISION, Outcome.TIMEOUT)  # the outcomes of an episode that ended


@dataclass
class EpisodeRecord:
    """Everything known about one episode, however it was run or stored.

    T is the number of steps taken, N the number of humans; positions and velocities are world-frame
    (`map`). Written by the in-process runner (``snce_nav.eval.rollout``), the ROS episode assembler
    (``snce_nav.ros.episodes``) and the bag reader (``snce_nav.data.read_bag``); read by the metrics and
    the bag writer. Fields a source cannot know are None: a bag stores neither the per-step rewards nor
    the per-step distances, only the episode's return and minimum separation.
    """

    seed: int
    outcome: Outcome
    time: float  # seconds of sim time when the episode ended (steps * dt)
    ret: float  # CrowdNav's discounted return: sum_t gamma^(t*dt*v_pref) * r_t; NaN when unfinished
    robot_path: np.ndarray  # (T+1, 2) robot positions, start included
    human_paths: np.ndarray  # (T+1, N, 2) human positions, start included
    human_goals: np.ndarray  # (N, 2)
    robot_goal: np.ndarray  # (2,)
    robot_radius: float
    human_radius: np.ndarray  # (N,)
    dt: float  # s per step
    v_pref: float  # the robot's preferred speed (m/s)
    rewards: np.ndarray | None = None  # (T,) per-step rewards
    d_min: np.ndarray | None = None  # (T,) per-step closest body-to-body distance (swept segment), inf without humans
    robot_vel: np.ndarray | None = None  # (T+1, 2) robot velocity before each step (world frame)
    robot_theta: np.ndarray | None = None  # (T+1,) robot heading
    human_vel: np.ndarray | None = None  # (T+1, N, 2)
    actions: np.ndarray | None = None  # (T, 2) executed commands (holonomic: world vx, vy; unicycle: v, rot)
    labels: np.ndarray | None = None  # (T, 2) clean expert action when exploration noise was added
    phase: str = "test"
    min_separation: float | None = None  # m, smallest d_min over the episode; computed from d_min when None
    episode_id: int | None = None  # the simulator's episode counter, where the source has one (ROS, bags)
    start_time_ns: int | None = None  # stamp of the first state, where the source has one (bags)
    extra: dict = field(default_factory=dict)  # e.g. "human_v_pref": (N,)

    def __post_init__(self) -> None:
        self.outcome = Outcome.parse(self.outcome)
        if self.min_separation is None:
            if self.d_min is not None:
                self.min_separation = float(np.min(self.d_min)) if len(self.d_min) else math.inf
            else:
                self.min_separation = math.nan

    @property
    def steps(self) -> int:
        return int(len(self.robot_path)) - 1

    @property
    def human_starts(self) -> np.ndarray:
        """(N, 2) the humans' positions at step 0."""
        return self.human_paths[0]
