"""`snce-nav train-rainbow-offline`: Rainbow (optionally with Social-NCE) from bags only, no simulator steps.

The paper's offline experiment learns from a fixed dataset of logged episodes. Here a dataset is one or more
bags in the demonstration format (``snce-nav collect``; e.g. ``--policy rainbow-explore --checkpoint
CANDIDATE.pt`` for a checkpoint's free exploration). Any bag of crowd episodes whose commands are those actions serves (``collect``, ``evaluate --record`` in
process or through the ROS graph, recorder_node). Every finished episode becomes its transitions:

- actions: the executed velocity read back as one of the 81 goal-frame actions; a bag whose commands are
  not those actions (another policy's, or noisy ones) is refused naming the episode and step;
- rewards: recomputed with the simulator's step rules under the bag's settings and the dense reward
  (``snce_nav.rl.minari_export.episode_arrays``, which also refuses a bag that does not replay);
- n-step targets and the Social-NCE futures as online (``snce_nav.rl.replay.episode_transitions``).

An online run's bags (one per session of ``train-rainbow --record-bag``) may include a killed session's:
its bag ends mid-file and its episodes after the resumed session's first one are replaced by the
resumed session's, so no episode counts twice.

``--fraction`` keeps that share of the episodes (a random subset drawn with ``--seed``), or of the
transitions with ``--share-over transitions``. Then ``--updates``
updates on the prioritized replay of all of them, the greedy network on the validation cases every
``--val-every`` updates (candidates), the best validation dense return chosen (the later on a tie) and
evaluated once on the test cases; ``run.json`` is the model card. lambda defaults to 0.1 (the paper's
offline value).
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numba
import numpy as np
import torch

from snce_nav.data import read_bag, read_metadata
from snce_nav.data.labels import recorded_noise
from snce_nav.errors import SnceNavError
from snce_nav.flags import add_flags, flag, flag_values
from snce_nav.policies.sarl import goal_frame, holonomic_actions, rotate_joint_state, to_goal_frame
from snce_nav.rl.minari_export import episode_arrays
from snce_nav.policies.rainbow_net import RainbowConfig, RainbowNetwork
from snce_nav.rl.replay import episode_transitions
from snce_nav.rl.run import (SNCE_CHOICES, RainbowArgs, Run, args_dict, choose_candidate, evaluate_network,
                             step_discount, train_config, update_step, validate)
from snce_nav.sim.config import Phase, SimConfig, phase_seeds
from snce_nav.sim.episode import FINISHED, EpisodeRecord, Outcome

SHARE_OVER = ("episodes", "transitions")
ACTION_TOLERANCE = 1e-6  # m/s: how far a recorded command may lie from the action it is read as


class OfflineDataError(SnceNavError):
    """A bag that cannot be an offline-RL dataset (names the bag, episode and what is wrong)."""


@dataclass
class OfflineArgs:
    data: list[str] = flag(default_factory=list, help="bags of the dataset", nargs="+")
    snce: str = flag("none", "Social-NCE auxiliary task: none | random | social")
    weight: float = flag(0.1, "lambda, weight of the Social-NCE loss (the paper's offline value)")
    fraction: float = flag(1.0, "share of the dataset used, in (0, 1]")
    share_over: str = flag("episodes", "what --fraction draws: episodes (whole episodes) | transitions (single "
                                       "transitions from all episodes, each with its n-step return and futures "
                                       "computed on its whole episode)")
    seed: int = flag(0, "seed of torch and of the subset")
    updates: int = flag(20000, "gradient updates")
    val_every: int = flag(2000, "updates between validations (candidates)")
    val_episodes: int = flag(100, "validation cases")
    test_episodes: int = flag(500, "test cases for the chosen model (0: skip)")
    batch_size: int = flag(128, "transitions per update")
    out: str = flag("runs/rainbow-offline", "run directory")
    cache: str = flag("", "directory keeping each bag's transitions for later runs on the same bags (empty: none)")
    threads: int = flag(1, "torch threads")
    progress: bool = flag(True, "print the validations")
    resume: bool = flag(True, "go on from the run directory's state.pt (written with every validation) when a "
                              "killed run left one; --no-resume starts over")


OFFLINE_OUTPUT_FIELDS = ("out", "cache", "threads", "progress", "resume")  # where and how, not what is trained


def action_indices(rec: EpisodeRecord, where: str) -> np.ndarray:
    """(T,) the index among the 81 goal-frame actions of each executed command; refused if not one of them."""
    T = rec.steps
    cos, sin = goal_frame(rec.robot_path[:T], np.broadcast_to(rec.robot_goal, (T, 2)))
    local = to_goal_frame(np.asarray(rec.actions, float), cos, sin)  # (T, 2)
    gap = np.linalg.norm(local[:, None, :] - holonomic_actions(rec.v_pref)[None], axis=-1)  # (T, 81)
    index = gap.argmin(1)
    off = gap[np.arange(T), index]
    if off.max() > ACTION_TOLERANCE:
        t = int(off.argmax())
        raise OfflineDataError(f"{where}: episode seed={rec.seed} step {t}: command {rec.actions[t].tolist()} is "
                               f"{off[t]:.3g} m/s from every one of the 81 actions (not a Rainbow policy's bag)")
    return index


CACHE_VERSION = 1  # bump when the transitions a bag gives change


def _episode_parts(bag: Path, records: Sequence[EpisodeRecord], config: SimConfig, n: int,
                   horizons: Sequence[int]) -> list[dict[str, np.ndarray]]:
    """The transitions of each of a bag's finished episodes, one dict per episode."""
    gamma = step_discount(config)
    parts = []
    for rec in records:
        T, N = rec.steps, rec.human_paths.shape[1]
        rewards = episode_arrays(rec, config)["rewards"]
        states = rotate_joint_state(rec.robot_path, rec.robot_vel, np.broadcast_to(rec.robot_goal, (T + 1, 2)),
                                    np.full(T + 1, rec.robot_radius), np.full(T + 1, rec.v_pref), rec.human_paths,
                                    rec.human_vel, np.broadcast_to(rec.human_radius, (T + 1, N)))
        parts.append(episode_transitions(states, np.ones((T + 1, N), bool), action_indices(rec, str(bag)), rewards,
                                         rec.robot_path, rec.human_paths, rec.robot_goal,
                                         rec.outcome in (Outcome.SUCCESS, Outcome.COLLISION), n, gamma, horizons))
    return parts


