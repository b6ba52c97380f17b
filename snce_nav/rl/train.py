"""`snce-nav train-rainbow`: Rainbow DQN with an optional Social-NCE task, online on the batched simulator.

``train`` reads top to bottom with the whole loop in view (the arguments, the run's state and its
checkpoint, one update and one validation are ``snce_nav.rl.run``'s, shared with the offline trainer):

1. ``parallel_envs`` train episodes run at once (auto-reset with the next train case); every step is one
   vectorised state transform and one forward of the noisy network for all of them (noisy nets explore:
   no epsilon), then one simulator step. The simulator pays the dense reward (``SimConfig.reward``).
2. A finished episode's n-step transitions and its futures go into the prioritized replay
   (``snce_nav.rl.replay``).
3. After each simulator step, ``updates_per_step`` updates (``snce_nav.rl.rainbow.update``) once the replay
   holds ``learn_start`` transitions; the target network copies the online one every ``target_update``.
4. Every ``val_every`` episodes: the greedy network on the validation cases, its weights kept as a
   candidate checkpoint; every ``checkpoint_every`` episodes: the full run state, so a killed run resumes
   from there (episodes in flight are dropped and the count continues from the last checkpoint).
5. At the end, the candidate with the best validation dense return (ties: the later one) is the run's
   model, evaluated once on the test cases; ``run.json`` holds the model card.

The run directory holds ``log.jsonl`` (one line per finished episode: CrowdNav's and the dense return,
outcome; and a line per ``speed`` report with env-steps/s and updates/s), ``state.pt`` (resume),
``candidates/episode_NNNNN.pt`` (weights), ``model.pt`` (the chosen weights) and ``run.json``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numba
import numpy as np
import torch

from snce_nav.data import BagWriter
from snce_nav.flags import add_flags, flag_values
from snce_nav.machine import environment
from snce_nav.policies.rainbow_net import RainbowConfig, RainbowNetwork, world_actions
from snce_nav.policies.rainbow_policy import CHECKPOINT_DIR, SHIPPED
from snce_nav.policies.sarl import observation_state
from snce_nav.rl.replay import episode_transitions
from snce_nav.rl.run import (SUMMARY_KEYS, RainbowArgs, Run, args_dict, choose_candidate, command_line,
                             evaluate_network, say, step_discount, train_config, update_step, validate)
from snce_nav.sim import rules
from snce_nav.sim.config import Phase, Reward, SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import EpisodeRecord, Outcome


# ---------------------------------------------------------------------------------------- training
def train(args: RainbowArgs, base_config: SimConfig | None = None) -> dict[str, Any]:
    """Run (or resume) training to ``args.episodes`` episodes; returns the model card (run.json)."""
    args = args.resolved()
    config = train_config(base_config)
    torch.set_num_threads(args.threads)
    # the Social-NCE kernel's threads (numba's thread count) as many as torch's: more threads than the run's
    # cores contend for them (numba's spinning pool, before the kernel ran on a thread pool, cost 10x); the
    # kernel's result does not depend on its thread count
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "candidates").mkdir(exist_ok=True)
    run = Run(args, config)
    log_path = args.out / "log.jsonl"
    if args.resume and run.state_path.exists():
        run.load()
        if log_path.exists():  # drop the lines of episodes after the checkpoint
            with open(log_path, "r+b") as f:
                f.truncate(run.log_bytes)
        say(args, f"resumed {run.state_path} at episode {run.finished} ({run.updates} updates)")
        card_path = args.out / "run.json"
        if run.finished >= args.episodes and card_path.exists():  # done: its test figures stay as measured
            return json.loads(card_path.read_text())
    elif log_path.exists():
        log_path.unlink()
    gamma = step_discount(config)
    val_seeds = phase_seeds(Phase.VAL, args.val_episodes)
    first_seed = phase_seeds(Phase.TRAIN, 1)[0]
    N, T_max, H = config.human_num, config.max_steps, args.horizons
    P = min(args.parallel_envs, args.episodes - run.finished)
    log = open(log_path, "a", buffering=1)  # line-buffered: the log is readable while the run goes
    writer = None
    if args.record_bag is not None and run.finished < args.episodes:
        writer = BagWriter(Path(args.record_bag) / f"from_episode_{run.finished:05d}", {
            "generator": "snce-nav train-rainbow", "part": "online", "command": command_line(args),
            "first_episode": run.finished + 1, "sim_config": config.to_dict()})
        writer.open()
    t0 = time.perf_counter()
    steps0, updates0, last_report = run.env_steps, run.updates, t0
    wall = {"collect_s": 0.0, "update_s": 0.0, "validate_s": 0.0, "checkpoint_s": 0.0}
    try:
        if P > 0:
            sim = CrowdSim(config)
            started = run.finished + P
            obs = sim.reset([first_seed + run.finished + i for i in range(P)])
            traj = {"state": np.zeros((P, T_max + 1, N, 13), np.float32), "mask": np.zeros((P, T_max + 1, N), bool),
                    "action": np.zeros((P, T_max), np.int64), "reward": np.zeros((P, T_max)),
                    "crowdnav": np.zeros((P, T_max)), "robot": np.zeros((P, T_max + 1, 2)),
                    "humans": np.zeros((P, T_max + 1, N, 2)), "robot_vel": np.zeros((P, T_max + 1, 2)),
                    "human_vel": np.zeros((P, T_max + 1, N, 2)), "command": np.zeros((P, T_max, 2)),
                    "d_min": np.zeros((P, T_max))}
            crowdnav_config = dataclasses.replace(config, reward=Reward.CROWDNAV)
            while run.finished < args.episodes:
                tc = time.perf_counter()
                active = np.flatnonzero(obs.active)
                k = sim.steps[active]
                state, mask = observation_state(obs)
                traj["state"][active, k], traj["mask"][active, k] = state[active], mask[active]
                traj["robot"][active, k], traj["humans"][active, k] = obs.robot_pos[active], obs.human_pos[active]
                traj["robot_vel"][active, k], traj["human_vel"][active, k] = obs.robot_vel[active], obs.human_vel[active]
                run.online.reset_noise(run.generator)
                with torch.no_grad():
                    q = run.online.q_values(torch.from_numpy(state[active]), torch.from_numpy(mask[active]))
                choice = q.argmax(1).numpy()
                actions = np.zeros((P, 2))
                actions[active] = world_actions(choice, obs.robot_pos[active], obs.robot_goal[active],
                                                obs.robot_v_pref[active])
                obs, info = sim.step(actions)
                traj["action"][active, k], traj["command"][active, k] = choice, actions[active]
                traj["reward"][active, k], traj["d_min"][active, k] = info.reward[active], info.d_min[active]
                traj["crowdnav"][active, k] = rules.crowdnav_reward(crowdnav_config, info.d_min[active],
                                                                    info.outcome[active])
                run.env_steps += len(active)
                wall["collect_s"] += time.perf_counter() - tc
                for b in np.flatnonzero(info.stepped & info.done):
                    T, outcome = int(sim.steps[b]), Outcome(int(sim.outcome[b]))
                    s_T, m_T = observation_state(obs.select(np.array([b])))
                    traj["state"][b, T], traj["mask"][b, T] = s_T[0], m_T[0]
                    traj["robot"][b, T], traj["humans"][b, T] = obs.robot_pos[b], obs.human_pos[b]
                    traj["robot_vel"][b, T], traj["human_vel"][b, T] = obs.robot_vel[b], obs.human_vel[b]
                    run.replay.add(episode_transitions(
                        traj["state"][b, :T + 1], traj["mask"][b, :T + 1], traj["action"][b, :T],
                        traj["reward"][b, :T], traj["robot"][b, :T + 1], traj["humans"][b, :T + 1],
                        sim.robot_goal[b], outcome in (Outcome.SUCCESS, Outcome.COLLISION), args.n_step, gamma,
                        tuple(range(1, H + 1))))
                    discount = gamma ** np.arange(T)
                    run.finished += 1
                    line = {"episode": run.finished, "seed": int(sim.seeds[b]), "outcome": outcome.label,
                            "steps": T, "return": float(traj["crowdnav"][b, :T] @ discount),
                            "dense_return": float(traj["reward"][b, :T] @ discount), "updates": run.updates}
                    log.write(json.dumps(line) + "\n")
                    if writer is not None:
                        writer.write_record(_episode_record(traj, b, T, sim, outcome, line["return"], config.dt))
                    if started < args.episodes:
                        sim.reset_episodes([b], [first_seed + started])
                        started += 1
                    if run.finished % args.val_every == 0 or run.finished == args.episodes:
                        tv = time.perf_counter()
                        validate(run, config, val_seeds)
                        wall["validate_s"] += time.perf_counter() - tv
                    if run.finished % args.checkpoint_every == 0 or run.finished == args.episodes:
                        tk = time.perf_counter()
                        log.flush()
                        run.log_bytes = log.tell()
                        run.save()
                        wall["checkpoint_s"] += time.perf_counter() - tk
                    if run.finished % 100 == 0:
                        now = time.perf_counter()
                        speed = {"type": "speed", "episode": run.finished,
                                 "env_steps_per_s": (run.env_steps - steps0) / (now - last_report),
                                 "updates_per_s": (run.updates - updates0) / (now - last_report),
                                 "replay": len(run.replay)}
                        log.write(json.dumps(speed) + "\n")
                        steps0, updates0, last_report = run.env_steps, run.updates, now
                        recent = _recent(log_path, log)
                        say(args, f"episode {run.finished}: {speed['env_steps_per_s']:.0f} env-steps/s, "
                                   f"{speed['updates_per_s']:.1f} updates/s, last 100: success "
                                   f"{recent['success']:.2f}, return {recent['return']:.3f}, dense "
                                   f"{recent['dense_return']:.3f}")
                    if run.finished >= args.episodes:
                        break
                if info.done.any():
                    obs = sim.observe()
                tu = time.perf_counter()
                if len(run.replay) >= max(args.learn_start, args.batch_size):
                    for _ in range(args.updates_per_step):
                        update_step(run, args, run.finished / args.episodes)
                wall["update_s"] += time.perf_counter() - tu
    finally:
        log.close()
        if writer is not None:
            writer.close()
    elapsed = time.perf_counter() - t0
    return _finish(run, config, elapsed, wall)


def _episode_record(traj: dict[str, np.ndarray], b: int, T: int, sim: CrowdSim, outcome: Outcome, ret: float,
                    dt: float) -> EpisodeRecord:
    """The finished episode in slot ``b`` (T steps) as the record a bag stores."""
    return EpisodeRecord(
        seed=int(sim.seeds[b]), outcome=outcome, time=float(sim.time[b]), ret=ret,
        robot_path=traj["robot"][b, :T + 1].copy(), human_paths=traj["humans"][b, :T + 1].copy(),
        human_goals=sim.human_goal[b].copy(), robot_goal=sim.robot_goal[b].copy(),
        robot_radius=float(sim.robot_radius[b]), human_radius=sim.human_radius[b].copy(), dt=dt,
        v_pref=float(sim.robot_v_pref[b]), robot_vel=traj["robot_vel"][b, :T + 1].copy(),
        robot_theta=np.full(T + 1, sim.robot_theta[b]), human_vel=traj["human_vel"][b, :T + 1].copy(),
        actions=traj["command"][b, :T].copy(), d_min=traj["d_min"][b, :T].copy(), phase="train")


def _recent(log_path: Path, log) -> dict[str, float]:
    """Means over the last 100 logged episodes."""
    log.flush()
    lines = [json.loads(x) for x in log_path.read_text().splitlines()[-102:]]
    eps = [x for x in lines if "outcome" in x][-100:]
    return {"success": float(np.mean([e["outcome"] == "success" for e in eps])),
            "return": float(np.mean([e["return"] for e in eps])),
            "dense_return": float(np.mean([e["dense_return"] for e in eps]))}


def _finish(run: Run, config: SimConfig, elapsed: float, wall: dict[str, float]) -> dict[str, Any]:
    """Choose the model by the validation rule, evaluate it once on test, write model.pt and run.json."""
    args = run.args
    chosen = choose_candidate(run.validations)
    model = RainbowNetwork()
    model.load_state_dict(torch.load(args.out / chosen["checkpoint"], map_location="cpu", weights_only=True))
    torch.save(model.state_dict(), args.out / "model.pt")
    metrics: dict[str, Any] = {}
    if args.test_episodes:
        metrics[f"test_{args.test_episodes}"] = evaluate_network(
            model, config, phase_seeds(Phase.TEST, args.test_episodes), phase="test")
    card = {
        "name": "rainbow" if args.snce == "none" else f"rainbow-snce-{args.snce}",
        "description": ("Rainbow DQN (double Q, dueling, noisy nets, prioritized replay, n-step, C51 over the 81 "
                        "holonomic actions) on SARL's interaction and pooling modules"
                        + ("" if args.snce == "none" else f", Social-NCE ({args.snce} negatives, "
                           f"lambda {args.weight}, tau {args.temperature})") + "; snce_nav/rl/rainbow.py"),
        "command": command_line(args),
        "selection": "best validation dense return among the candidates kept every "
                     f"{args.val_every} episodes (the later on a tie); fixed before training",
        "chosen": chosen,
        "config": args_dict(args),
        "network": dataclasses.asdict(RainbowConfig()),
        "sim_config": config.to_dict(),
        "data": {"phase": "train", "seeds": [phase_seeds(Phase.TRAIN, 1)[0],
                                             phase_seeds(Phase.TRAIN, 1)[0] + args.episodes - 1],
                 "episodes": run.finished, "env_steps": run.env_steps, "updates": run.updates},
        "validation": run.validations,
        "metrics": metrics,
        "speed": {"session_s": round(elapsed, 1), **{k: round(v, 1) for k, v in wall.items()}},
        "environment": environment(args.threads),
    }
    (args.out / "run.json").write_text(json.dumps(card, indent=2) + "\n")
    return card


def ship(card: dict[str, Any], name: str, dest: Path = CHECKPOINT_DIR) -> Path:
    """Copy a finished run's chosen weights to ``dest/<name>.pt`` and its model card to ``<name>.json``."""
    if name not in SHIPPED:
        raise ValueError(f"--ship-as must be one of {', '.join(SHIPPED)}, got {name!r}")
    out = Path(card["config"]["out"])
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(out / "model.pt", dest / SHIPPED[name])
    shipped = {"name": name, "checkpoint": SHIPPED[name], **{k: v for k, v in card.items() if k != "name"},
               "produced_by": card["command"] + f" --ship-as {name}"}
    path = (dest / SHIPPED[name]).with_suffix(".json")
    path.write_text(json.dumps(shipped, indent=2) + "\n")
    return path


