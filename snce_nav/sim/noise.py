"""Exploration noise of demonstrations (DART-style): U(-noise, noise) per action axis added to the executed
action, the clean action kept as the label. Two streams (``collect --noise-stream``):

- "batch" (the default; every shipped dataset and study was collected with it): one stream per batch of
  episodes simulated together, ``numpy.random.default_rng([noise_seed, first episode of the batch])``, one
  (B, 2) draw per step, the noisy action unclipped (as the official code adds it). It depends on the batch
  size, so it cannot be drawn one episode at a time.
- "episode": the executed command of step t of the episode of case ``seed`` is the clean action plus row t of
  ``episode_noise(noise, noise_seed, seed, max_steps)``, drawn from ``numpy.random.default_rng([noise_seed,
  seed])``; it depends only on (noise_seed, case seed, step), so ``snce-nav collect --noise X --noise-seed S
  --noise-stream episode`` (whatever its batches or shards) and policy_node with ``action_noise:=X
  noise_seed:=S`` (one episode at a time, in the graph) execute the same commands. ``noisy_action`` then
  limits the speed to the robot's v_pref (holonomic: the vector scaled down; unicycle: v clipped, the
  rotation kept), as a robot (and sim_node) would.
"""
from __future__ import annotations

import numpy as np

from snce_nav.sim.config import Kinematics


# the streams, with the name a bag's metadata records for each (noise_stream)
NOISE_STREAMS = {"batch": "per_batch/1", "episode": "per_episode/1"}


def check_noise_stream(stream: str) -> None:
    if stream not in NOISE_STREAMS:
        raise ValueError(f"--noise-stream: {stream!r} is none of {', '.join(NOISE_STREAMS)}")


def episode_noise(noise: float, noise_seed: int, seed: int, steps: int) -> np.ndarray:
    """(steps, 2): the noise added to each step's action in the episode of case ``seed``."""
    rng = np.random.default_rng([int(noise_seed), int(seed)])
    return rng.uniform(-noise, noise, size=(int(steps), 2))


def noisy_action(clean: np.ndarray, noise: np.ndarray, v_pref: np.ndarray | float,
                 kinematics: Kinematics | str) -> np.ndarray:
    """clean + noise, speed limited to v_pref; (..., 2) arrays, v_pref broadcast over the leading axes."""
    out = np.asarray(clean, dtype=np.float64) + np.asarray(noise, dtype=np.float64)
    v_pref = np.asarray(v_pref, dtype=np.float64)
    if Kinematics(kinematics) is Kinematics.HOLONOMIC:
        speed = np.hypot(out[..., 0], out[..., 1])
        scale = np.where(speed > v_pref, v_pref / np.where(speed > 0, speed, 1.0), 1.0)
        return out * scale[..., None]
    out[..., 0] = np.clip(out[..., 0], -v_pref, v_pref)
    return out
