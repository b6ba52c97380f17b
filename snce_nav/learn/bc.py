"""Behavioral cloning with an optional Social-NCE auxiliary loss (``snce-nav train-bc``).

One file, top to bottom: arguments, data, model, the training loop, checkpoints, evaluation of the
last checkpoints on the 500 test cases (the paper's protocol, ``snce_nav.eval.protocol``), on the
simulator settings the demonstration bag was recorded with.

    L = MSE(v_pred, v_expert) + lambda * L_SocialNCE(h)        (paper, eq. 8)

``--preset official`` / ``--preset ours`` set many fields at once (``snce_nav.learn.presets``; the fields themselves: ``snce_nav.learn.bc_config``); flags
given on the command line override the preset's values. A run directory holds the whole configuration
(``config.json``, written first): a directory trained with another configuration is refused, never
overwritten.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch.nn import functional as F

from snce_nav.eval.protocol import evaluate_checkpoints
from snce_nav.flags import add_flags, flag_values
from snce_nav.errors import SnceNavError
from snce_nav.learn.bc_config import SCHEDULES, BCArgs, training_part
from snce_nav.learn.demos import DemoTensors, bag_sim_config, first_samples, load_demonstrations, official_split
from snce_nav.learn.bc_net import DirectStep, FlatAdam, flatten_parameters, supports_fused
from snce_nav.machine import machine
from snce_nav.policies.bc_policy import ImitationNetwork
from snce_nav.sim.config import SimConfig
from snce_nav.snce import Sampling, SocialNCE, SocialNCEConfig


@dataclass
class BCResult:
    checkpoints: list[Path]
    epoch_seconds: list[float]
    losses: list[dict]
    samples: int
    episodes: int = 0
    evaluation: dict = field(default_factory=dict)  # the protocol's (``protocol.evaluate_checkpoints``)
    cases: dict = field(default_factory=dict)  # every case of every evaluated checkpoint (``protocol.evaluate_checkpoints``)

    def seconds_per_10k_samples(self) -> float:
        """Mean epoch time scaled to 10,000 samples (the speed figure of docs/snce.md). The first epoch is
        left out when there are others: it carries one-time costs (the key kernel compiled or loaded from
        numba's cache, torch's first calls), up to a second, which would dominate a short timing run."""
        steady = self.epoch_seconds[1:] or self.epoch_seconds
        return statistics.fmean(steady) / self.samples * 10_000


def build(args: BCArgs):
    """The imitation network, the Social-NCE module (None for vanilla) and their Adam optimizer.

    With ``args.fused`` (default) the network's parameters live in one flat buffer and the Social-NCE
    module's in a second (``bc_net.flatten_parameters``; the optimizer's params are [network, snce]),
    and Adam is one fused pass over both; the update is the same, element by element.
    """
    if args.method not in ("vanilla", "random", "social"):
        raise ValueError(f"--method must be vanilla, random or social, got {args.method!r}")
    model = ImitationNetwork(args.encoder, args.head, clip_speed=args.speed_clip)
    snce = None
    if args.method != "vanilla":
        snce = SocialNCE(model.encoder.feature_dim, SocialNCEConfig(
            sampling=Sampling.SOCIAL if args.method == "social" else Sampling.RANDOM, horizons=args.horizons(),
            temperature=args.temperature, across_horizons=args.across_horizons, fused=args.fused,
            noise_distribution=args.noise_distribution, event_encoder=args.event_encoder,
            event_hidden_dim=args.event_hidden, hidden_dim=args.projection_hidden, random_noise=args.random_noise))
    modules = [model] + ([snce] if snce is not None else [])
    if args.fused:  # one flat buffer per module; Adam's fused kernel over them, without Adam.step's overhead
        optimizer = FlatAdam([flatten_parameters(m.parameters()) for m in modules], lr=args.lr)
    else:  # one kernel for all parameters
        optimizer = torch.optim.Adam([p for m in modules for p in m.parameters()], lr=args.lr, fused=True)
    return model, snce, optimizer


def training_samples(args: BCArgs, horizons: tuple[int, ...]) -> DemoTensors:
    """What train-bc learns from: the first ``--demos`` episodes of the bag (only the successful ones with
    ``--successful-only``) in the encoder's inputs (world-frame for ``--encoder world``), with the keys of
    ``--key-frame`` / ``--key-validity``; with ``--holdout-fraction`` / ``--sample-fraction``, only the
    leading samples of the official code's split of them (``demos.official_split``)."""
    data = load_demonstrations(args.data, args.demos, horizons, successful_only=args.successful_only,
                               inputs="world" if args.encoder == "world" else "rotated",
                               key_frame=args.key_frame, key_validity=args.key_validity)
    if args.holdout_fraction == 0.0 and args.sample_fraction == 1.0:
        return data
    return first_samples(data, official_split(len(data), args.holdout_fraction, args.sample_fraction))