# ---------------------------------------------------------------------------------------- command line
def _run(ns: argparse.Namespace) -> int:
    from snce_nav.flags import sim_config_from_args

    args = RainbowArgs(**flag_values(RainbowArgs, ns))
    if args.ship_as is not None and args.ship_as not in SHIPPED:
        raise ValueError(f"--ship-as must be one of {', '.join(SHIPPED)}, got {args.ship_as!r}")
    card = train(args, sim_config_from_args(ns))
    if args.ship_as is not None:
        print(f"shipped {ship(card, args.ship_as)}")
    print(json.dumps({"out": card["config"]["out"], "chosen": card["chosen"]["checkpoint"],
                      "speed": card["speed"],
                      **{k: {m: v[m] for m in SUMMARY_KEYS} for k, v in card["metrics"].items()}}, indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `train-rainbow` subcommand (its options are the fields of ``RainbowArgs``)."""
    parser = subparsers.add_parser("train-rainbow", help="train Rainbow DQN (optionally with Social-NCE) online",
                                   description=__doc__.split("\n\n")[0])
    add_flags(parser, RainbowArgs)
    from snce_nav.flags import add_sim_arguments

    add_sim_arguments(parser)
    parser.set_defaults(func=_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from snce_nav.flags import run_command

    return run_command(register, "train-rainbow", "python -m snce_nav.rl.train", argv)


if __name__ == "__main__":
    sys.exit(main())
