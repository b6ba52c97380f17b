"""The ``snce-nav collect`` job: the fast in-process demonstration collector, writing rosbag2 (MCAP) bags."""
from __future__ import annotations

import time
from pathlib import Path

from snce_nav.data.writer import BagWriter
from snce_nav.eval.runner import iter_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig, phase_seeds


def collect(
    *,
    policy_name: str,
    config: SimConfig,
    episodes: int,
    out_dir: Path,
    phase: str = "train",
    seed_offset: int | None = None,
    noise: float = 0.0,
    noise_seed: int = 0,
    checkpoint: Path | None = None,
    batch_size: int = 500,
    progress: bool = True,
) -> dict:
    """Run ``episodes`` cases of ``phase`` with the policy and record every one to the bag ``out_dir``.

    With ``noise`` > 0 the executed command is the policy's plus U(-noise, noise) per axis and the
    clean policy action is stored on /expert/cmd_vel as the label. Episodes are written as they finish.
    Returns a summary (episodes, outcomes, wall time, bag size).
    """
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if noise < 0:
        raise ValueError(f"--noise must be >= 0, got {noise}")
    policy = make_policy(policy_name, checkpoint)
    seeds = phase_seeds(phase, episodes, seed_offset)
    metadata = {
        "generator": "snce-nav collect",
        "policy": policy_name,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "phase": phase,
        "seeds": {"first": seeds[0], "last": seeds[-1], "count": len(seeds)},
        "noise": noise,
        "noise_seed": noise_seed,
        "sim_config": config.to_dict(),
    }
    counts = {name: 0 for name in ("success", "collision", "timeout")}
    t0 = time.perf_counter()
    with BagWriter(out_dir, metadata, kinematics=config.kinematics.value) as writer:
        for record in iter_episodes(policy, config, seeds, batch_size=batch_size, noise=noise,
                                    noise_seed=noise_seed, phase=phase, progress=progress):
            writer.write_record(record)
            counts[record.outcome.label] += 1
    wall = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in Path(out_dir).rglob("*") if f.is_file())
    return {"bag": str(out_dir), "episodes": len(seeds), "outcomes": counts,
            "success_rate": counts["success"] / len(seeds), "wall_s": round(wall, 3),
            "episodes_per_s": round(len(seeds) / wall, 1), "bag_bytes": size}


__all__ = ["collect"]