def _cache_path(cache: Path, bag: Path, config: SimConfig, n: int, horizons: Sequence[int]) -> Path:
    """Where a bag's transitions are kept: named by the bag's files (path, size, mtime) and everything that
    shapes its transitions, so a changed bag or setting never reads a stale entry."""
    files = sorted((str(f.resolve()), f.stat().st_size, f.stat().st_mtime_ns) for f in bag.iterdir() if f.is_file())
    key = json.dumps([CACHE_VERSION, files, config.to_dict(), n, list(horizons)], sort_keys=True)
    return cache / f"{bag.name}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"


def _bag_arrays(bag: Path, config: SimConfig, n: int, horizons: Sequence[int], cache: Path | None,
                cut: bool = False) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """All transitions of a bag's finished episodes and each one's episode index (0 .. episodes - 1 in the
    bag's order); read from ``cache`` when it holds them, else built (and kept there). ``cut``: the bag
    may end mid-file (a killed session's), its complete episodes are read."""
    path = _cache_path(cache, bag, config, n, horizons) if cache is not None else None
    if path is not None and path.is_file():
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        return arrays, arrays.pop("_episode")
    records = [r for r in read_bag(bag, allow_partial=cut) if r.outcome in FINISHED and r.steps > 0]
    if not records:
        return {}, np.zeros(0, np.int64)
    parts = _episode_parts(bag, records, config, n, horizons)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    episode = np.repeat(np.arange(len(parts)), [len(p["action"]) for p in parts])
    if path is not None:  # written whole, then renamed: concurrent runs never read half an entry
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, _episode=episode, **arrays)
        os.replace(tmp, path)
    return arrays, episode


def _rerun_from(metas: Sequence[dict[str, Any]]) -> list[int | None]:
    """For each bag, how many of its episodes stand when a later session of the same online run resumed
    from a checkpoint and reran the rest (None: all of them). An online run (``train-rainbow --record-bag``)
    writes one bag per session, ``first_episode`` in its metadata; a killed session's bag ends mid-file,
    and its episodes after the next session's first one were trained on again by that session."""
    rerun: list[int | None] = []
    for meta in metas:
        first = meta.get("first_episode") if meta.get("part") == "online" else None
        later = [m["first_episode"] for m in metas if first is not None and m.get("part") == "online"
                 and m.get("command") == meta.get("command") and m.get("first_episode", 0) > first]
        rerun.append(min(later) - first if later else None)
    return rerun