class RunDirError(SnceNavError):
    """A run directory that already holds a run of another configuration (or of an unknown one)."""


def first_difference(there: dict, here: dict) -> str:
    """The first field (in name order) where two configurations differ: "field = X there, Y" (the caller ends
    the sentence with "now" or "here")."""
    key = next(k for k in sorted(set(there) | set(here)) if there.get(k, "(none)") != here.get(k, "(none)"))
    return f"{key} = {there.get(key, '(none)')!r} there, {here.get(key, '(none)')!r}"


CONFIG_FILE = "config.json"  # in a run directory: BCArgs.config() of the run it holds, written first
RESUME_FILE = "resume.pt"  # in a run directory: the state after its last checkpoint, while it trains


def claim_run_dir(args: BCArgs) -> None:
    """Create ``args.out`` for this configuration, or accept it when it holds the same one.

    A directory whose config.json differs, or that holds checkpoints or a run.json without one, is
    refused naming the first field that differs: nothing of another run is ever overwritten.
    """
    out, config = args.out, args.config()
    path = out / CONFIG_FILE
    if path.is_file():
        old = read_config(path)
        if old != config:
            raise RunDirError(f"{out}: holds a run of another configuration ({first_difference(old, config)} "
                              "now); it is not overwritten: choose another --out")
    elif out.is_dir() and ((out / "run.json").is_file() or any(out.glob("epoch_*.pt"))):
        raise RunDirError(f"{out}: holds a run without {CONFIG_FILE} (its configuration is unknown); it is not "
                          "overwritten: choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")


def read_config(path: Path) -> dict:
    """A run directory's config.json; a damaged one is refused naming it (its run is not overwritten)."""
    try:
        config = json.loads(path.read_text())
    except ValueError as exc:
        raise RunDirError(f"{path}: not a readable run configuration ({exc}); the run it belongs to is not "
                          "overwritten: choose another --out") from None
    if not isinstance(config, dict):
        raise RunDirError(f"{path}: not a run configuration (a JSON object); choose another --out")
    return config


def check_args(args: BCArgs) -> None:
    """The checks no single option can make, before anything is read or trained."""
    if not 0.0 <= args.holdout_fraction < 1.0:
        raise ValueError(f"--holdout-fraction must lie in [0, 1), got {args.holdout_fraction}")
    if not 0.0 < args.sample_fraction <= 1.0:
        raise ValueError(f"--sample-fraction must lie in (0, 1], got {args.sample_fraction}")
    for name in ("epochs", "batch_size", "checkpoint_every"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")


def lr_scheduler(optimizer, args: BCArgs):
    """The learning-rate schedule, stepped once per epoch with that epoch's mean training objective.

    constant: Adam at ``lr`` throughout (the legacy studies of docs/snce.md unless they say otherwise).
    plateau: the official Social-NCE code's schedule (its run scripts): halve the rate when the training
    objective has not improved by 1 % (relative) for epochs/10 epochs, then wait as long again before
    the next halving; never below 1e-5.
    cosine (the default, the ``ours`` preset's; chosen on the validation cases): cosine decay from ``lr`` to 0
    over the run's epochs.
    """
    if args.lr_schedule == "constant":
        return None
    if args.lr_schedule == "plateau":
        patience = max(1, args.epochs // 10)
        return torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, mode="min", factor=0.5, patience=patience,
                                                          threshold=0.01, cooldown=patience, min_lr=1e-5)
    if args.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=args.epochs)
    raise ValueError(f"--lr-schedule must be one of {', '.join(SCHEDULES)}, got {args.lr_schedule!r}")


