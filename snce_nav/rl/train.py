"""`snce-nav train-rainbow`: Rainbow DQN with an optional Social-NCE task, online on the batched simulator.

Reads top to bottom: the arguments, the run's state (networks, optimizer, replay, counters) and its
checkpoint, validation, then ``train`` with the whole loop in view:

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
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numba
import numpy as np
import torch

from snce_nav.data import BagWriter
from snce_nav.eval.metrics import summarize
from snce_nav.eval.runner import run_episodes
from snce_nav.flags import add_flags, flag, flag_name, flag_values
from snce_nav.machine import environment
from snce_nav.policies.rainbow_policy import CHECKPOINT_DIR, SHIPPED, RainbowPolicy
from snce_nav.policies.sarl import observation_state
from snce_nav.rl.rainbow import RainbowConfig, RainbowNetwork, TrainingError, update, world_actions
from snce_nav.rl.replay import PrioritizedReplay, episode_transitions
from snce_nav.sim import rules
from snce_nav.sim.config import Phase, Reward, SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.snce import Sampling, SocialNCE, SocialNCEConfig

SNCE_CHOICES = ("none", "random", "social")
SUMMARY_KEYS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "reward_mean", "dense_reward_mean",
                "discomfort_frequency")


@dataclass
class RainbowArgs:
    """Every setting of a Rainbow run; docs/rainbow.md gives the reason for each default."""

    snce: str = flag("none", "Social-NCE auxiliary task: none | random (negatives around the robot) | social")
    seed: int = flag(0, "seed of torch (weights, noise, batches) and of the sampling")
    episodes: int = flag(5000, "training episodes (train cases from seed 2000)")
    out: Path | None = flag(None, "run directory (default runs/rainbow/<snce>_s<seed>)")
    parallel_envs: int = flag(32, "episodes simulated at once")
    n_step: int = flag(3, "n of the n-step returns")
    lr: float = flag(5e-4, "Adam's learning rate")
    adam_eps: float = flag(1.5e-4, "Adam's epsilon (Rainbow's)")
    batch_size: int = flag(128, "transitions per update")
    updates_per_step: int = flag(1, "updates after each simulator step (of parallel_envs transitions)")
    learn_start: int = flag(2000, "transitions in the replay before the first update")
    target_update: int = flag(250, "updates between copies of the online network into the target network")
    capacity: int = flag(100_000, "replay capacity (transitions)")
    priority_omega: float = flag(0.5, "priority exponent omega")
    priority_beta: float = flag(0.4, "importance-sampling exponent at the start, annealed to 1 at the end")
    weight: float = flag(1.0, "lambda, weight of the Social-NCE loss")
    temperature: float = flag(0.2, "tau of Social-NCE")
    horizons: int = flag(4, "Social-NCE horizons 1..H steps")
    val_every: int = flag(500, "episodes between validations (each keeps a candidate checkpoint)")
    val_episodes: int = flag(100, "validation cases (val seeds 0..)")
    checkpoint_every: int = flag(250, "episodes between full checkpoints (resume points)")
    test_episodes: int = flag(500, "test cases on which the chosen model is evaluated once (0: skip)")
    threads: int = flag(1, "torch threads")
    resume: bool = flag(True, "continue from the run directory's state.pt when there is one")
    record_bag: str | None = flag(None, "also write every training episode to a bag in this directory, one bag per "
                                        "session (from_episode_NNNNN): an offline dataset's online part")
    ship_as: str | None = flag(None, "after the run: copy its chosen weights and model card to "
                                     "snce_nav/checkpoints/<name>.pt/.json (rainbow, rainbow-snce)")
    progress: bool = flag(True, "print a progress line every 100 episodes")

    def resolved(self) -> "RainbowArgs":
        if self.snce not in SNCE_CHOICES:
            raise ValueError(f"--snce must be one of {', '.join(SNCE_CHOICES)}, got {self.snce!r}")
        for name in ("episodes", "parallel_envs", "n_step", "batch_size", "target_update", "capacity", "val_every",
                     "val_episodes", "checkpoint_every", "threads", "horizons"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag_name(name)} must be >= 1, got {getattr(self, name)}")
        for name in ("updates_per_step", "learn_start", "test_episodes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{flag_name(name)} must be >= 0, got {getattr(self, name)}")
        out = self.out if self.out is not None else Path("runs/rainbow") / f"{self.snce}_s{self.seed}"
        return dataclasses.replace(self, out=Path(out))


OUTPUT_FIELDS = ("out", "resume", "progress", "threads", "ship_as", "record_bag")  # where and how visibly, not what is trained


def command_line(args: RainbowArgs) -> str:
    """The `snce-nav train-rainbow` command that trains ``args`` (non-default settings only)."""
    parts = ["snce-nav", "train-rainbow"]
    for f in dataclasses.fields(RainbowArgs):
        value = getattr(args, f.name)
        if f.name in OUTPUT_FIELDS or (value == f.default and f.name not in ("snce", "seed", "episodes")):
            continue
        parts.append(f"{flag_name(f.name)} {value}")
    return " ".join(parts)


def train_config(base: SimConfig | None = None) -> SimConfig:
    """The simulator of training: the given settings with the dense reward."""
    return dataclasses.replace(base or SimConfig(), reward=Reward.DENSE)


def step_discount(config: SimConfig) -> float:
    """The per-step discount gamma^(dt v_pref), the same as CrowdNav's reported return."""
    return float(config.gamma ** (config.dt * config.robot_v_pref))


