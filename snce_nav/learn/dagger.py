"""Imitation with the expert in the loop: data aggregation (DAgger), ``snce-nav train-dagger``.

Behavioral cloning learns from the states the expert visits; run on its own, the learner drifts into states
the expert rarely reaches (near a human), where it was taught nothing: covariate shift. DAgger (Ross,
Gordon and Bagnell, AISTATS 2011) asks the expert there instead:

- stage 0 is behavioral cloning on the first ``--demos`` demonstrations of ``--data`` (only the successful
  ones, as train-bc), ``--first-epochs`` epochs;
- stage i >= 1: the learner of stage i - 1 drives ``--queries`` new training cases by itself; the expert
  (``--expert``, by default the SARL policy that made the demonstrations) is asked at every state the learner
  visits, and its action becomes that state's label. The episodes, learner's commands on ``/cmd_vel`` and the
  expert's labels on ``/expert/cmd_vel``, go to the bag ``<out>/queries_NN``; the network then trains on the
  union of every stage's samples for ``--epochs`` more epochs, carrying on from its weights, Adam's state and
  its random generator, with a cosine schedule from ``--lr`` to 0 in each stage. The learner alone drives the
  queried episodes: DAgger's mixture with beta_i = 1 for i = 0 and 0 after, which its authors recommend.

The network, the Social-NCE module and their hyper-parameters are train-bc's (its ``ours`` defaults;
``--weight``, ``--temperature`` and ``--lr`` may be changed). Social-NCE's keys are future positions of the
robot and the humans in an episode; in a queried episode the robot's future is the learner's, which may
run into a human, not the expert's, so the queried samples carry labels only (their keys are masked): the
contrastive loss is computed on the expert's demonstrations alone, the imitation loss on every sample.

Every stage's network is saved (``stage_NN.pt``, a train-bc checkpoint) and evaluated on the first
``--val-episodes`` validation cases; ``run.json`` holds each stage's figures and every case's outcome. A
killed run resumes after its last finished stage (``state_NN.pt``); a directory of another configuration is
refused. The test cases are left to the caller (``--test-episodes`` evaluates the last stage on them).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from snce_nav.data.reader import read_metadata
from snce_nav.data.writer import BagWriter
from snce_nav.eval.protocol import evaluate_checkpoints
from snce_nav.eval.rollout import iter_episodes
from snce_nav.flags import add_flags, flag, flag_values
from snce_nav.learn.bc import RunDirError, build, first_difference, lr_scheduler, run_epoch
from snce_nav.learn.bc_config import BCArgs
from snce_nav.learn.demos import DemoTensors, bag_sim_config, load_demonstrations
from snce_nav.machine import machine
from snce_nav.policies.bc_policy import ImitationPolicy
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig, phase_seeds

QUERY_OFFSET = 12_000  # the first queried training case: after the 10,000 of the standard demonstration bag


@dataclass
class DaggerArgs:
    data: Path = flag(Path("data/demos/sarl_train_10k"), "the initial demonstrations (snce-nav collect --policy "
                                                         "sarl --noise 0.2)")
    method: str = flag("social", "vanilla | random | social", choices=["vanilla", "random", "social"])
    demos: int = flag(1000, "initial demonstrations: the first episodes of --data")
    iterations: int = flag(4, "aggregation stages after the first (behavioral cloning) one")
    queries: int = flag(500, "training cases the learner drives in each aggregation stage")
    expert: str = flag("sarl", "the policy asked for the labels (a registered policy name)")
    first_epochs: int = flag(100, "epochs of stage 0 (behavioral cloning)")
    epochs: int = flag(20, "epochs over the aggregated samples in each later stage")
    weight: float = flag(BCArgs.weight, "Social-NCE lambda")
    temperature: float = flag(BCArgs.temperature, "Social-NCE tau")
    lr: float = flag(BCArgs.lr, "Adam's learning rate at the start of every stage")
    seed: int = flag(0, "seed of torch: initial weights, sample order, Social-NCE's noise")
    out: Path = flag(Path("runs/dagger"), "run directory")
    val_episodes: int = flag(500, "validation cases every stage is evaluated on (0: none)")
    test_episodes: int = flag(0, "test cases the last stage is evaluated on (0: none; choose on validation first)")
    threads: int = flag(1, "torch's threads")
    resume: bool = flag(True, "go on after the last finished stage of a killed run")
    progress: bool = flag(True, "progress bars")

    def config(self) -> dict:
        """What shapes the run's results: every field but where and how it runs, and the test evaluation."""
        skip = {"out", "resume", "progress", "test_episodes"}
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(self).items() if k not in skip}

    def bc_args(self) -> BCArgs:
        """train-bc's configuration of the network, the losses and the optimizer (its defaults otherwise)."""
        return BCArgs(data=self.data, method=self.method, demos=self.demos, weight=self.weight,
                      temperature=self.temperature, lr=self.lr, seed=self.seed, out=self.out, threads=self.threads,
                      epochs=self.first_epochs, lr_schedule="cosine", progress=False)