def bag_transitions(bags: Sequence[Path], n: int, horizons: Sequence[int], fraction: float,
                    rng: np.random.Generator, cache: Path | None = None, share_over: str = "episodes",
                    ) -> tuple[dict[str, np.ndarray], SimConfig, int]:
    """The transitions of the chosen share of the bags' finished episodes, their simulator settings
    (one for all bags) and the number of episodes they come from. The share is drawn over the episodes of
    all bags together (``share_over="episodes"``: every transition of the chosen episodes) or over all their
    transitions (``"transitions"``: that share of the rows, from any episode; the n-step returns and futures
    were computed on whole episodes before the draw); ``cache`` (a directory) keeps each bag's transitions
    for the next run on the same bags."""
    if share_over not in SHARE_OVER:
        raise ValueError(f"--share-over must be one of {', '.join(SHARE_OVER)}, got {share_over!r}")
    config, metas = None, [read_metadata(bag) for bag in bags]
    for bag, meta in zip(bags, metas):
        if "sim_config" not in meta:
            raise OfflineDataError(f"{bag}: no sim_config in its metadata: the simulator settings its rewards are "
                                   "recomputed under (written by snce-nav collect, evaluate --record and recorder_node)")
        if (recorded_noise(meta) or 0) > 0:
            raise OfflineDataError(f"{bag}: recorded with exploration noise {recorded_noise(meta):g}: its executed "
                                   "commands are not among the 81 actions Rainbow learns (record without noise)")
        bag_config = train_config(SimConfig.from_dict(meta["sim_config"]))
        if config is not None and bag_config != config:
            raise OfflineDataError(f"{bag}: other simulator settings than {bags[0]}")
        config = bag_config
    per_bag, offset = [], 0
    for bag, rerun in zip(bags, _rerun_from(metas)):
        arrays, episode = _bag_arrays(bag, config, n, horizons, cache, cut=rerun is not None)
        count = int(episode[-1]) + 1 if len(episode) else 0
        if rerun is not None and count > rerun:  # the resumed session's copies of these episodes are kept
            keep_rows = episode < rerun
            arrays, episode, count = {k: v[keep_rows] for k, v in arrays.items()}, episode[keep_rows], rerun
        per_bag.append((arrays, episode + offset))
        offset += count
    if offset == 0:
        raise OfflineDataError(f"{bags[0]}: no finished episodes")
    per_bag = [(arrays, episode) for arrays, episode in per_bag if arrays]
    if share_over == "transitions":
        rows = sum(len(episode) for _, episode in per_bag)
        chosen = np.zeros(rows, bool)
        chosen[rng.permutation(rows)[:max(1, int(round(fraction * rows)))]] = True
        masks, start = [], 0
        for arrays, episode in per_bag:
            masks.append((arrays, chosen[start:start + len(episode)]))
            start += len(episode)
        used = len(np.unique(np.concatenate([episode[m] for (_, episode), (_, m) in zip(per_bag, masks)])))
    else:
        used = max(1, int(round(fraction * offset)))
        chosen = np.zeros(offset, bool)
        chosen[rng.permutation(offset)[:used]] = True
        # transitions stay grouped by episode in the bags' order, as if the chosen episodes were read one by one
        masks = [(arrays, chosen[episode]) for arrays, episode in per_bag]
    keys = masks[0][0].keys()
    return {k: np.concatenate([a[k][m] for a, m in masks]) for k in keys}, config, used