# ---------------------------------------------------------------------------------------- run state
class Run:
    """Networks, optimizer, replay and counters of one run, and their checkpoint (``state.pt``)."""

    def __init__(self, args: RainbowArgs, config: SimConfig) -> None:
        self.args, self.config = args, config
        torch.manual_seed(args.seed)
        self.online = RainbowNetwork(RainbowConfig())
        self.target = RainbowNetwork(RainbowConfig())
        self.target.load_state_dict(self.online.state_dict())
        self.snce = None
        if args.snce != "none":
            self.snce = SocialNCE(self.online.config.feature_dim, SocialNCEConfig(
                sampling=Sampling.SOCIAL if args.snce == "social" else Sampling.RANDOM,
                horizons=tuple(range(1, args.horizons + 1)), temperature=args.temperature))
        params = list(self.online.parameters()) + (list(self.snce.parameters()) if self.snce is not None else [])
        self.optimizer = torch.optim.Adam(params, lr=args.lr, eps=args.adam_eps, fused=True)  # one kernel
        self.replay = PrioritizedReplay(args.capacity, config.human_num, args.horizons, args.priority_omega)
        self.generator = torch.Generator().manual_seed(args.seed)
        self.rng = np.random.default_rng(args.seed)
        self.finished = 0  # episodes finished and logged
        self.updates = 0
        self.env_steps = 0
        self.validations: list[dict[str, Any]] = []
        self.log_bytes = 0  # length of log.jsonl at the checkpoint

    @property
    def state_path(self) -> Path:
        return self.args.out / "state.pt"

    def save(self, replay_data: bool = True, extra: dict[str, Any] | None = None) -> None:
        """Write the resume point atomically (a kill while writing leaves the previous one). Without
        ``replay_data`` the replay's transitions are left out (offline runs rebuild them from the bags) but
        not its priorities; ``extra`` settings are stored, and ``load`` requires them equal."""
        state = {"online": self.online.state_dict(), "target": self.target.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "replay": self.replay.state_dict(data=replay_data),
                 "extra": extra or {},
                 "snce": self.snce.state_dict() if self.snce is not None else {},
                 "generator": self.generator.get_state(), "rng": self.rng.bit_generator.state,
                 "counters": {"finished": self.finished, "updates": self.updates, "env_steps": self.env_steps,
                              "log_bytes": self.log_bytes},
                 "validations": self.validations, "args": _args_dict(self.args),
                 "sim_config": self.config.to_dict()}
        tmp = self.state_path.with_suffix(".tmp")
        torch.save(state, tmp)
        os.replace(tmp, self.state_path)

    def load(self, replay_data: bool = True, extra: dict[str, Any] | None = None) -> None:
        """Continue from ``state.pt``; a file of another run (other settings) is an error naming it. Without
        ``replay_data`` the replay must already hold the run's transitions (``save``'s)."""
        path = self.state_path
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise TrainingError(f"{path}: cannot be read as a run state ({exc.__class__.__name__}: {exc})") from None
        saved = state.get("args", {}) if isinstance(state, dict) else {}
        mine = _args_dict(self.args)
        differ = sorted(k for k in mine if k not in ("episodes", *OUTPUT_FIELDS) and saved.get(k) != mine[k])
        if not differ and state.get("sim_config") != self.config.to_dict():
            differ = ["sim_config"]
            saved, mine = {"sim_config": state.get("sim_config")}, {"sim_config": self.config.to_dict()}
        if not differ and (extra or {}) != state.get("extra", {}):
            saved, mine = state.get("extra", {}), extra or {}
            differ = [next(k for k in sorted(set(saved) | set(mine)) if saved.get(k) != mine.get(k))]
        if differ:
            raise TrainingError(f"{path}: a run with other settings ({differ[0]}: {saved.get(differ[0])!r} there, "
                                f"{mine.get(differ[0])!r} here); use another --out or the same settings")
        try:
            self.online.load_state_dict(state["online"])
            self.target.load_state_dict(state["target"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.replay.load_state_dict(state["replay"], data=replay_data)
            if self.snce is not None:
                self.snce.load_state_dict(state["snce"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise TrainingError(f"{path}: does not fit this run ({' '.join(str(exc).split())[:200]})") from None
        self.generator.set_state(state["generator"])
        self.rng.bit_generator.state = state["rng"]
        c = state["counters"]
        self.finished, self.updates, self.env_steps, self.log_bytes = (
            int(c["finished"]), int(c["updates"]), int(c["env_steps"]), int(c["log_bytes"]))
        self.validations = list(state["validations"])


def _args_dict(args: RainbowArgs) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(args).items()}


# ---------------------------------------------------------------------------------------- evaluation
def evaluate_network(model: RainbowNetwork, config: SimConfig, seeds: Sequence[int], phase: str,
                     name: str = "rainbow") -> dict[str, Any]:
    """Greedy episodes (mean weights) on CrowdNav's reward, with the dense return reported alongside."""
    eval_config = dataclasses.replace(config, reward=Reward.CROWDNAV)
    was_training = model.training
    records = run_episodes(RainbowPolicy(model, name=name), eval_config, seeds, phase=phase)
    model.train(was_training)
    summary = summarize(records, discomfort_dist=config.discomfort_dist, dense_alpha=config.dense_alpha,
                        gamma=config.gamma)
    summary.pop("per_episode")
    return summary


def choose_candidate(validations: list[dict[str, Any]]) -> dict[str, Any]:
    """The rule fixed in advance: the best validation dense return, the later candidate on a tie."""
    return max(reversed(validations), key=lambda v: v["dense_reward_mean"])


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
        _say(args, f"resumed {run.state_path} at episode {run.finished} ({run.updates} updates)")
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
                        _validate(run, config, val_seeds)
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
                        _say(args, f"episode {run.finished}: {speed['env_steps_per_s']:.0f} env-steps/s, "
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
                        _update(run, args, run.finished / args.episodes)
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


def _update(run: Run, args: RainbowArgs, progress: float) -> None:
    """One update; ``progress`` in [0, 1] (the run's fraction done) anneals the importance exponent beta."""
    beta = args.priority_beta + (1.0 - args.priority_beta) * min(1.0, progress)
    slots, batch, weights = run.replay.sample(args.batch_size, beta, run.rng)
    result = update(run.online, run.target, run.snce, args.weight, run.optimizer, batch, weights,
                    step=run.updates + 1, generator=run.generator)
    run.replay.update_priorities(slots, result.priorities.numpy())
    run.updates += 1
    if run.updates % args.target_update == 0:
        run.target.load_state_dict(run.online.state_dict())


def _validate(run: Run, config: SimConfig, seeds: Sequence[int], unit: str = "episode") -> None:
    """The greedy network on the validation cases, kept as a candidate named by the run's episodes (online)
    or updates (offline, ``unit="update"``)."""
    count = run.finished if unit == "episode" else run.updates
    summary = evaluate_network(run.online, config, seeds, phase="val")
    path = run.args.out / "candidates" / f"{unit}_{count:05d}.pt"
    torch.save(run.online.state_dict(), path)
    entry = {unit: count, "updates": run.updates, "checkpoint": str(path.relative_to(run.args.out)),
             **{k: summary[k] for k in SUMMARY_KEYS}}
    run.validations = [v for v in run.validations if v.get(unit) != count] + [entry]
    _say(run.args, f"val @ {unit} {count}: success {entry['success_rate']:.2f} collision "
                   f"{entry['collision_rate']:.2f} return {entry['reward_mean']:.3f} dense {entry['dense_reward_mean']:.3f}")


def _recent(log_path: Path, log) -> dict[str, float]:
    """Means over the last 100 logged episodes."""
    log.flush()
    lines = [json.loads(x) for x in log_path.read_text().splitlines()[-102:]]
    eps = [x for x in lines if "outcome" in x][-100:]
    return {"success": float(np.mean([e["outcome"] == "success" for e in eps])),
            "return": float(np.mean([e["return"] for e in eps])),
            "dense_return": float(np.mean([e["dense_return"] for e in eps]))}


def _say(args: RainbowArgs, text: str) -> None:
    if args.progress:
        print(text, flush=True)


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
        "config": _args_dict(args),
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
    from snce_nav.cli.main import sim_config_from_args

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
    from snce_nav.cli.main import add_sim_arguments

    add_sim_arguments(parser)
    parser.set_defaults(func=_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m snce_nav.rl.train")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    ns = parser.parse_args(["train-rainbow", *(sys.argv[1:] if argv is None else argv)])
    return int(ns.func(ns))


if __name__ == "__main__":
    sys.exit(main())
