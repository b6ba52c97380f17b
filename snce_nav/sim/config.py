"""Simulator settings: CrowdNav's env.config defaults, validated."""
from __future__ import annotations

import functools
import json
import math
from dataclasses import asdict, dataclass, fields
from enum import Enum
from pathlib import Path
from typing import Any, Sequence

from snce_nav.sim.errors import ConfigError, ConfigFileError


class Scenario(str, Enum):
    CIRCLE_CROSSING = "circle_crossing"
    SQUARE_CROSSING = "square_crossing"


class Kinematics(str, Enum):
    HOLONOMIC = "holonomic"
    UNICYCLE = "unicycle"


class Reward(str, Enum):
    """Which reward the simulator gives: CrowdNav's (the default, reported by every evaluation) or the
    Social-NCE paper's dense reward for reinforcement learning (``snce_nav.sim.rules.dense_reward``)."""

    CROWDNAV = "crowdnav"
    DENSE = "dense"


class Phase(str, Enum):
    TRAIN = "train"
    VAL = "val"
    TEST = "test"


# CrowdNav: counter_offset = {train: val+test capacity, val: 0, test: val capacity}
SEED_OFFSETS = {Phase.VAL: 0, Phase.TEST: 1000, Phase.TRAIN: 2000}
CASE_COUNTS = {Phase.VAL: 100, Phase.TEST: 500}


# The most humans a simulator takes: every array, state message and bag holds each one.
MAX_HUMAN_NUM = 1000
# The most steps an episode may have (time_limit / dt).
MAX_EPISODE_STEPS = 1_000_000


@functools.lru_cache(maxsize=64)
def steps_to_timeout(time_limit: float, dt: float) -> int:
    """The step at which an episode that nothing else ends times out: time += dt after each step (floating
    point, so 110 steps of 0.1 s sum to 10.999...), and the step taken at time >= time_limit - 1 is the last."""
    t, n = 0.0, 0
    while t < time_limit - 1:
        t += dt
        n += 1
    return n + 1