def run_epoch(model, snce, optimizer, data: DemoTensors, args: BCArgs, gen: torch.Generator,
              max_batches: int | None = None) -> tuple[float, float]:
    """One pass over the samples in a random order (batch ``args.batch_size``): mean task and NCE losses."""
    model.train()
    S = len(data)
    order = torch.randperm(S, generator=gen)
    # one gather per tensor and epoch; the batches are then contiguous slices (views), not 7 gathers each
    state, human_mask, label = data.state[order], data.human_mask[order], data.label[order]
    if snce is not None:
        robot_future, human_future, future_mask = data.robot_future[order], data.human_future[order], data.future_mask[order]
    # the default network with --fused: no autograd graph, its gradients are written into the flat buffer
    # directly (nothing to zero); only the Social-NCE module's gradient is zeroed and filled by autograd
    direct = DirectStep(model) if args.fused and supports_fused(model) else None
    if args.fused:  # the flat gradients, zeroed in place (optimizer.zero_grad costs more than the zeroing)
        to_zero = [p.grad for group in optimizer.param_groups for p in group["params"]]
        to_zero = to_zero[1:] if direct is not None else to_zero  # build(): [network, snce]

    def direct_step(i: slice):
        pred, h = direct.forward(state[i], human_mask[i])
        diff = pred - label[i]
        task = diff.square().mean()  # F.mse_loss
        nce = g_h = None
        if snce is not None:
            h.requires_grad_(True)
            nce = snce(h, robot_future[i], human_future[i], future_mask[i], human_mask[i], generator=gen)
            for g in to_zero:
                g.zero_()
            (args.weight * nce).backward()
            g_h = h.grad
        direct.backward(diff.mul_(2.0 / diff.numel()), g_h)  # d MSE / d pred
        return task, nce

    def autograd_step(i: slice):
        pred, h = model(state[i], human_mask[i])
        task = F.mse_loss(pred, label[i])
        loss, nce = task, None
        if snce is not None:
            nce = snce(h, robot_future[i], human_future[i], future_mask[i], human_mask[i], generator=gen)
            loss = task + args.weight * nce
        if args.fused:
            for g in to_zero:
                g.zero_()
        else:
            optimizer.zero_grad(set_to_none=True)
        loss.backward()
        return task.detach(), nce

    gradients = direct_step if direct is not None else autograd_step
    task_sum = torch.zeros((), dtype=torch.float64)  # summed as tensors: no synchronizing .item() per batch
    nce_sum = torch.zeros((), dtype=torch.float64)
    batches = 0
    for start in range(0, S, args.batch_size):
        task, nce = gradients(slice(start, start + args.batch_size))
        optimizer.step()
        task_sum += task
        if nce is not None:
            nce_sum += nce.detach()
        batches += 1
        if max_batches is not None and batches >= max_batches:
            break
    return float(task_sum) / batches, float(nce_sum) / batches


def train(args: BCArgs) -> BCResult:
    import numba

    if args.evaluate_from is not None:
        return evaluate_trained(args)
    torch.set_num_threads(args.threads)
    # the key kernel's threads as many as torch's: with more threads than the run has cores, every batch's
    # pieces are handed between threads that wait for a core (beside two other busy processes on 2 cores,
    # an epoch took 6x as long); the kernel's numbers do not depend on its thread count
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    torch.manual_seed(args.seed)
    horizons = args.horizons()
    check_args(args)
    model, snce, optimizer = build(args)  # before the bag is read: a wrong method or schedule is refused first
    scheduler = lr_scheduler(optimizer, args)
    data = training_samples(args, horizons)
    sim_config = bag_sim_config(args.data)  # the checkpoints are evaluated on the bag's simulator settings
    if sim_config is None and args.eval_last > 0:
        raise ValueError(f"{args.data}: the bag's metadata records no sim_config (the simulator settings its "
                         "episodes ran on), so its checkpoints cannot be evaluated on them; --eval-last 0 "
                         "trains without evaluating")
    gen = torch.Generator().manual_seed(args.seed)
    claim_run_dir(args)
    result = BCResult(checkpoints=[], epoch_seconds=[], losses=[], samples=len(data), episodes=data.episodes)
    done = 0
    if args.resume and (args.out / RESUME_FILE).is_file():
        done = load_resume(args, model, snce, optimizer, scheduler, gen, result)
        print(f"{args.out / RESUME_FILE}: resuming after epoch {done} of {args.epochs}", flush=True)
    bar = None
    if args.progress:
        from tqdm import tqdm
        bar = tqdm(total=args.epochs, initial=done, unit="epoch", desc=f"bc-{args.method}")
    for epoch in range(done + 1, args.epochs + 1):
        t0 = time.perf_counter()
        task, nce = run_epoch(model, snce, optimizer, data, args, gen)
        result.epoch_seconds.append(time.perf_counter() - t0)
        result.losses.append({"epoch": epoch, "task": task, "snce": nce, "lr": optimizer.param_groups[0]["lr"]})
        if isinstance(scheduler, torch.optim.lr_scheduler.ReduceLROnPlateau):
            scheduler.step(task + args.weight * nce)
        elif scheduler is not None:
            scheduler.step()
        if epoch % args.checkpoint_every == 0 or epoch == args.epochs:
            path = args.out / f"epoch_{epoch:04d}.pt"
            weights = _cloned(model.state_dict())  # not the flat buffer
            torch.save(weights, path)
            result.checkpoints.append(path)
            save_resume(args, epoch, weights, snce, optimizer, scheduler, gen, result)
        if bar is not None:
            bar.set_postfix(task=f"{task:.4f}", snce=f"{nce:.3f}")
            bar.update(1)
        elif epoch % args.checkpoint_every == 0:
            print(f"epoch {epoch}/{args.epochs}: task {task:.5f}, snce {nce:.4f}, "
                  f"{result.epoch_seconds[-1]:.1f} s/epoch", flush=True)
    if bar is not None:
        bar.close()
    if args.eval_last > 0:
        result.evaluation = evaluate_checkpoints(result.checkpoints[-args.eval_last:], sim_config,
                                                 args.eval_episodes, args.eval_phase, cases=True)
        result.cases = result.evaluation.pop("cases")
    write_run(args, result, sim_config)
    (args.out / RESUME_FILE).unlink(missing_ok=True)  # the run is complete: run.json stands for it
    return result