def train_offline(args: OfflineArgs) -> dict[str, Any]:
    """Train from the bags and return the model card (written to <out>/run.json)."""
    if args.snce not in SNCE_CHOICES:
        raise ValueError(f"--snce must be one of {', '.join(SNCE_CHOICES)}, got {args.snce!r}")
    if not args.data:
        raise ValueError("--data needs at least one bag")
    if not 0 < args.fraction <= 1:
        raise ValueError(f"--fraction must be in (0, 1], got {args.fraction}")
    if args.val_episodes < 1 or args.val_every < 1 or args.updates < 1:
        raise ValueError("--val-episodes, --val-every and --updates must be at least 1 (the agent kept is the "
                         f"candidate chosen on validation), got {args.val_episodes}, {args.val_every}, {args.updates}")
    torch.set_num_threads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    t0 = time.perf_counter()
    base = RainbowArgs()
    transitions, config, episodes = bag_transitions([Path(b) for b in args.data], base.n_step,
                                                    tuple(range(1, base.horizons + 1)), args.fraction,
                                                    np.random.default_rng(args.seed),
                                                    Path(args.cache) if args.cache else None, args.share_over)
    size = len(transitions["action"])
    rargs = dataclasses.replace(base, snce=args.snce, weight=args.weight, seed=args.seed, out=Path(args.out),
                                capacity=size, batch_size=args.batch_size, threads=args.threads,
                                progress=args.progress)
    rargs.out.mkdir(parents=True, exist_ok=True)
    (rargs.out / "candidates").mkdir(exist_ok=True)
    run = Run(rargs, config)
    run.replay.add(transitions)
    # the resume point holds the replay's priorities, not its transitions (the bags give them again), and
    # the offline settings, which must match: the same bags, share, seed and length
    setting = {k: v for k, v in _config_dict(args).items() if k not in OFFLINE_OUTPUT_FIELDS}
    resumed_at = None
    if args.resume and run.state_path.exists():
        run.load(replay_data=False, extra=setting)
        resumed_at = run.updates
        missing = [v["checkpoint"] for v in run.validations if not (rargs.out / v["checkpoint"]).is_file()]
        if missing:
            raise OfflineDataError(f"{run.state_path}: its candidate {rargs.out / missing[0]} is gone; delete "
                                   "state.pt to start the run over")
        if args.progress:
            print(f"resumed {run.state_path} at update {run.updates} of {args.updates}", flush=True)
    val_seeds = phase_seeds(Phase.VAL, args.val_episodes)
    while run.updates < args.updates:
        update_step(run, rargs, run.updates / args.updates)
        if run.updates % args.val_every == 0 or run.updates == args.updates:
            validate(run, config, val_seeds, unit="update")
            if run.updates < args.updates:
                run.save(replay_data=False, extra=setting)
    chosen = choose_candidate(run.validations)
    model = RainbowNetwork()
    model.load_state_dict(torch.load(rargs.out / chosen["checkpoint"], map_location="cpu", weights_only=True))
    torch.save(model.state_dict(), rargs.out / "model.pt")
    metrics = {}
    if args.test_episodes:
        metrics[f"test_{args.test_episodes}"] = evaluate_network(model, config, phase_seeds(Phase.TEST,
                                                                                            args.test_episodes), "test")
    card = {"name": "rainbow-offline" + ("" if args.snce == "none" else f"-snce-{args.snce}"),
            "config": _config_dict(args),
            "rainbow": args_dict(rargs), "network": dataclasses.asdict(RainbowConfig()),
            "data": {"bags": list(args.data), "episodes": episodes, "transitions": size,
                     "parts": [read_metadata(b).get("part", read_metadata(b).get("checkpoint")) for b in args.data]},
            "selection": f"best validation dense return among candidates every {args.val_every} updates",
            "chosen": chosen, "validation": run.validations, "metrics": metrics, "sim_config": config.to_dict(),
            "wall_s": round(time.perf_counter() - t0, 1)}  # this process's time: after a resume, since the resume
    if resumed_at is not None:
        card["resumed_at_update"] = resumed_at
    (rargs.out / "run.json").write_text(json.dumps(card, indent=2) + "\n")
    run.state_path.unlink(missing_ok=True)  # the run is complete: run.json stands for it
    return card


def _config_dict(args: OfflineArgs) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(args).items()}


def _run(ns: argparse.Namespace) -> int:
    card = train_offline(OfflineArgs(**flag_values(OfflineArgs, ns)))
    print(json.dumps({"out": card["config"]["out"], "chosen": card["chosen"]["checkpoint"], "data": card["data"],
                      **card["metrics"]}, indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `train-rainbow-offline` subcommand (its options are the fields of ``OfflineArgs``)."""
    parser = subparsers.add_parser("train-rainbow-offline", help="train Rainbow from bags (offline RL)",
                                   description=__doc__.split("\n\n")[0])
    add_flags(parser, OfflineArgs)
    parser.set_defaults(func=_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from snce_nav.flags import run_command

    return run_command(register, "train-rainbow-offline", "python -m snce_nav.rl.offline", argv)


if __name__ == "__main__":
    sys.exit(main())