@dataclass(frozen=True)
class SimConfig:
    """One crowd-navigation environment. Defaults are CrowdNav's (env.config, invisible robot)."""

    dt: float = 0.25  # s per step
    time_limit: float = 25.0  # s; timeout once the time before a step is >= time_limit - 1
    human_num: int = 5
    scenario: Scenario = Scenario.CIRCLE_CROSSING
    circle_radius: float = 4.0  # m
    square_width: float = 10.0  # m
    human_radius: float = 0.3  # m
    human_v_pref: float = 1.0  # m/s
    randomize_attributes: bool = False  # humans: v_pref ~ U[0.5, 1.5], radius ~ U[0.3, 0.5]
    robot_radius: float = 0.3
    robot_v_pref: float = 1.0
    robot_visible: bool = False  # humans react to the robot only when visible
    kinematics: Kinematics = Kinematics.HOLONOMIC
    rotation_limit: float = math.pi / 4  # unicycle: |rotation per step| <= this
    discomfort_dist: float = 0.2  # m
    discomfort_penalty_factor: float = 0.5
    success_reward: float = 1.0
    collision_penalty: float = -0.25
    gamma: float = 0.9  # discount of the reported return: gamma^(t*dt*v_pref)
    reward: Reward = Reward.CROWDNAV  # the reward of each step; evaluation reports CrowdNav's return regardless
    dense_alpha: float = 0.08  # dense reward: weight of the progress towards the goal (m)
    # Humans' ORCA (crowd_nav/policy/orca.py)
    orca_neighbor_dist: float = 10.0
    orca_max_neighbors: int = 10
    orca_time_horizon: float = 5.0
    orca_time_horizon_obst: float = 5.0
    human_safety_space: float = 0.0

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "scenario", Scenario(self.scenario))
        except ValueError:
            raise ConfigError("scenario", self.scenario,
                              f"unknown scenario; choose one of {[s.value for s in Scenario]}") from None
        try:
            object.__setattr__(self, "reward", Reward(self.reward))
        except ValueError:
            raise ConfigError("reward", self.reward,
                              f"unknown reward; choose one of {[r.value for r in Reward]}") from None
        try:
            object.__setattr__(self, "kinematics", Kinematics(self.kinematics))
        except ValueError:
            raise ConfigError("kinematics", self.kinematics,
                              f"unknown kinematics; choose one of {[k.value for k in Kinematics]}") from None
        positive = ("dt", "time_limit", "circle_radius", "square_width", "human_radius", "human_v_pref",
                    "robot_radius", "robot_v_pref", "orca_neighbor_dist", "orca_time_horizon",
                    "orca_time_horizon_obst", "rotation_limit")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(name, value, "must be a finite number")
            if value <= 0:
                raise ConfigError(name, value, "must be > 0")
        for name in ("human_num", "orca_max_neighbors"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(name, value, "must be an integer")
            if value < 0:
                raise ConfigError(name, value, "must be >= 0")
        if self.human_num > MAX_HUMAN_NUM:  # arrays and messages hold every human: beyond this, memory runs out
            raise ConfigError("human_num", self.human_num, f"must be <= {MAX_HUMAN_NUM}")
        for name in ("discomfort_dist", "discomfort_penalty_factor", "human_safety_space", "dense_alpha"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(name, value, "must be a finite number >= 0")
        if not 0 < self.gamma <= 1:
            raise ConfigError("gamma", self.gamma, "must be in (0, 1]")
        if self.time_limit < 1 + self.dt:
            raise ConfigError("time_limit", self.time_limit, "must leave at least one step (>= 1 + dt)")
        if (self.time_limit - 1) / self.dt > MAX_EPISODE_STEPS:  # every rollout array has a row per step
            raise ConfigError("dt", self.dt, f"leaves more than {MAX_EPISODE_STEPS:,} steps in time_limit "
                                             f"{self.time_limit:g} s")

    @property
    def max_steps(self) -> int:
        """Upper bound on the number of steps of an episode: the timeout step is the first whose time before it,
        dt summed step by step as the simulator sums it, reaches time_limit - 1 (``steps_to_timeout``)."""
        return max(int(math.ceil((self.time_limit - 1) / self.dt)) + 1, steps_to_timeout(self.time_limit, self.dt))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["scenario"] = self.scenario.value
        d["kinematics"] = self.kinematics.value
        d["reward"] = self.reward.value
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SimConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(unknown[0], d[unknown[0]], f"unknown field; known fields: {sorted(known)}")
        return cls(**d)

    @classmethod
    def from_file(cls, path: Path) -> "SimConfig":
        """The SimConfig of a YAML (.yaml/.yml) or JSON file of SimConfig fields; every error
        (ConfigFileError) names the file."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigFileError(f"{path}: cannot be read: {exc.strerror or exc}") from None
        if path.suffix in (".yaml", ".yml"):
            import yaml

            try:
                fields_ = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                mark = getattr(exc, "problem_mark", None)
                where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
                raise ConfigFileError(f"{path}: not valid YAML: {getattr(exc, 'problem', None) or exc}{where}") from None
        else:
            try:
                fields_ = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ConfigFileError(f"{path}: not valid JSON: {exc}") from None
        if fields_ is None:
            fields_ = {}
        if not isinstance(fields_, dict):
            raise ConfigFileError(f"{path}: expected a mapping of SimConfig fields, got {type(fields_).__name__}")
        try:
            return cls.from_dict(fields_)
        except ConfigError as exc:
            raise ConfigFileError(f"{path}: {exc}") from None
        except TypeError as exc:  # SimConfig(**fields) with keys that are not strings
            raise ConfigFileError(f"{path}: {exc}") from None


def phase_seeds(phase: Phase | str, episodes: int, seed_offset: int | None = None) -> list[int]:
    """CrowdNav's case seeds: episode i of a phase uses offset[phase] + i."""
    phase = Phase(phase)
    offset = SEED_OFFSETS[phase] if seed_offset is None else int(seed_offset)
    return [offset + i for i in range(int(episodes))]


def seed_runs(seeds: Sequence[int]) -> list[list[int]]:
    """Seeds as [first, last] runs of consecutive seeds: 2,600 missing seeds in a handful of pairs."""
    runs: list[list[int]] = []
    for seed in sorted(int(x) for x in seeds):
        if runs and seed == runs[-1][1] + 1:
            runs[-1][1] = seed
        else:
            runs.append([seed, seed])
    return runs
