"""A Rainbow run's settings, its state (networks, optimizer, replay, counters) and checkpoint, and the steps
that the online (snce_nav/rl/train.py) and offline (snce_nav/rl/offline.py) trainers share: one update,
one validation, the choice of the model among the candidates.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from snce_nav.eval.metrics import summarize
from snce_nav.eval.rollout import run_episodes
from snce_nav.flags import flag, flag_name
from snce_nav.policies.rainbow_net import RainbowConfig, RainbowNetwork
from snce_nav.policies.rainbow_policy import RainbowPolicy
from snce_nav.rl.rainbow import TrainingError, update
from snce_nav.rl.replay import PrioritizedReplay
from snce_nav.sim.config import Reward, SimConfig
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
                 "validations": self.validations, "args": args_dict(self.args),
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
        mine = args_dict(self.args)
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


def args_dict(args: RainbowArgs) -> dict[str, Any]:
    """The settings as JSON values (paths as strings), as the checkpoint and the model card store them."""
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



def update_step(run: Run, args: RainbowArgs, progress: float) -> None:
    """One update; ``progress`` in [0, 1] (the run's fraction done) anneals the importance exponent beta."""
    beta = args.priority_beta + (1.0 - args.priority_beta) * min(1.0, progress)
    slots, batch, weights = run.replay.sample(args.batch_size, beta, run.rng)
    result = update(run.online, run.target, run.snce, args.weight, run.optimizer, batch, weights,
                    step=run.updates + 1, generator=run.generator)
    run.replay.update_priorities(slots, result.priorities.numpy())
    run.updates += 1
    if run.updates % args.target_update == 0:
        run.target.load_state_dict(run.online.state_dict())


def validate(run: Run, config: SimConfig, seeds: Sequence[int], unit: str = "episode") -> None:
    """The greedy network on the validation cases, kept as a candidate named by the run's episodes (online)
    or updates (offline, ``unit="update"``)."""
    count = run.finished if unit == "episode" else run.updates
    summary = evaluate_network(run.online, config, seeds, phase="val")
    path = run.args.out / "candidates" / f"{unit}_{count:05d}.pt"
    torch.save(run.online.state_dict(), path)
    entry = {unit: count, "updates": run.updates, "checkpoint": str(path.relative_to(run.args.out)),
             **{k: summary[k] for k in SUMMARY_KEYS}}
    run.validations = [v for v in run.validations if v.get(unit) != count] + [entry]
    say(run.args, f"val @ {unit} {count}: success {entry['success_rate']:.2f} collision "
                   f"{entry['collision_rate']:.2f} return {entry['reward_mean']:.3f} dense {entry['dense_reward_mean']:.3f}")


def say(args: RainbowArgs, text: str) -> None:
    """Print a progress line unless the run was started with --no-progress."""
    if args.progress:
        print(text, flush=True)