def check_args(args: DaggerArgs) -> None:
    for name in ("demos", "queries", "first_epochs", "epochs"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    for name in ("iterations", "val_episodes", "test_episodes"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 0, got {getattr(args, name)}")


def claim(args: DaggerArgs) -> None:
    """Create the run directory for this configuration, or accept it when it holds the same one."""
    path = args.out / "config.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            raise RunDirError(f"{path}: not a readable run configuration; choose another --out") from None
        if old != args.config():
            raise RunDirError(f"{path}: holds a run of another configuration ({first_difference(old, args.config())} "
                              "now); it is not overwritten: choose another --out")
    elif any(args.out.glob("stage_*.pt")) or (args.out / "run.json").exists():
        raise RunDirError(f"{args.out}: holds a run but no config.json; it is not overwritten: choose another --out")
    else:
        args.out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(args.config(), indent=1) + "\n")


def query_seeds(args: DaggerArgs, stage: int) -> list[int]:
    """The training cases the learner drives in aggregation stage ``stage`` (1, 2, ...): new ones each stage."""
    return phase_seeds("train", args.queries, QUERY_OFFSET + (stage - 1) * args.queries)


def unkeyed(data: DemoTensors) -> DemoTensors:
    """``data`` with every Social-NCE key masked (labels only)."""
    return replace(data, future_mask=torch.zeros_like(data.future_mask))


def joined(parts: list[DemoTensors]) -> DemoTensors:
    """One sample set of several, episodes numbered on."""
    if len(parts) == 1:
        return parts[0]
    offsets, total = [], 0
    for p in parts:
        offsets.append(total)
        total += p.episodes
    cat = lambda name: torch.cat([getattr(p, name) for p in parts])  # noqa: E731
    return DemoTensors(state=cat("state"), human_mask=cat("human_mask"), label=cat("label"),
                       robot_future=cat("robot_future"), human_future=cat("human_future"),
                       future_mask=cat("future_mask"),
                       episode=torch.cat([p.episode + o for p, o in zip(parts, offsets)]),
                       horizons=parts[0].horizons, episodes=total)


def query_expert(args: DaggerArgs, model, stage: int, config: SimConfig) -> tuple[Path, dict]:
    """Stage ``stage``'s queried episodes: the learner drives, the expert labels; written to a bag (again if a
    kill left it unfinished). Returns the bag and the learner's outcomes there."""
    bag = args.out / f"queries_{stage:02d}"
    if bag.exists() and not (bag / "metadata.yaml").is_file():
        shutil.rmtree(bag)
    seeds = query_seeds(args, stage)
    if (bag / "metadata.yaml").is_file():
        return bag, read_metadata(bag)["learner_outcomes"]
    counts = {"success": 0, "collision": 0, "timeout": 0}
    learner = ImitationPolicy(model, name=f"dagger-stage-{stage - 1}")
    expert = make_policy(args.expert)
    records = list(iter_episodes(learner, config, seeds, phase="train", labeler=expert, progress=args.progress))
    for r in records:
        counts[r.outcome.label] += 1
    metadata = {"generator": "snce-nav train-dagger", "policy": learner.name, "labels": args.expert,
                "phase": "train", "seeds": {"first": seeds[0], "last": seeds[-1], "count": len(seeds)}, "noise": 0.0,
                "learner_outcomes": counts, "sim_config": config.to_dict()}
    tmp = bag.with_name(bag.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    with BagWriter(tmp, metadata, kinematics=config.kinematics.value) as writer:
        for r in records:
            writer.write_record(r)
    tmp.rename(bag)
    return bag, counts


def stage_samples(args: DaggerArgs, stage: int, horizons: tuple[int, ...],
                  previous: DemoTensors | None = None) -> DemoTensors:
    """The samples stage ``stage`` trains on: the demonstrations and every queried bag so far. ``previous``:
    stage ``stage - 1``'s samples, to which only this stage's bag is added (else every bag is read)."""
    if previous is not None and stage > 0:
        return joined([previous, unkeyed(load_demonstrations(args.out / f"queries_{stage:02d}", None, horizons))])
    parts = [load_demonstrations(args.data, args.demos, horizons, successful_only=True)]
    for i in range(1, stage + 1):
        queried = load_demonstrations(args.out / f"queries_{i:02d}", None, horizons)
        parts.append(unkeyed(queried))
    return joined(parts)


def _restart_schedule(optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr
        group.pop("initial_lr", None)


def save_state(args: DaggerArgs, stage: int, model, snce, optimizer, gen: torch.Generator, record: list) -> None:
    state = {"stage": stage, "config": args.config(), "model": {k: v.clone() for k, v in model.state_dict().items()},
             "snce": {k: v.clone() for k, v in snce.state_dict().items()} if snce is not None else {},
             "optimizer": optimizer.state_dict(), "generator": gen.get_state(), "stages": record}
    tmp = args.out / f"state_{stage:02d}.pt.tmp"
    torch.save(state, tmp)
    tmp.replace(args.out / f"state_{stage:02d}.pt")
    for old in args.out.glob("state_*.pt"):  # only the newest is needed to go on
        if old.name != f"state_{stage:02d}.pt":
            old.unlink()


def load_state(args: DaggerArgs, model, snce, optimizer, gen: torch.Generator) -> tuple[int, list]:
    """The last finished stage's state (-1 and no record when there is none)."""
    saved = sorted(args.out.glob("state_*.pt"))
    if not args.resume or not saved:
        return -1, []
    path = saved[-1]
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        if state["config"] != args.config():
            raise RunDirError(f"{path}: the state of another configuration; delete it or run with --no-resume")
        model.load_state_dict(state["model"])
        if snce is not None:
            snce.load_state_dict(state["snce"])
        optimizer.load_state_dict(state["optimizer"])
        gen.set_state(state["generator"])
    except RunDirError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged file: one line naming it
        raise RunDirError(f"{path}: not a readable DAgger state ({exc.__class__.__name__}); delete it or run with "
                          "--no-resume") from None
    return int(state["stage"]), list(state["stages"])


def evaluate_stage(path: Path, config: SimConfig, episodes: int, phase: str) -> dict:
    """One stage's checkpoint on the first ``episodes`` cases of ``phase``: figures and every case."""
    e = evaluate_checkpoints([path], config, episodes, phase, cases=True)
    c = e["checkpoints"][0]
    return {"phase": phase, "episodes": episodes, **{k: c[k] for k in ("success", "collision", "timeout", "reward",
                                                                       "nav_time")},
            "cases": {"seeds": e["cases"]["seeds"], "outcome": e["cases"]["outcome"][0],
                      "reward": e["cases"]["reward"][0]}}


def train_dagger(args: DaggerArgs) -> dict:
    import numba

    check_args(args)
    torch.set_num_threads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    torch.manual_seed(args.seed)
    bc = args.bc_args()
    model, snce, optimizer = build(bc)
    config = bag_sim_config(args.data)
    if config is None:
        raise ValueError(f"{args.data}: the bag's metadata records no sim_config (the simulator settings its episodes "
                         "ran on); the learner cannot drive on them")
    horizons = bc.horizons()
    claim(args)
    gen = torch.Generator().manual_seed(args.seed)
    done, stages = load_state(args, model, snce, optimizer, gen)
    if done >= 0:
        print(f"{args.out}: resuming after stage {done} of {args.iterations}", flush=True)
    data = None  # the samples of the stage before (read from every bag in the first stage run here)
    for stage in range(done + 1, args.iterations + 1):
        t0 = time.perf_counter()
        learner_outcomes = None
        if stage > 0:
            _, learner_outcomes = query_expert(args, model, stage, config)
        t_query = time.perf_counter() - t0
        data = stage_samples(args, stage, horizons, data)
        epochs = args.first_epochs if stage == 0 else args.epochs
        _restart_schedule(optimizer, args.lr)
        scheduler = lr_scheduler(optimizer, replace(bc, epochs=epochs))
        losses = []
        for _ in range(epochs):
            task, nce = run_epoch(model, snce, optimizer, data, bc, gen)
            losses.append({"task": task, "snce": nce})
            scheduler.step()
        path = args.out / f"stage_{stage:02d}.pt"
        torch.save({k: v.clone() for k, v in model.state_dict().items()}, path)
        t_train = time.perf_counter() - t0 - t_query
        record = {"stage": stage, "checkpoint": path.name, "samples": len(data), "episodes": data.episodes,
                  "epochs": epochs, "final_loss": losses[-1], "learner_outcomes": learner_outcomes,
                  "query_s": round(t_query, 2), "train_s": round(t_train, 2)}
        if args.val_episodes:
            record["val"] = evaluate_stage(path, config, args.val_episodes, "val")
        stages.append(record)
        save_state(args, stage, model, snce, optimizer, gen, stages)
        v = record.get("val")
        print(f"stage {stage}: {len(data)} samples, {t_train:.0f} s training"
              + (f", learner on its queries {learner_outcomes}" if learner_outcomes else "")
              + (f"; val success {v['success']:.3f} collision {v['collision']:.3f} reward {v['reward']:.4f}" if v
                 else ""), flush=True)
    result = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()},
              "command": command_line(args), "machine": machine(), "sim_config": config.to_dict(),
              "stages": stages}
    if args.test_episodes:
        result["test"] = evaluate_stage(args.out / stages[-1]["checkpoint"], config, args.test_episodes, "test")
    (args.out / "run.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def command_line(args: DaggerArgs) -> str:
    """The train-dagger command that makes this run (the flags that differ from the defaults)."""
    default = DaggerArgs()
    parts = ["snce-nav train-dagger"]
    for k, v in asdict(args).items():
        if k in ("progress", "resume") or v == getattr(default, k):
            continue
        parts.append(f"--{k.replace('_', '-')} {v}")
    return " ".join(parts)


def register(subparsers) -> None:
    p = subparsers.add_parser("train-dagger", help="imitation with the expert in the loop (DAgger), vanilla / "
                                                   "random / Social-NCE")
    add_flags(p, DaggerArgs)
    p.set_defaults(func=_run)


def _run(ns: argparse.Namespace) -> int:
    result = train_dagger(DaggerArgs(**flag_values(DaggerArgs, ns)))
    last = result["stages"][-1]
    print(f"{result['args']['out']}: {len(result['stages'])} stages, last {last['checkpoint']}", file=sys.stdout)
    return 0


__all__ = ["QUERY_OFFSET", "DaggerArgs", "command_line", "evaluate_stage", "query_seeds", "register", "train_dagger"]
