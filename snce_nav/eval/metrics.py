"""Episode metrics: turn a list of EpisodeRecords into the JSON summary of `snce-nav evaluate`.

The same function serves every backend (in-process, ROS, Zenoh), so equal seeds give equal numbers.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from snce_nav.sim.config import SimConfig
from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.sim.rules import dense_rewards_of_path, discounted_return

DISCOMFORT_DIST = 0.2  # m, CrowdNav's discomfort distance (body to body)
PERSONAL_SPACE = 0.5  # m, body to body; see `summarize`
DENSE_ALPHA = SimConfig.dense_alpha  # the dense reward's progress weight and the return's discount: SimConfig's
GAMMA = SimConfig.gamma


def _finite_or_none(x: float | None) -> float | None:
    """A plain float, or None for None / inf / nan (JSON has no infinity)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and population std (ddof=0) of per-episode values; (None, None) for an empty sequence.

    The same rule as the protocol's mean ± std over checkpoints (``snce_nav.eval.protocol.mean_std``), but
    summed the way numpy sums (pairwise), where the protocol's are correctly rounded. The two differ in
    the last bit for some inputs (the reward of bc-vanilla on the 500 test cases, for one), and every
    ``snce-nav evaluate`` figure and every per-checkpoint figure of the committed reports was made this
    way, so this one stays as it is.
    """
    if len(values) == 0:
        return None, None
    arr = np.asarray(values, dtype=float)
    return _finite_or_none(arr.mean()), _finite_or_none(arr.std())


def path_length(robot_path: np.ndarray) -> float:
    """Length (m) of a polyline `robot_path: (T+1, 2)`: sum of its segment lengths."""
    path = np.asarray(robot_path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 2:
        raise ValueError(f"robot_path must have shape (T+1, 2), got {path.shape}")
    if len(path) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def dense_return(rec: EpisodeRecord, alpha: float = DENSE_ALPHA, gamma: float = GAMMA) -> float | None:
    """The episode's return under the Social-NCE paper's dense reward (``rules.dense_reward``), discounted
    as CrowdNav's return (gamma^(t dt v_pref)); None when the record has no per-step d_min (bags)."""
    if rec.d_min is None:
        return None
    rewards = dense_rewards_of_path(alpha, rec.robot_path, rec.robot_goal, rec.d_min, rec.outcome)
    return discounted_return(rewards, gamma, rec.dt, rec.v_pref)


def _per_episode(rec: EpisodeRecord) -> dict[str, Any]:
    return {
        "seed": int(rec.seed),
        "outcome": Outcome.parse(rec.outcome).label,
        "time": float(rec.time),
        "return": float(rec.ret),
        "min_separation": _finite_or_none(rec.min_separation),
        "steps": rec.steps,
        "path_length": path_length(rec.robot_path),
        "human_starts": np.asarray(rec.human_starts, dtype=float).reshape(-1, 2).tolist(),
        "human_goals": np.asarray(rec.human_goals, dtype=float).reshape(-1, 2).tolist(),
    }