def evaluate_trained(args: BCArgs) -> BCResult:
    """``--evaluate-from RUN``: the run ``args`` describes, made from the checkpoints of ``RUN``, a finished run
    of the same training configuration (evaluated on other cases, or fewer checkpoints): its last
    ``--eval-last`` checkpoints evaluated on ``--eval-phase``. The checkpoints stay in RUN; this run's
    run.json says so (``trained_in``) and carries RUN's record of the training."""
    src = Path(args.evaluate_from)
    if not (src / "run.json").is_file() or not (src / CONFIG_FILE).is_file():
        raise RunDirError(f"{src}: not a finished train-bc run (it needs run.json and {CONFIG_FILE}); nothing to "
                          "evaluate")
    if src.resolve() == Path(args.out).resolve():
        raise RunDirError(f"{src}: --evaluate-from names the run's own directory (--out)")
    theirs, ours = training_part(read_config(src / CONFIG_FILE)), args.training_config()
    if theirs != ours:
        raise RunDirError(f"{src}: trained with another configuration ({first_difference(theirs, ours)} here), "
                          "so its checkpoints are not this run's")
    if args.eval_last <= 0:
        raise ValueError("--evaluate-from evaluates checkpoints: --eval-last must be at least 1")
    try:
        source = json.loads((src / "run.json").read_text())
        names = [str(n) for n in source["checkpoints"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise RunDirError(f"{src / 'run.json'}: not a readable train-bc result ({exc})") from None
    checkpoints = [src / n for n in names]
    missing = [p for p in checkpoints[-args.eval_last:] if not p.is_file()]
    if missing:
        raise RunDirError(f"{missing[0]}: a checkpoint of the run to evaluate is gone")
    sim_config = bag_sim_config(args.data)
    if sim_config is None:
        raise ValueError(f"{args.data}: the bag's metadata records no sim_config, so checkpoints cannot be "
                         "evaluated on its settings")
    claim_run_dir(args)
    evaluation = evaluate_checkpoints(checkpoints[-args.eval_last:], sim_config, args.eval_episodes, args.eval_phase,
                                      cases=True)
    cases = evaluation.pop("cases")
    summary = {**source, **_invocation(args), "trained_in": str(src), "evaluation": evaluation, "cases": cases}
    (args.out / "run.json").write_text(json.dumps(summary, indent=2) + "\n")
    # no epoch times: this process trained nothing (run.json keeps RUN's)
    return BCResult(checkpoints=checkpoints, epoch_seconds=[], losses=list(source["losses"]),
                    samples=int(source["samples"]), episodes=int(source.get("episodes", 0)), evaluation=evaluation,
                    cases=cases)


def _cloned(state: dict) -> dict:
    """A state_dict whose tensors own their storage (the flat buffers' views would save the whole buffer)."""
    return {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in state.items()}


def save_resume(args: BCArgs, epoch: int, weights: dict, snce, optimizer, scheduler, gen: torch.Generator,
                result: BCResult) -> None:
    """Everything the rest of the run depends on, after ``epoch``: the network's ``weights`` (its checkpoint's
    state_dict), Adam's state, the schedule, the random generator (sample order, Social-NCE's noise) and the
    record so far. Written to a temporary file and renamed, so a kill while writing leaves the previous
    resume point."""
    state = {"epoch": epoch, "config": args.config(), "model": weights,
             "snce": _cloned(snce.state_dict()) if snce is not None else {},
             "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict() if scheduler is not None else {},
             "generator": gen.get_state(), "epoch_seconds": list(result.epoch_seconds), "losses": list(result.losses),
             "checkpoints": [p.name for p in result.checkpoints]}
    tmp = args.out / (RESUME_FILE + ".tmp")
    torch.save(state, tmp)
    tmp.replace(args.out / RESUME_FILE)


def load_resume(args: BCArgs, model, snce, optimizer, scheduler, gen: torch.Generator, result: BCResult) -> int:
    """Restore ``save_resume``'s state into a freshly built run; returns the epoch it was saved after. A
    damaged file, one of another configuration or one whose checkpoints are gone is refused naming it."""
    path = args.out / RESUME_FILE
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        epoch = int(state["epoch"])
        saved_config = state["config"]
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same one-line error
        raise RunDirError(f"{path}: not a readable resume point ({exc.__class__.__name__}); delete it to start the "
                          "run over, or train with --no-resume") from None
    if saved_config != args.config():
        raise RunDirError(f"{path}: the resume point of another configuration; delete it or train with --no-resume")
    if not 0 < epoch < args.epochs:
        raise RunDirError(f"{path}: saved after epoch {epoch}, outside this run's 1-{args.epochs - 1}; delete it or "
                          "train with --no-resume")
    missing = [n for n in state["checkpoints"] if not (args.out / n).is_file()]
    if missing:
        raise RunDirError(f"{path}: its checkpoint {args.out / missing[0]} is gone; delete the resume point to "
                          "start the run over")
    try:
        model.load_state_dict(state["model"])
        if snce is not None:
            snce.load_state_dict(state["snce"])
        optimizer.load_state_dict(state["optimizer"])
        if scheduler is not None:
            scheduler.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
    except (KeyError, RuntimeError, ValueError) as exc:
        raise RunDirError(f"{path}: does not fit this run ({' '.join(str(exc).split())[:200]}); delete it or train "
                          "with --no-resume") from None
    result.epoch_seconds[:] = [float(s) for s in state["epoch_seconds"]]
    result.losses[:] = list(state["losses"])
    result.checkpoints[:] = [args.out / n for n in state["checkpoints"]]
    return epoch


def _invocation(args: BCArgs) -> dict:
    """run.json's record of how the run was made: every argument, and the command line."""
    return {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()},
            "command": "snce-nav train-bc " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else ""}


def write_run(args: BCArgs, result: BCResult, sim_config: SimConfig | None) -> None:
    summary = {**_invocation(args), "machine": machine(),
               "sim_config": None if sim_config is None else sim_config.to_dict(),
               "samples": result.samples, "episodes": result.episodes, "epochs": len(result.epoch_seconds),
               "seconds_per_epoch": statistics.fmean(result.epoch_seconds),
               "seconds_per_epoch_per_10k_samples": result.seconds_per_10k_samples(),
               "losses": result.losses, "evaluation": result.evaluation, "cases": result.cases,
               "checkpoints": [p.name for p in result.checkpoints]}
    (args.out / "run.json").write_text(json.dumps(summary, indent=2) + "\n")


def register(subparsers) -> None:
    from snce_nav.learn.presets import PRESETS

    p = subparsers.add_parser("train-bc", help="behavioral cloning (vanilla / random / Social-NCE) from demo bags")
    p.add_argument("--preset", choices=PRESETS, default=None,
                   help="official: the official Social-NCE code's configuration; ours: the defaults below "
                        "(snce_nav/learn/presets.py, docs/snce.md); the flags given override it")
    add_flags(p, BCArgs, given_only=True)
    p.set_defaults(func=_run)


def _run(ns: argparse.Namespace) -> int:
    from snce_nav.learn.presets import resolve

    args = resolve(ns.preset, flag_values(BCArgs, ns))
    result = train(args)
    if result.epoch_seconds:
        print(f"{result.samples} samples, {statistics.fmean(result.epoch_seconds):.2f} s/epoch "
              f"({result.seconds_per_10k_samples():.3f} s per 10k samples)")
    else:
        print(f"{result.samples} samples, trained in {args.evaluate_from}")
    if result.evaluation:
        e = result.evaluation
        print(f"last {len(e['checkpoints'])} checkpoints on {e['episodes']} {e['phase']} cases: "
              f"reward {e['reward_mean']:.3f} ± {e['reward_std']:.3f}, "
              f"collision {100 * e['collision_mean']:.2f} ± {100 * e['collision_std']:.2f} %, "
              f"nav time {e['nav_time_mean']} s")
    return 0


__all__ = ["CONFIG_FILE", "RESUME_FILE", "RunDirError", "build",
           "claim_run_dir", "evaluate_trained", "load_resume", "read_config", "register", "run_epoch", "save_resume", "train"]
