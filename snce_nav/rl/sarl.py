"""Train the SARL expert as CrowdNav does: imitation warm start on ORCA demonstrations, then value-based RL.

Reads top to bottom: the arguments, the pieces (demonstrations, targets, updates, evaluation), then
``train`` with the whole loop in view (its learning curves are drawn by
``snce_nav.eval.plot.plot_training_curves``). ``snce-nav train-sarl`` runs it (``register`` adds the
subcommand); ``--quick`` trains a toy model in seconds.

CrowdNav's recipe (crowd_nav/train.py, configs/train.config) as followed here:
1. Imitation: ORCA (safety space 0.15) on train cases; of each episode that ends in success or collision,
   every state s_i is stored with its discounted return sum_{t>=i} gamma^((t-i) dt v_pref) r_t; 50 epochs
   of MSE regression, SGD (momentum 0.9, lr 0.01), batch 100.
2. RL: epsilon-greedy lookahead episodes (epsilon 0.5 -> 0.1 over 4,000 episodes); every transition of
   each success or collision episode is stored; the target of s_i is r_i + gamma^(dt v_pref) V_target(s_{i+1})
   (r_i alone at the last step); after each episode SGD steps (momentum 0.9, lr 1e-3) on uniform batches
   of 100 from a 100k memory; the target network copies the model every 50 episodes; the 100 val cases
   are run every 1,000 episodes.
``parallel_envs`` episodes run at once with auto-reset; each finished episode is followed by its own
updates. Two defaults differ from CrowdNav so that training fits an hour on two cores (docs/sarl.md):
20 updates per episode instead of 100, and targets recomputed at every update with the current target
network (``--targets sample``) instead of once when the episode is stored (``--targets push``), which
makes up for the fewer updates. ``--batches-per-episode 100 --targets push`` is CrowdNav's recipe.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from snce_nav.eval.metrics import summarize
from snce_nav.eval.plot import plot_training_curves
from snce_nav.eval.rollout import run_episodes
from snce_nav.flags import add_flags, flag, flag_name, flag_values
from snce_nav.machine import environment
from snce_nav.policies.layers import onednn_available, onednn_linear
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.policies.sarl import (DEFAULT_CHECKPOINT, JOINT_STATE_DIM, UNICYCLE_CHECKPOINT, LookaheadMode,
                                    SarlPolicy, SarlValueNetwork, load_value_network, observation_state)
from snce_nav.rl.buffer import ReplayBuffer
from snce_nav.rl.sarl_step import (discounted_returns, make_step, own_tensors, sampled_targets,  # noqa: F401
                                   target_pass, td_targets)
from snce_nav.sim.config import Kinematics, Phase, SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome


@dataclass
class Args:
    """Every hyper-parameter of the SARL trainer, with CrowdNav's values as defaults unless noted."""

    checkpoint: str = flag(str(DEFAULT_CHECKPOINT), "where the value network's state_dict is written; "
                                                  "the model card goes next to it (.json)")
    plot: str | None = flag(None, "learning-curve PNG (default: next to the checkpoint, <stem>_curve.png)")
    seed: int = flag(0, "seed of torch (initial weights, batches) and of the exploration")
    threads: int = flag(1, "torch threads (the networks are small: 1 is about as fast as 2)")
    # imitation warm start
    il_episodes: int = flag(3000, "ORCA demonstration episodes (train cases from seed 2000)")
    il_epochs: int = flag(50, "imitation epochs over the demonstration states")
    il_lr: float = flag(0.01, "imitation learning rate (SGD, momentum below)")
    orca_safety_space: float = flag(0.15, "safety space of the demonstrating ORCA robot (m)")
    il_checkpoint: str | None = flag(None, "start RL from these imitation weights instead of training them "
                                          "(the demonstrations still fill the memory)")
    save_il: str | None = flag(None, "also write the imitation weights (state_dict) here")
    # reinforcement learning
    rl_episodes: int = flag(10000, "RL episodes (train cases following the demonstration ones)")
    rl_lr: float = flag(1e-3, "RL learning rate")
    optimizer: str = flag("sgd", "sgd | adam (CrowdNav uses SGD; its maintainers found it more stable)")
    momentum: float = flag(0.9, "SGD momentum (imitation and RL)")
    update: str = flag("autograd", "how an SGD update is computed: autograd (torch's backward and optimizer) | "
                                   "fused (a hand-written backward and one flat momentum step, about 1.4x "
                                   "faster; the same gradients to float rounding, not the same bits) | onednn "
                                   "(fused, with oneDNN's large matrix products in the updates, the target "
                                   "passes and the training episodes' lookahead; validation and test use "
                                   "the products of `snce-nav evaluate`, so their figures are the ones it gives)")
    batch_size: int = flag(100, "states per update")
    batches_per_episode: int = flag(20, "updates after each finished RL episode (CrowdNav: 100, 5x the time)")
    targets: str = flag("sample", "when the RL targets r + gamma_bar V_target(s') are computed: sample (at every "
                                 "update, with the current target network) | push (CrowdNav: once, as the "
                                 "episode is stored)")
    capacity: int = flag(100_000, "replay memory capacity (states); shared by imitation and RL")
    epsilon_start: float = flag(0.5, "exploration rate of the first RL episode")
    epsilon_end: float = flag(0.1, "exploration rate after the decay")
    epsilon_decay_episodes: int = flag(4000, "episodes over which epsilon falls linearly")
    target_update_episodes: int = flag(50, "the target network copies the model every this many episodes")
    val_every: int = flag(1000, "run the val cases every this many RL episodes (and at 0 and at the end)")
    val_episodes: int = flag(100, "val cases per validation (seeds 0..)")
    test_episodes: int = flag(500, "test cases of the final evaluation in both lookahead modes (0: skip)")
    parallel_envs: int = flag(50, "RL episodes simulated at once (auto-reset)")
    lookahead: str = flag("oracle", "lookahead mode while training: oracle | constant-velocity")
    kinematics: str = flag("holonomic", "the robot's: holonomic | unicycle (CrowdNav's unicycle actions; the "
                                        "imitation demonstrations stay holonomic ORCA, as in CrowdNav, and the "
                                        "checkpoint default becomes sarl-unicycle.pt)")
    quick: bool = flag(False, "toy sizes for a smoke test (seconds): overrides the sizes above")

    def resolved(self) -> "Args":
        """The arguments with ``quick`` applied and values validated."""
        args = dataclasses.replace(self)
        if args.quick:
            args = dataclasses.replace(
                args, il_episodes=min(args.il_episodes, 40), il_epochs=min(args.il_epochs, 3),
                rl_episodes=min(args.rl_episodes, 20), batches_per_episode=min(args.batches_per_episode, 4),
                epsilon_decay_episodes=min(args.epsilon_decay_episodes, 10),
                target_update_episodes=min(args.target_update_episodes, 5), val_every=min(args.val_every, 10),
                val_episodes=min(args.val_episodes, 8), test_episodes=min(args.test_episodes, 8),
                parallel_envs=min(args.parallel_envs, 8), capacity=min(args.capacity, 5000))
        if args.optimizer not in ("sgd", "adam"):
            raise ValueError(f"--optimizer must be sgd or adam, got {args.optimizer!r}")
        if args.update not in ("autograd", "fused", "onednn"):
            raise ValueError(f"--update must be autograd, fused or onednn, got {args.update!r}")
        if args.update != "autograd" and args.optimizer != "sgd":
            raise ValueError(f"--update {args.update} computes SGD steps only; use --optimizer sgd or --update autograd")
        if args.update == "onednn" and not onednn_available():
            raise ValueError("--update onednn: this torch build has no oneDNN (torch.backends.mkldnn); use fused")
        if args.targets not in ("push", "sample"):
            raise ValueError(f"--targets must be push or sample, got {args.targets!r}")
        LookaheadMode(args.lookahead)
        if Kinematics(args.kinematics) is Kinematics.UNICYCLE and args.checkpoint == str(DEFAULT_CHECKPOINT):
            args = dataclasses.replace(args, checkpoint=str(UNICYCLE_CHECKPOINT))
        for name in ("il_episodes", "rl_episodes", "il_epochs", "batches_per_episode", "val_episodes",
                     "test_episodes"):
            if getattr(args, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
        for name in ("batch_size", "capacity", "parallel_envs", "target_update_episodes", "val_every", "threads",
                     "epsilon_decay_episodes"):
            if getattr(args, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
        return args


OUTPUT_FIELDS = ("checkpoint", "plot", "save_il")  # where results go, not how they are made


def command_line(args: Args, outputs: bool = False) -> str:
    """The `snce-nav train-sarl` command that reproduces ``args``: flags for the non-default values,
    leaving out the output locations unless ``outputs``."""
    parts = ["snce-nav", "train-sarl"]
    for f in dataclasses.fields(Args):
        value, default = getattr(args, f.name), f.default
        if value == default or (f.name in OUTPUT_FIELDS and not outputs):
            continue
        name = flag_name(f.name)
        parts.append(name if isinstance(value, bool) else f"{name} {value}")
    return " ".join(parts)


# ---------------------------------------------------------------------------------------- targets
def gamma_bar(config: SimConfig, v_pref: float | None = None) -> float:
    """One step's discount gamma^(dt v_pref)."""
    return float(config.gamma ** (config.dt * (config.robot_v_pref if v_pref is None else v_pref)))


def new_memory(capacity: int, config: SimConfig) -> ReplayBuffer:
    """Transitions (s, r, s', done) and ``value``: the regression target fixed when the entry was stored
    (imitation: the discounted return; RL with push-time targets: r + gamma_bar V_target(s'))."""
    N = config.human_num
    state, mask = ((N, JOINT_STATE_DIM), torch.float32), ((N,), torch.bool)
    return ReplayBuffer(capacity, {"state": state, "mask": mask, "reward": ((), torch.float32),
                                   "next_state": state, "next_mask": mask, "done": ((), torch.bool),
                                   "value": ((), torch.float32)})


def store_episode(memory: ReplayBuffer, states: np.ndarray, masks: np.ndarray, rewards: np.ndarray,
                  values: torch.Tensor | np.ndarray) -> None:
    """Store the T transitions of one finished episode. states: (T, N, 13), masks: (T, N), rewards, values: (T,).
    The last transition is terminal (its next state is never used, so it repeats the state)."""
    T = len(rewards)
    state, mask = torch.from_numpy(np.ascontiguousarray(states)), torch.from_numpy(np.ascontiguousarray(masks))
    nxt = torch.cat([torch.arange(1, T), torch.tensor([T - 1])])
    done = torch.zeros(T, dtype=torch.bool)
    done[-1] = True
    memory.add(state=state, mask=mask, reward=torch.as_tensor(rewards, dtype=torch.float32), next_state=state[nxt],
               next_mask=mask[nxt], done=done, value=torch.as_tensor(values, dtype=torch.float32))


# ---------------------------------------------------------------------------------------- demonstrations
def collect_orca_demonstrations(config: SimConfig, seeds: Sequence[int], memory: ReplayBuffer,
                                safety_space: float, chunk: int = 500) -> dict[str, Any]:
    """Run ORCA on ``seeds`` (batched) and store the states of its success/collision episodes with their
    discounted returns. Returns counts per outcome and the number of stored states."""
    counts = {"success": 0, "collision": 0, "timeout": 0, "stored_states": 0}
    policy = OrcaPolicy(safety_space=safety_space)
    for start in range(0, len(seeds), chunk):
        part = list(seeds[start:start + chunk])
        sim = CrowdSim(config)
        obs = sim.reset(part)
        policy.reset(config, len(part))
        states, masks, rewards = [], [], []  # per step: (B, N, 13), (B, N), (B,)
        while not sim.done.all():
            state, mask = observation_state(obs)
            states.append(state)
            masks.append(mask)
            obs, info = sim.step(policy.act(obs))
            rewards.append(info.reward)
        for b in range(len(part)):
            T = int(sim.steps[b])
            outcome = Outcome(int(sim.outcome[b]))
            counts[outcome.label] += 1
            if outcome not in (Outcome.SUCCESS, Outcome.COLLISION):
                continue
            r = np.array([rewards[t][b] for t in range(T)])
            store_episode(memory, np.stack([states[t][b] for t in range(T)]), np.stack([masks[t][b] for t in range(T)]),
                          r, discounted_returns(r, gamma_bar(config, sim.robot_v_pref[b])))
            counts["stored_states"] += T
    return counts


# ---------------------------------------------------------------------------------------- evaluation
def evaluate(model: SarlValueNetwork, config: SimConfig, seeds: Sequence[int], mode: LookaheadMode | str,
             batch_size: int = 500, progress: bool = False, phase: str = "test") -> dict[str, Any]:
    """Greedy lookahead episodes on ``seeds``; the `snce-nav evaluate` summary without per-episode rows."""
    policy = SarlPolicy(model, mode=mode, kinematics=config.kinematics)
    records = run_episodes(policy, config, seeds, batch_size=batch_size, phase=phase, progress=progress)
    summary = summarize(records, discomfort_dist=config.discomfort_dist)
    summary.pop("per_episode")
    return summary


def epsilon_at(args: Args, episode: int) -> float:
    """CrowdNav's linear exploration schedule."""
    if episode >= args.epsilon_decay_episodes:
        return args.epsilon_end
    return args.epsilon_start + (args.epsilon_end - args.epsilon_start) * episode / args.epsilon_decay_episodes


# ---------------------------------------------------------------------------------------- training
def train(args: Args, config: SimConfig | None = None, progress: bool = True) -> dict[str, Any]:
    """Imitation, then RL, then the test evaluation; writes the checkpoint, model card and plot.

    Returns the model card (also written as JSON next to the checkpoint).
    """
    args = args.resolved()
    config = dataclasses.replace(config or SimConfig(), kinematics=Kinematics(args.kinematics))
    unicycle = config.kinematics is Kinematics.UNICYCLE
    # CrowdNav's robot takes its kinematics from its policy: the ORCA demonstrator drives a holonomic robot
    il_config = dataclasses.replace(config, kinematics=Kinematics.HOLONOMIC)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    # each phase draws its batches from its own stream, so RL from saved imitation weights (--il-checkpoint)
    # repeats the RL of the full run exactly
    il_batch_rng = torch.Generator().manual_seed(args.seed)
    rl_batch_rng = torch.Generator().manual_seed(args.seed)
    checkpoint = Path(args.checkpoint)
    plot_path = Path(args.plot) if args.plot else checkpoint.with_name(checkpoint.stem + "_curve.png")
    wall: dict[str, float] = {}
    t_start = time.perf_counter()
    gbar = gamma_bar(config)
    model = SarlValueNetwork()
    memory = new_memory(args.capacity, config)
    history: dict[str, Any] = {"il_loss": [], "rl_loss": [], "val": [], "train_episodes": []}
    val_seeds = phase_seeds(Phase.VAL, args.val_episodes)

    # ---- 1. imitation warm start on ORCA demonstrations
    t0 = time.perf_counter()
    il_seeds = phase_seeds(Phase.TRAIN, args.il_episodes)
    demo = collect_orca_demonstrations(il_config, il_seeds, memory, args.orca_safety_space)
    wall["il_collect_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if args.il_checkpoint:
        model = load_value_network(args.il_checkpoint).train()
    else:
        il_step = make_step(model, args.update, "sgd", args.il_lr, args.momentum)
        bar = tqdm(range(args.il_epochs), desc="imitation", unit="epoch", disable=not progress)
        for _ in bar:
            losses = [il_step(batch) for batch in memory.epoch(args.batch_size, il_batch_rng)]
            history["il_loss"].append(float(np.mean(losses)))
            bar.set_postfix(loss=f"{history['il_loss'][-1]:.5f}")
    if args.save_il:
        Path(args.save_il).parent.mkdir(parents=True, exist_ok=True)
        torch.save(own_tensors(model), args.save_il)
    wall["il_train_s"] = time.perf_counter() - t0

    # ---- 2. reinforcement learning, parallel_envs episodes at a time
    t0 = time.perf_counter()
    t_val = 0.0
    rl_step = make_step(model, args.update, args.optimizer, args.rl_lr, args.momentum)
    target_model = copy.deepcopy(model)
    # --update onednn: the target passes and the training episodes' lookahead multiply through oneDNN; the other
    # updates keep F.linear there, so their recipes repeat the bits they were recorded with
    product = onednn_linear if args.update == "onednn" else F.linear
    target_value = target_pass(target_model, args.update)

    def validate(episode: int) -> None:
        nonlocal t_val
        tv = time.perf_counter()
        summary = evaluate(model, config, val_seeds, args.lookahead, batch_size=len(val_seeds), phase="val")
        history["val"].append({"episode": episode, **{k: summary[k] for k in (
            "success_rate", "collision_rate", "timeout_rate", "nav_time", "reward_mean", "discomfort_frequency")}})
        v = history["val"][-1]
        # printed with or without the bars: a long run started with --no-progress still shows its curve
        tqdm.write(f"val @ {episode}: success {v['success_rate']:.2f} collision {v['collision_rate']:.2f} "
                   f"timeout {v['timeout_rate']:.2f} nav_time {v['nav_time'] or float('nan'):.2f} s "
                   f"return {v['reward_mean']:.4f}", file=sys.stdout)
        sys.stdout.flush()
        t_val += time.perf_counter() - tv

    if args.val_episodes:
        validate(0)
    P = min(args.parallel_envs, args.rl_episodes) if args.rl_episodes else 0
    SEED0 = phase_seeds(Phase.TRAIN, 1)[0] + args.il_episodes  # RL cases follow the demonstrations
    N, T_max = config.human_num, config.max_steps
    finished = started = updates = 0
    t_updates = t_collect = 0.0
    collect_steps = 0
    if P:
        sim = CrowdSim(config)
        obs = sim.reset([SEED0 + i for i in range(P)])
        env_epsilon = np.array([epsilon_at(args, i) for i in range(P)])
        started = P
        policy = SarlPolicy(model, mode=args.lookahead, epsilon=env_epsilon, rng=rng, kinematics=config.kinematics,
                            product=product)
        policy.reset(config, P)
        traj_state = np.zeros((P, T_max, N, JOINT_STATE_DIM), dtype=np.float32)
        traj_mask = np.zeros((P, T_max, N), dtype=bool)
        traj_reward = np.zeros((P, T_max))
        bar = tqdm(total=args.rl_episodes, desc="RL", unit="ep", disable=not progress)
        recent_loss: list[float] = []
        while finished < args.rl_episodes:
            tc = time.perf_counter()
            active = np.flatnonzero(obs.active)
            steps = sim.steps.copy()
            state, mask = observation_state(obs, unicycle)
            traj_state[active, steps[active]] = state[active]
            traj_mask[active, steps[active]] = mask[active]
            obs, info = sim.step(policy.act(obs))
            traj_reward[active, steps[active]] = info.reward[active]
            collect_steps += 1
            t_collect += time.perf_counter() - tc
            for b in np.flatnonzero(info.stepped & info.done):
                T, outcome = int(sim.steps[b]), Outcome(int(sim.outcome[b]))
                history["train_episodes"].append({
                    "seed": int(sim.seeds[b]), "outcome": outcome.label, "time": float(sim.time[b]),
                    "epsilon": float(env_epsilon[b]),
                    "return": float(np.sum(traj_reward[b, :T] * gbar ** np.arange(T)))})
                if outcome in (Outcome.SUCCESS, Outcome.COLLISION):
                    s, m = torch.from_numpy(traj_state[b, :T]), torch.from_numpy(traj_mask[b, :T])
                    store_episode(memory, traj_state[b, :T], traj_mask[b, :T], traj_reward[b, :T],
                                  td_targets(target_value, s, m, traj_reward[b, :T], gbar))
                tu = time.perf_counter()
                K = args.batches_per_episode
                batches = memory.sample(K * args.batch_size, rl_batch_rng)  # K batches drawn at once
                if args.targets == "sample" and K:  # one target-network pass for all K batches
                    batches["value"] = sampled_targets(target_value, batches, gbar)
                losses = [rl_step({k: v[i * args.batch_size:(i + 1) * args.batch_size] for k, v in batches.items()})
                          for i in range(K)]
                t_updates += time.perf_counter() - tu
                updates += len(losses)
                finished += 1
                if losses:
                    history["rl_loss"].append((finished, float(np.mean(losses))))
                    recent_loss.append(history["rl_loss"][-1][1])
                if finished % args.target_update_episodes == 0:
                    target_model.load_state_dict(model.state_dict())
                if args.val_episodes and (finished % args.val_every == 0 or finished == args.rl_episodes):
                    validate(finished)
                if started < args.rl_episodes:  # auto-reset with the next train case
                    sim.reset_episodes([b], [SEED0 + started])
                    env_epsilon[b] = epsilon_at(args, started)
                    started += 1
                bar.update(1)
                if finished % 10 == 0 or finished == args.rl_episodes:
                    last = history["train_episodes"][-100:]
                    post = {"eps": f"{epsilon_at(args, started):.2f}",
                            "succ100": f"{np.mean([e['outcome'] == 'success' for e in last]):.2f}",
                            "loss": f"{np.mean(recent_loss[-50:]) if recent_loss else float('nan'):.2e}"}
                    if history["val"]:
                        post["val_succ"] = f"{history['val'][-1]['success_rate']:.2f}"
                    bar.set_postfix(post)
            if info.done.any():
                obs = sim.observe()
        bar.close()
    wall["rl_s"] = time.perf_counter() - t0
    wall["rl_validation_s"] = t_val
    wall["rl_updates_s"] = t_updates
    wall["rl_collection_s"] = t_collect
    wall["training_s"] = time.perf_counter() - t_start

    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    torch.save(own_tensors(model), checkpoint)

    # ---- 3. test evaluation in both lookahead modes
    metrics: dict[str, Any] = {}
    t0 = time.perf_counter()
    if args.test_episodes:
        test_seeds = phase_seeds(Phase.TEST, args.test_episodes)
        for mode in LookaheadMode:
            metrics[f"test_{mode.value.replace('-', '_')}"] = evaluate(
                model.eval(), config, test_seeds, mode, progress=progress)
    wall["test_eval_s"] = time.perf_counter() - t0
    if history["val"]:
        metrics["val_curve"] = history["val"]
    rl_outcomes = [e["outcome"] for e in history["train_episodes"]]
    card = {
        "name": "sarl-unicycle" if unicycle else "sarl",
        "description": "SARL value network (CrowdNav architecture) for one-step lookahead over 81 "
                       + ("unicycle actions (CrowdNav's rotations within rotation_limit)" if unicycle
                          else "holonomic actions"),
        "checkpoint": checkpoint.name,
        "command": command_line(args),
        "outputs": {"checkpoint": str(checkpoint), "plot": str(plot_path), "imitation_weights": args.save_il},
        "config": dataclasses.asdict(args),
        "sim_config": config.to_dict(),
        "data": {
            "imitation": {"policy": f"orca (safety space {args.orca_safety_space} m)", "phase": "train",
                          "seeds": [il_seeds[0], il_seeds[-1]] if il_seeds else [], **demo},
            "rl": {"phase": "train", "seeds": [SEED0, SEED0 + args.rl_episodes - 1] if args.rl_episodes else [],
                   "episodes": finished, "updates": updates,
                   **{o: rl_outcomes.count(o) for o in ("success", "collision", "timeout")},
                   "states_added_to_memory": memory.added - demo["stored_states"]},
        },
        "metrics": metrics,
        "wall_time_s": {k: round(v, 2) for k, v in wall.items()},
        "profile": {
            "ms_per_update": 1e3 * t_updates / updates if updates else None,
            "ms_per_collection_step": 1e3 * t_collect / collect_steps if collect_steps else None,
            "parallel_envs": P,
        },
        "environment": environment(args.threads),
    }
    card_path = checkpoint.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    title = f"SARL: {args.il_episodes} ORCA demos x {args.il_epochs} epochs, {finished} RL episodes"
    if history["val"] or history["il_loss"]:
        plot_training_curves(history, plot_path, title)
    card["plot"] = str(plot_path)
    card["history"] = history
    return card


# ---------------------------------------------------------------------------------------- command line
def args_from_namespace(ns: argparse.Namespace) -> Args:
    return Args(**flag_values(Args, ns))


def _run(ns: argparse.Namespace) -> int:
    card = train(args_from_namespace(ns), progress=not getattr(ns, "no_progress", False))
    print(json.dumps({"checkpoint": str(Path(ns.checkpoint)), "plot": card["plot"],
                      "wall_time_s": card["wall_time_s"],
                      **{k: {m: v[m] for m in ("success_rate", "collision_rate", "timeout_rate", "nav_time",
                                               "reward_mean")}
                         for k, v in card["metrics"].items() if k.startswith("test_")}}, indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `train-sarl` subcommand (its options are the fields of ``Args``)."""
    parser = subparsers.add_parser(
        "train-sarl", help="train the SARL expert (ORCA imitation, then value-based RL)",
        description=__doc__.split("\n\n")[0])
    add_flags(parser, Args)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from snce_nav.flags import run_command

    return run_command(register, "train-sarl", "python -m snce_nav.rl.sarl", argv)


if __name__ == "__main__":
    sys.exit(main())
