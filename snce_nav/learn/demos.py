"""Demonstration bags -> training tensors for imitation (BC) with Social-NCE futures.

Every step t of every episode becomes one sample: the rotated joint state at t (robot-centric frame
whose x-axis points to the goal), the expert's clean action in that frame, and for each horizon dt
the robot's and the humans' positions at t + dt in the same frame (relative to the robot at t),
with a mask that is False when t + dt runs past the end of the episode.

Options give the official Social-NCE code's variants (docs/snce.md, "Two presets"): ``inputs="world"``
(world-frame joint state and label, ``bc_policy.world_joint_state``), ``key_frame="world"`` (futures in
world axes, relative to the robot at t) and ``key_validity="official"`` (a sample's keys exist only when
its longest horizon stays within the episode's recorded pre-action states), and ``first_samples`` (the
official code trains on a leading fraction of the samples, not of the episodes).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from snce_nav.data import read_bag, read_metadata
from snce_nav.data.conventions import TOPIC_EXPERT_CMD_VEL
from snce_nav.data.reader import bag_has_topic
from snce_nav.data.labels import assumed_note, missing_reason
from snce_nav.policies.bc_policy import world_joint_state
from snce_nav.policies.sarl import goal_frame, rotate_joint_state, to_goal_frame
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.rules import robot_velocity
from snce_nav.sim.episode import EpisodeRecord, Outcome


@dataclass
class DemoTensors:
    """S samples, N humans, H horizons. All float32 except masks (bool) and ids (int64)."""

    state: torch.Tensor  # (S, N, 13) rotated joint state; (S, N, 10) world joint state with inputs="world"
    human_mask: torch.Tensor  # (S, N)
    label: torch.Tensor  # (S, 2) expert velocity in the rotated frame (world frame with inputs="world")
    robot_future: torch.Tensor  # (S, H, 2) key frame (goal or world axes), relative to the robot at t
    human_future: torch.Tensor  # (S, H, N, 2)
    future_mask: torch.Tensor  # (S, H)
    episode: torch.Tensor  # (S,) index of the episode the sample comes from
    horizons: tuple[int, ...]
    episodes: int

    def __len__(self) -> int:
        return int(self.state.shape[0])


INPUTS = ("rotated", "world")
KEY_FRAMES = ("goal", "world")
KEY_VALIDITY = ("ours", "official")


def episode_samples(ep: EpisodeRecord, horizons: Sequence[int], inputs: str = "rotated", key_frame: str = "goal",
                    key_validity: str = "ours", kinematics: str = "holonomic") -> dict[str, np.ndarray]:
    """The samples of one episode (T of them) as numpy arrays (the options: the module's docstring).

    A unicycle robot's labels (v, rotation) become the world velocity they move the robot with (turn, then
    drive: ``rules.robot_velocity``), so the network learns the same target as for a holonomic robot; its
    rotated state carries the robot's heading in the goal frame (CrowdNav's theta), so it knows which
    velocities it can reach, and the policy turns a prediction back into (v, rotation)."""
    if ep.labels is None:
        raise ValueError(f"episode seed={ep.seed} has no label: no /expert/cmd_vel, and its executed commands "
                         "carry exploration noise")
    for name, value, allowed in (("inputs", inputs, INPUTS), ("key_frame", key_frame, KEY_FRAMES),
                                 ("key_validity", key_validity, KEY_VALIDITY)):
        if value not in allowed:
            raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
    T, N = ep.steps, ep.human_paths.shape[1]
    rp, rv = ep.robot_path[:T], ep.robot_vel[:T]
    goal = np.broadcast_to(ep.robot_goal, rp.shape)
    cos, sin = goal_frame(rp, goal)
    unicycle = Kinematics(kinematics) is Kinematics.UNICYCLE
    labels = np.asarray(ep.labels, dtype=np.float64)
    if unicycle:
        if inputs == "world" or ep.robot_theta is None:
            raise ValueError(f"episode seed={ep.seed}: a unicycle robot's demonstrations need the rotated inputs "
                             "(--encoder sarl) and the robot's heading in the bag")
        labels = robot_velocity(labels, ep.robot_theta[:T], holonomic=False)
    if inputs == "world":
        state = world_joint_state(rp, rv, goal, ep.human_paths[:T], ep.human_vel[:T])
        label = labels
    else:
        state = rotate_joint_state(rp, rv, goal, np.full(T, ep.robot_radius), np.full(T, ep.v_pref),
                                   ep.human_paths[:T], ep.human_vel[:T], np.broadcast_to(ep.human_radius, (T, N)),
                                   robot_theta=ep.robot_theta[:T] if unicycle else None)
        label = to_goal_frame(labels, cos, sin)
    if key_frame == "world":  # world axes: the identity rotation
        cos, sin = np.ones(T), np.zeros(T)
    H = len(horizons)
    robot_future = np.zeros((T, H, 2))
    human_future = np.zeros((T, H, N, 2))
    future_mask = np.zeros((T, H), dtype=bool)
    t = np.arange(T)
    for k, dt in enumerate(horizons):
        # ours: state T (after the last action) exists in the bag. official (dataset.py, sampling.py
        # _valid_check): the seeds come from the T pre-action states, and a sample whose longest horizon
        # leaves the episode loses all its keys
        ok = t + dt <= T if key_validity == "ours" else t + max(horizons) <= T - 1
        idx = np.minimum(t + dt, T)
        future_mask[:, k] = ok
        robot_future[:, k] = to_goal_frame(ep.robot_path[idx] - rp, cos, sin)
        human_future[:, k] = to_goal_frame(ep.human_paths[idx] - rp[:, None], cos[:, None], sin[:, None])
    return {"state": state, "label": label, "robot_future": robot_future, "human_future": human_future,
            "future_mask": future_mask, "human_mask": np.ones((T, N), dtype=bool)}


def load_demonstrations(
    bag: Path | str,
    max_episodes: int | None = None,
    horizons: Sequence[int] = (1, 2, 3, 4),
    allow_partial: bool = False,
    successful_only: bool = False,
    **options: str,
) -> DemoTensors:
    """Read a demonstration bag and turn its first ``max_episodes`` episodes into tensors.

    ``successful_only`` then drops the episodes that did not reach the goal (the reference keeps the
    samples of positive value, which a bag cannot tell as it stores no per-step rewards; on the
    demonstrations of ``snce-nav collect --policy sarl --noise 0.2`` the two keep the same samples,
    ``benchmarks/official_sample_filter.py``).
    ``options``: ``inputs``, ``key_frame``, ``key_validity`` of ``episode_samples``; the robot's kinematics
    is the bag's (its recorded simulator settings; holonomic when it records none).

    Any bag of crowd episodes serves (``snce-nav collect``, ``evaluate --record``, recorder_node): each
    step's label is its /expert/cmd_vel command, else its executed /cmd_vel (``snce_nav.data.labels``: a
    bag whose metadata says noise was injected but that holds no /expert/cmd_vel is refused in one line;
    one that says nothing about noise gets a printed ``note:`` line).
    """
    config = bag_sim_config(bag)
    options.setdefault("kinematics", (config or SimConfig()).kinematics.value)
    episodes = read_bag(bag, allow_partial=allow_partial)
    if max_episodes is not None:
        if max_episodes > len(episodes):
            raise ValueError(f"{bag}: asked for {max_episodes} demonstrations, the bag holds {len(episodes)}")
        episodes = episodes[:max_episodes]
    if successful_only:
        episodes = [ep for ep in episodes if ep.outcome is Outcome.SUCCESS]
    meta = read_metadata(bag)
    unlabelled = [ep for ep in episodes if ep.labels is None]
    if unlabelled:
        raise ValueError(missing_reason(bag, meta, unlabelled[0].seed))
    note = assumed_note(bag, meta, bag_has_topic(bag, TOPIC_EXPERT_CMD_VEL))
    if note is not None:
        print(f"note: {note}", file=sys.stderr, flush=True)
    return demonstrations_from_episodes(episodes, horizons, **options)


def demonstrations_from_episodes(episodes: Sequence[EpisodeRecord], horizons: Sequence[int] = (1, 2, 3, 4),
                                 **options: str) -> DemoTensors:
    parts = [episode_samples(ep, horizons, **options) for ep in episodes if ep.steps > 0]
    if not parts:
        raise ValueError("no demonstration steps to learn from")
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    episode = np.concatenate([np.full(len(p["label"]), i) for i, p in enumerate(parts)])
    f32 = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return DemoTensors(state=f32(cat["state"]), human_mask=torch.as_tensor(cat["human_mask"]),
                       label=f32(cat["label"]), robot_future=f32(cat["robot_future"]),
                       human_future=f32(cat["human_future"]), future_mask=torch.as_tensor(cat["future_mask"]),
                       episode=torch.as_tensor(episode, dtype=torch.int64), horizons=tuple(horizons),
                       episodes=len(parts))


def official_split(samples: int, holdout: float, fraction: float) -> int:
    """How many leading samples the official code trains on (``crowd_nav/utils/dataset.py``
    ``split_dataset``): the last ``int(holdout * S)`` samples are its validation set, and it trains on
    the first ``int((S - int(holdout * S)) * fraction)`` (``percent_label``) of the rest."""
    held = int(holdout * samples)
    return int((samples - held) * fraction)


def first_samples(data: DemoTensors, count: int) -> DemoTensors:
    """The first ``count`` samples (in bag order; the last episode may be cut), episodes counted anew."""
    if not 0 < count <= len(data):
        raise ValueError(f"first_samples: {count} samples asked of {len(data)}")
    cut = slice(0, count)
    episode = data.episode[cut]
    return DemoTensors(state=data.state[cut], human_mask=data.human_mask[cut], label=data.label[cut],
                       robot_future=data.robot_future[cut], human_future=data.human_future[cut],
                       future_mask=data.future_mask[cut], episode=episode, horizons=data.horizons,
                       episodes=int(episode[-1]) + 1)


def bag_sim_config(bag: Path | str) -> SimConfig | None:
    """The simulator settings a demonstration bag was recorded with (``sim_config`` of its metadata, which
    ``snce-nav collect``, ``evaluate --record`` and the recorder write): the settings its policies are
    evaluated on. None when the bag does not record them."""
    meta = read_metadata(bag).get("sim_config")
    return None if meta is None else SimConfig.from_dict(meta)
