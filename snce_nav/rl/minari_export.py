"""`snce-nav export-minari BAG OUT`: a demonstration or offline-RL bag as a Minari dataset (Farama's format).

Each episode of the bag becomes one Minari episode: observations (T+1, 9 + 5N) in ``CrowdNavEnv``'s layout
(robot [px, py, vx, vy, r, gx, gy, v_pref, theta], then each human [px, py, vx, vy, r]), the executed
actions (T, 2), and the rewards, terminations (success, collision) and truncations (timeout) recomputed
with the simulator's own step rules (``rules.step_outcome``) from the recorded states and actions, under the
bag's simulator settings (its metadata) and the chosen reward (CrowdNav's or the dense one). A step whose
recomputed outcome disagrees with the bag's (another simulator, a damaged bag) is an error naming the
episode. The dataset is written under OUT (``OUT/<dataset_id>/data``); load it with
``MINARI_DATASETS_PATH=OUT`` and ``minari.load_dataset(dataset_id)``, or ``minari.MinariDataset(OUT/<id>/data)``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from snce_nav.data import read_bag, read_metadata
from snce_nav.errors import SnceNavError
from snce_nav.sim.config import Reward, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation
from snce_nav.sim.episode import FINISHED, EpisodeRecord, Outcome
from snce_nav.sim.gym_env import CrowdNavEnv, flatten_observation
from snce_nav.sim.rules import step_outcome


class ExportError(SnceNavError):
    """A bag that cannot be exported as it is (names the bag and the episode)."""


def episode_arrays(rec: EpisodeRecord, config: SimConfig) -> dict[str, np.ndarray]:
    """Observations (T+1, 9+5N), actions (T, 2), rewards, terminations, truncations (T,) of one record."""
    T, N = rec.steps, rec.human_paths.shape[1]
    if rec.actions is None or rec.robot_vel is None or rec.human_vel is None:
        raise ExportError(f"episode seed={rec.seed}: the bag lacks actions or velocities")
    obs = CrowdObservation(
        robot_pos=rec.robot_path, robot_vel=rec.robot_vel, robot_theta=rec.robot_theta,
        robot_goal=np.broadcast_to(rec.robot_goal, (T + 1, 2)), robot_radius=np.full(T + 1, rec.robot_radius),
        robot_v_pref=np.full(T + 1, rec.v_pref), human_pos=rec.human_paths, human_vel=rec.human_vel,
        human_radius=np.broadcast_to(rec.human_radius, (T + 1, N)), human_mask=np.ones((T + 1, N), bool),
        time=np.arange(T + 1) * config.dt, active=np.ones(T + 1, bool))
    observations = np.stack([flatten_observation(obs, t) for t in range(T + 1)])
    reward, outcome, _ = step_outcome(
        config, obs.time[:T], obs.robot_pos[:T], obs.robot_goal[:T], obs.robot_theta[:T], obs.robot_radius[:T],
        rec.actions, obs.human_pos[:T], obs.human_vel[:T], obs.human_radius[:T])
    expected = np.full(T, int(Outcome.RUNNING))
    expected[-1] = int(rec.outcome)
    wrong = np.flatnonzero(outcome != expected)
    if len(wrong):
        t = int(wrong[0])
        raise ExportError(f"episode seed={rec.seed}: step {t} replays as {Outcome(int(outcome[t])).label}, the bag "
                          f"says {Outcome(int(expected[t])).label} (other simulator settings than the metadata's?)")
    terminated = np.isin(outcome, (int(Outcome.SUCCESS), int(Outcome.COLLISION)))
    return {"observations": observations, "actions": np.asarray(rec.actions, float), "rewards": reward,
            "terminations": terminated, "truncations": outcome == int(Outcome.TIMEOUT)}


def export_minari(bag: Path | str, out: Path | str, dataset_id: str | None = None,
                  reward: Reward | str = Reward.CROWDNAV) -> dict[str, Any]:
    """Write the bag's finished episodes as the Minari dataset ``dataset_id`` under ``out``; returns a summary."""
    import minari
    from minari.data_collector import EpisodeBuffer

    bag, out = Path(bag), Path(out).resolve()  # minari resolves MINARI_DATASETS_PATH against its own paths
    meta = read_metadata(bag)
    try:
        config = SimConfig.from_dict(meta["sim_config"]) if "sim_config" in meta else SimConfig()
    except SnceNavError as exc:
        raise ExportError(f"{bag}: metadata sim_config: {exc}") from None
    config = dataclasses.replace(config, reward=Reward(reward))
    if config.kinematics.value != "holonomic":
        raise ExportError(f"{bag}: only holonomic bags are exported (this one is {config.kinematics.value})")
    name = re.sub(r"[^A-Za-z0-9_]+", "_", bag.name).strip("_") or "bag"
    dataset_id = dataset_id or f"snce-nav/{name}-v0"
    records = [r for r in read_bag(bag) if r.outcome in FINISHED and r.steps > 0]
    if not records:
        raise ExportError(f"{bag}: no finished episodes to export")
    buffers = []
    for i, rec in enumerate(records):
        a = episode_arrays(rec, config)
        buffers.append(EpisodeBuffer(id=i, seed=int(rec.seed), observations=list(a["observations"]),
                                     actions=list(a["actions"]), rewards=list(a["rewards"]),
                                     terminations=list(a["terminations"]), truncations=list(a["truncations"])))
    env = CrowdNavEnv(config)
    out.mkdir(parents=True, exist_ok=True)
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(out)
    try:
        if (out / dataset_id).exists():
            raise ExportError(f"{out / dataset_id}: exists; remove it or give another --dataset-id")
        minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=env.observation_space, action_space=env.action_space,
            algorithm_name=str(meta.get("policy", "unknown")), author="snce_nav",
            description=f"{bag.name}: {len(records)} crowd-navigation episodes exported by snce-nav export-minari "
                        f"({config.reward.value} reward); bag metadata: {json.dumps(meta)[:2000]}",
            data_format="hdf5")
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return {"dataset_id": dataset_id, "path": str(out / dataset_id), "episodes": len(records),
            "steps": int(sum(r.steps for r in records)), "reward": config.reward.value,
            "load": f"MINARI_DATASETS_PATH={out} python -c \"import minari; minari.load_dataset('{dataset_id}')\""}


def _run(ns: argparse.Namespace) -> int:
    print(json.dumps(export_minari(ns.bag, ns.out, ns.dataset_id, ns.reward), indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `export-minari` subcommand."""
    parser = subparsers.add_parser("export-minari", help="write a bag as a Minari (offline RL) dataset",
                                   description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", type=Path, help="bag directory (snce-nav collect)")
    parser.add_argument("out", type=Path, help="datasets directory to write into (MINARI_DATASETS_PATH)")
    parser.add_argument("--dataset-id", default=None, help="Minari id (default snce-nav/<bag name>-v0)")
    parser.add_argument("--reward", default="crowdnav", choices=[r.value for r in Reward],
                        help="which reward the dataset's rewards are")
    parser.set_defaults(func=_run)
    return parser
