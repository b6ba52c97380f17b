"""The ``snce-nav collect`` job: the fast in-process demonstration collector, writing rosbag2 (MCAP) bags.

``collect --shards N`` splits a large collection into N bags, ``DIR/shard_000`` ..., each one run of the
sweep runner (``snce_nav.jobs.sweep``: the local pool, or Ray tasks with ``--ray``), after writing the
plan ``DIR/shards.json``. Shards split the episodes on batch boundaries and give each batch the noise
stream it has in the unsharded collection (``snce_nav.sim.noise``: per batch by default; with
``--noise-stream episode`` each episode's own, the stream policy_node's ``action_noise`` / ``noise_seed``
draw in the ROS graph), so the shards hold, episode for episode, the bag the same command without
``--shards`` writes. A shard is done when its bag is finished (metadata.yaml); an
interrupted collection resumes with the shards missing, and a shard cut short is collected again.
``read_sharded`` reads the shards back as one dataset, refusing a shard with an episode missing, repeated
or foreign; ``check_shards`` lists the checked bags (e.g. for ``train-rainbow-offline --data``).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Iterator

from snce_nav.data.reader import read_bag, read_metadata
from snce_nav.data.writer import BagWriter
from snce_nav.errors import SnceNavError
from snce_nav.eval.rollout import iter_episodes, run_batch
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.episode import EpisodeRecord
from snce_nav.sim.noise import NOISE_STREAMS, check_noise_stream

SHARDS_FILE = "shards.json"  # in a sharded collection's directory: the plan and the settings of every shard
SHARDS_FORMAT = "snce_nav_shards/1"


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
    noise_stream: str = "batch",
    checkpoint: Path | None = None,
    batch_size: int = 500,
    progress: bool = True,
    only: tuple[int, int] | None = None,
) -> dict:
    """Run ``episodes`` cases of ``phase`` with the policy and record every one to the bag ``out_dir``.

    With ``noise`` > 0 the executed command is the policy's plus U(-noise, noise) per axis (drawn as
    ``noise_stream`` says: ``snce_nav.sim.noise``) and the clean policy action is stored on /expert/cmd_vel
    as the label. Episodes are written as they finish.
    ``only`` = (first, count): only those of the episodes, as they are in the whole collection (a shard).
    Returns a summary (episodes, outcomes, wall time, bag size).
    """
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if noise < 0:
        raise ValueError(f"--noise must be >= 0, got {noise}")
    check_noise_stream(noise_stream)
    policy = make_policy(policy_name, checkpoint)
    every = phase_seeds(phase, episodes, seed_offset)
    seeds = every if only is None else every[only[0]:only[0] + only[1]]
    metadata = {
        "generator": "snce-nav collect",
        "policy": policy_name,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "phase": phase,
        "seeds": {"first": seeds[0], "last": seeds[-1], "count": len(seeds)},
        "noise": noise,
        "noise_seed": noise_seed,
        "noise_stream": NOISE_STREAMS[noise_stream],
        "sim_config": config.to_dict(),
    }
    counts = {name: 0 for name in ("success", "collision", "timeout")}
    t0 = time.perf_counter()
    with BagWriter(out_dir, metadata, kinematics=config.kinematics.value) as writer:
        records = (iter_episodes(policy, config, seeds, batch_size=batch_size, noise=noise, noise_seed=noise_seed,
                                 noise_stream=noise_stream, phase=phase, progress=progress) if only is None else
                   _batches(policy, config, every, *only, batch_size=batch_size, noise=noise, noise_seed=noise_seed,
                            noise_stream=noise_stream, phase=phase))
        for record in records:
            writer.write_record(record)
            counts[record.outcome.label] += 1
    wall = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in Path(out_dir).rglob("*") if f.is_file())
    return {"bag": str(out_dir), "episodes": len(seeds), "outcomes": counts,
            "success_rate": counts["success"] / len(seeds), "wall_s": round(wall, 3),
            "episodes_per_s": round(len(seeds) / wall, 1), "bag_bytes": size}


class ShardError(SnceNavError):
    """A sharded collection that is not whole (a shard missing, cut short, or holding other episodes), or a
    directory that holds another collection."""


def shard_plan(episodes: int, shards: int, batch_size: int) -> list[tuple[int, int]]:
    """(first episode, episodes) of each shard: whole batches of ``batch_size``, spread evenly."""
    batches = math.ceil(episodes / batch_size)
    if not 1 <= shards <= batches:
        raise ValueError(f"--shards {shards}: between 1 and the {batches} batch(es) of {batch_size} episodes in "
                         f"--episodes {episodes} (a lower --batch-size gives more)")
    edges = [min(episodes, (batches * i // shards) * batch_size) for i in range(shards + 1)]
    return [(a, b - a) for a, b in zip(edges, edges[1:])]


def _shard_name(i: int) -> str:
    return f"shard_{i:03d}"


def _read_plan(root: Path) -> dict[str, Any]:
    path = root / SHARDS_FILE
    try:
        plan = json.loads(path.read_text())
    except OSError as exc:
        raise ShardError(f"{path}: no sharded collection here ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise ShardError(f"{path}: not a readable shard plan ({exc})") from None
    if not isinstance(plan, dict) or plan.get("format") != SHARDS_FORMAT:
        raise ShardError(f"{path}: not a shard plan of format {SHARDS_FORMAT}")
    return plan


def collect_sharded(*, shards: int, out_dir: Path, parallel: int = 2, ray: str | None = None,
                    **settings: Any) -> dict:
    """``collect(**settings)`` as ``shards`` bags under ``out_dir``, each a job of the runner (``parallel``
    here at a time, or Ray tasks at ``ray``); resumes a collection of the same settings. A summary."""
    from snce_nav.jobs.sweep import Job, run_jobs

    config: SimConfig = settings.pop("config")
    checkpoint = settings.get("checkpoint")
    settings = {**settings, "checkpoint": None if checkpoint is None else str(checkpoint)}
    settings.pop("progress", None)
    if settings.get("noise_stream", "batch") == "batch":
        settings.pop("noise_stream", None)  # plans written before the choice existed hold no such key
    plan = {"format": SHARDS_FORMAT, "generator": "snce-nav collect --shards", "settings": settings,
            "sim_config": config.to_dict(),
            "shards": [{"bag": _shard_name(i), "first": a, "episodes": n}
                       for i, (a, n) in enumerate(shard_plan(settings["episodes"], shards, settings["batch_size"]))]}
    out_dir = Path(out_dir)
    if (out_dir / SHARDS_FILE).is_file():
        if _read_plan(out_dir) != plan:
            raise ShardError(f"{out_dir / SHARDS_FILE}: a sharded collection of other settings; it is not "
                             "overwritten: choose another --out")
    elif out_dir.exists():
        raise ShardError(f"{out_dir}: exists and holds no {SHARDS_FILE}; not overwritten: choose another --out")
    else:
        out_dir.mkdir(parents=True)
        (out_dir / SHARDS_FILE).write_text(json.dumps(plan, indent=1) + "\n")
    t0 = time.perf_counter()
    cli = [sys.executable, "-m", "snce_nav.cli.main", "collect", "--out", str(out_dir), "--no-progress", "--shard"]
    run_jobs([Job(s["bag"], [*cli, str(i)], out_dir / s["bag"], done="metadata.yaml", log_name="collect.log",
                  fresh=True) for i, s in enumerate(plan["shards"])], parallel, ray)
    bags = check_shards(out_dir)
    wall = time.perf_counter() - t0
    return {"bag": str(out_dir), "shards": len(bags), "episodes": settings["episodes"], "wall_s": round(wall, 3),
            "bag_bytes": sum(f.stat().st_size for f in out_dir.rglob("*") if f.is_file())}


def collect_shard(out_dir: Path, shard: int) -> dict:
    """Shard ``shard`` of the plan in ``out_dir`` (what each job of ``collect_sharded`` runs): its batches
    with the noise of their place in the whole collection, to the bag ``out_dir/shard_NNN``."""
    plan = _read_plan(Path(out_dir))
    if not 0 <= shard < len(plan["shards"]):
        raise ShardError(f"--shard {shard}: {Path(out_dir) / SHARDS_FILE} plans shards 0-{len(plan['shards']) - 1}")
    s, settings = plan["shards"][shard], plan["settings"]
    checkpoint = None if settings["checkpoint"] is None else Path(settings["checkpoint"])
    return collect(**{**settings, "checkpoint": checkpoint}, config=SimConfig.from_dict(plan["sim_config"]),
                   out_dir=Path(out_dir) / s["bag"], only=(s["first"], s["episodes"]), progress=False)


def _batches(policy: Any, config: SimConfig, seeds: list[int], first: int, count: int, *, batch_size: int,
             noise: float, noise_seed: int, noise_stream: str, phase: str) -> Iterator[EpisodeRecord]:
    """Episodes ``first`` .. ``first + count`` of ``seeds``, batch by batch (``first`` is a batch boundary),
    each batch with the noise it has in the whole collection (``snce_nav.sim.noise``)."""
    for start in range(first, first + count, batch_size):
        yield from run_batch(policy, config, seeds[start:min(start + batch_size, first + count)], noise=noise,
                             noise_seed=noise_seed, noise_stream=noise_stream, batch_start=start, phase=phase)


def check_shards(root: Path) -> list[Path]:
    """The shard bags of the collection ``root``, each checked (from its metadata) to be finished and to
    hold exactly its planned episodes; a shard that does not is refused by name."""
    plan = _read_plan(Path(root))
    seeds = phase_seeds(plan["settings"]["phase"], plan["settings"]["episodes"], plan["settings"]["seed_offset"])
    bags = []
    for s in plan["shards"]:
        bag = Path(root) / s["bag"]
        if not (bag / "metadata.yaml").is_file():
            raise ShardError(f"{bag}: shard missing or unfinished (no metadata.yaml); run the same collect again")
        written = read_metadata(bag).get("bag", {}).get("episode_seeds")
        _check_seeds(bag, written, seeds[s["first"]:s["first"] + s["episodes"]])
        bags.append(bag)
    return bags


def _check_seeds(bag: Path, found: list[int] | None, planned: list[int]) -> None:
    if found == planned:
        return
    found = list(found or [])
    missing = sorted(set(planned) - set(found))
    extra = sorted(set(found) - set(planned))
    repeated = sorted({x for x in found if found.count(x) > 1})
    what = (f"episode seed {missing[0]} missing" if missing else f"episode seed {extra[0]} not of this shard"
            if extra else f"episode seed {repeated[0]} repeated" if repeated else "episodes out of order")
    raise ShardError(f"{bag}: {what} ({len(found)} episodes, {len(planned)} planned)")


def read_sharded(root: Path) -> list[EpisodeRecord]:
    """Every episode of a sharded collection in seed order, as one dataset: each shard read and checked to
    hold exactly its planned episodes (none missing, none twice, none of another shard)."""
    plan = _read_plan(Path(root))
    seeds = phase_seeds(plan["settings"]["phase"], plan["settings"]["episodes"], plan["settings"]["seed_offset"])
    records: list[EpisodeRecord] = []
    for bag, s in zip(check_shards(root), plan["shards"]):
        shard = read_bag(bag)
        _check_seeds(bag, [r.seed for r in shard], seeds[s["first"]:s["first"] + s["episodes"]])
        records += shard
    return records


__all__ = ["SHARDS_FILE", "ShardError", "check_shards", "collect", "collect_shard", "collect_sharded", "read_sharded",
           "shard_plan"]