def summarize(
    records: Sequence[EpisodeRecord],
    *,
    discomfort_dist: float = DISCOMFORT_DIST,
    personal_space: float = PERSONAL_SPACE,
    dense_alpha: float = DENSE_ALPHA,
    gamma: float = GAMMA,
) -> dict[str, Any]:
    """Aggregate finished episodes into the `snce-nav evaluate` JSON contract.

    Rates are fractions of episodes. `nav_time` / `nav_time_std` are the mean and population std of
    the time of successful episodes (s). `reward_mean` / `reward_std` are the mean and population std
    of the discounted return `ret` over all episodes (the reward the simulator gave: CrowdNav's unless
    configured otherwise). `dense_reward_mean` / `dense_reward_std`: the same for the return under the
    Social-NCE paper's dense reward (`dense_return`, progress weight `dense_alpha`, discount `gamma`),
    over the episodes whose records have per-step distances (None for bag records).

    Social metrics use the per-step closest body-to-body distance `d_min` (radii already subtracted):
    - `min_separation_mean`: mean over episodes of each episode's smallest `d_min` (episodes without
      humans, whose `d_min` is all inf, are left out); `min_separation_min`: the smallest of all.
    - `discomfort_frequency`: steps with `d_min < discomfort_dist` over all steps of all episodes
      (CrowdNav's "frequency of being in danger"). Unlike CrowdNav, which only counts steps reported
      as Danger, a terminal step (collision, or timeout while close) counts too if it was that close.
    - `intrusions_per_episode`: mean per episode of the number of steps with `d_min < personal_space`;
      personal space is measured body to body (gap between the two discs), 0.5 m by default, so an
      intrusion means centres closer than r_robot + r_human + 0.5. `intrusion_rate`: such steps over
      all steps.
    - `path_length_mean`: mean robot path length (m) over successful episodes; `path_length_ratio`:
      mean over successes of path length / straight-line distance from start to goal.

    Every value is a plain int / float / str / list / None, so `json.dumps` works; a non-finite number
    (inf when no human was ever present, nan) becomes None, as does a mean over no episodes.

    Raises:
        ValueError: `records` is empty.
    """
    if len(records) == 0:
        raise ValueError("summarize() needs at least one EpisodeRecord; got an empty list")

    n = len(records)
    outcomes = [Outcome.parse(r.outcome) for r in records]
    successes = [r for r, o in zip(records, outcomes) if o is Outcome.SUCCESS]

    nav_time, nav_time_std = _mean_std([r.time for r in successes])
    reward_mean, reward_std = _mean_std([r.ret for r in records])
    dense = [dense_return(r, dense_alpha, gamma) for r in records]
    dense_mean, dense_std = _mean_std([d for d in dense if d is not None])

    min_seps = [r.min_separation for r in records]
    finite_seps = [s for s in min_seps if math.isfinite(s)]
    min_sep_mean, _ = _mean_std(finite_seps)

    # inf < threshold is False, so steps without humans never count as discomfort or intrusion.
    total_steps = sum(r.steps for r in records)
    danger_steps = sum(int(np.count_nonzero(np.asarray(r.d_min) < discomfort_dist)) for r in records)
    intrusions = [int(np.count_nonzero(np.asarray(r.d_min) < personal_space)) for r in records]

    lengths, ratios = [], []
    for r in successes:
        length = path_length(r.robot_path)
        lengths.append(length)
        straight = float(np.linalg.norm(np.asarray(r.robot_goal, float) - np.asarray(r.robot_path, float)[0]))
        if straight > 0.0:
            ratios.append(length / straight)
    path_length_mean, _ = _mean_std(lengths)
    path_length_ratio, _ = _mean_std(ratios)

    return {
        "episodes": n,
        "success_rate": outcomes.count(Outcome.SUCCESS) / n,
        "collision_rate": outcomes.count(Outcome.COLLISION) / n,
        "timeout_rate": outcomes.count(Outcome.TIMEOUT) / n,
        "aborted_rate": outcomes.count(Outcome.ABORTED) / n,  # the graph gave up: the policy stopped answering
        "aborted_seeds": [int(r.seed) for r, o in zip(records, outcomes) if o is Outcome.ABORTED],
        "nav_time": nav_time,
        "nav_time_std": nav_time_std,
        "reward_mean": reward_mean,
        "reward_std": reward_std,
        "dense_reward_mean": dense_mean,
        "dense_reward_std": dense_std,
        "min_separation_mean": min_sep_mean,
        "min_separation_min": _finite_or_none(min(min_seps)),
        "discomfort_frequency": danger_steps / total_steps if total_steps else None,
        "intrusions_per_episode": float(np.mean(intrusions)),
        "intrusion_rate": sum(intrusions) / total_steps if total_steps else None,
        "path_length_mean": path_length_mean,
        "path_length_ratio": path_length_ratio,
        "per_episode": [_per_episode(r) for r in records],
    }
