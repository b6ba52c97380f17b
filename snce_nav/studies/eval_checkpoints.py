"""``snce-nav eval-checkpoints``: evaluate the checkpoints of train-bc runs inside a window of epochs.

    snce-nav eval-checkpoints runs/reproduce/social_..._s0 runs/reproduce/social_..._s1 --epochs 90 135

train-bc (and so ``snce-nav reproduce``) evaluates the last 10 checkpoints of a run. This command applies
the same protocol (``snce_nav.eval.protocol``: each checkpoint on the cases of ``--phase``, mean ± std
over the checkpoints, pooled over the runs given) to any window of epochs, for example the epochs before
a learning-rate schedule first changes the rate. The episodes run on the simulator settings of the runs'
training bag (recorded in their run.json). It prints a table and, with ``--json``, writes every number.
With ``--ray [ADDRESS]`` each run is evaluated in a Ray task of its own (``snce_nav.jobs.sweep``), the
same numbers.
"""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from snce_nav.eval.protocol import EPISODES, PHASE, evaluate_checkpoints, pool
from snce_nav.jobs.sweep import Job, add_ray_argument, run_jobs
from snce_nav.learn.demos import bag_sim_config
from snce_nav.sim.config import SimConfig

_EPOCH = re.compile(r"epoch_(\d+)\.pt$")


def checkpoints_in_window(run_dir: Path, first: int, last: int) -> list[Path]:
    """The run's checkpoints whose epoch lies in [first, last], in epoch order."""
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such train-bc run directory")
    found = sorted((int(m.group(1)), p) for p in run_dir.iterdir() if (m := _EPOCH.search(p.name)))
    if not found:
        raise FileNotFoundError(f"{run_dir}: no epoch_NNNN.pt checkpoints (is it a train-bc run?)")
    picked = [p for e, p in found if first <= e <= last]
    if not picked:
        raise ValueError(f"{run_dir}: no checkpoint between epochs {first} and {last} "
                         f"(it has epochs {found[0][0]}-{found[-1][0]})")
    return picked


def run_sim_config(run_dir: Path) -> SimConfig:
    """The simulator settings a train-bc run's demonstrations were recorded with: its run.json's
    ``sim_config``, or, for a run.json without one, its training bag's (``--data``)."""
    path = Path(run_dir) / "run.json"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: no run.json, which names the run's training bag and its simulator "
                                "settings (train-bc writes it at the end)")
    run = json.loads(path.read_text())
    if run.get("sim_config") is not None:
        return SimConfig.from_dict(run["sim_config"])
    bag = Path(run["args"]["data"])
    config = bag_sim_config(bag) if bag.exists() else None
    if config is None:
        raise ValueError(f"{run_dir}: its run.json records no sim_config and its training bag {bag} is missing "
                         "or does not record one either")
    return config


def evaluate_runs(run_dirs: list[Path], first: int, last: int, episodes: int = EPISODES,
                  phase: str = PHASE, ray: str | None = None) -> dict:
    """The protocol on each run's checkpoints in [first, last], pooled over the runs: here one run after
    the other, or with ``ray`` (an address, ``snce_nav.jobs.sweep``) one Ray task per run."""
    if first > last:
        raise ValueError(f"--epochs {first} {last}: the first epoch is after the last")
    # every check before any episode
    windows = [checkpoints_in_window(Path(d), first, last) for d in run_dirs]
    configs = [run_sim_config(Path(d)) for d in run_dirs]
    if any(c != configs[0] for c in configs[1:]):
        different = next(d for d, c in zip(run_dirs, configs) if c != configs[0])
        raise ValueError(f"{different} was trained on other simulator settings than {run_dirs[0]}: "
                         "their checkpoints are not evaluated on the same cases, so they do not pool")
    if ray is None:
        runs = [{"run": str(d), **evaluate_checkpoints(paths, config, episodes, phase)}
                for d, paths, config in zip(run_dirs, windows, configs)]
    else:
        runs = _evaluate_as_tasks(run_dirs, first, last, episodes, phase, ray)
    return {"epochs": [first, last], "phase": phase, "episodes": episodes, "runs": runs, "pooled": pool(runs)}


def _evaluate_as_tasks(run_dirs: list[Path], first: int, last: int, episodes: int, phase: str,
                       ray: str) -> list[dict]:
    """Each run's part of ``evaluate_runs``, as ``eval-checkpoints RUN ... --json`` in a Ray task."""
    import shutil
    import sys
    import tempfile

    work = Path(tempfile.mkdtemp(prefix="snce-nav-eval-"))
    try:
        jobs = [Job(Path(d).name, [sys.executable, "-m", "snce_nav.cli.main", "eval-checkpoints", str(d), "--epochs",
                                   str(first), str(last), "--episodes", str(episodes), "--phase", phase, "--json",
                                   str(work / f"run_{i:03d}" / "eval.json")],
                    work / f"run_{i:03d}", done="eval.json", log_name="eval.log") for i, d in enumerate(run_dirs)]
        run_jobs(jobs, ray=ray)
        return [json.loads((j.out / j.done).read_text())["runs"][0] for j in jobs]
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run(ns: argparse.Namespace) -> int:
    out = evaluate_runs([Path(d) for d in ns.runs], ns.epochs[0], ns.epochs[1], ns.episodes, ns.phase, ns.ray)
    print(f"checkpoints of epochs {ns.epochs[0]}-{ns.epochs[1]}, each on {ns.episodes} {ns.phase} cases")
    print("| run | checkpoints | reward | collision (%) |")
    print("| --- | --- | --- | --- |")
    for r in out["runs"]:
        print(f"| {Path(r['run']).name} | {len(r['checkpoints'])} | {r['reward_mean']:.3f} ± {r['reward_std']:.3f} | "
              f"{100 * r['collision_mean']:.2f} ± {100 * r['collision_std']:.2f} |")
    p = out["pooled"]
    print(f"| pooled | {p['checkpoints']} | {p['reward']:.3f} ± {p['reward_std']:.3f} | "
          f"{100 * p['collision']:.2f} ± {100 * p['collision_std']:.2f} |")
    if ns.json is not None:
        ns.json.parent.mkdir(parents=True, exist_ok=True)
        ns.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("eval-checkpoints", help="evaluate train-bc runs' checkpoints in a window of epochs",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="train-bc run directories (their checkpoints are pooled)")
    p.add_argument("--epochs", type=int, nargs=2, metavar=("FIRST", "LAST"), required=True,
                   help="the window of epochs, both ends included")
    p.add_argument("--episodes", type=int, default=EPISODES)
    p.add_argument("--phase", choices=["test", "val"], default=PHASE)
    p.add_argument("--json", type=Path, default=None, help="also write every number here")
    add_ray_argument(p, "each run's evaluation")
    p.set_defaults(func=_run)


__all__ = ["checkpoints_in_window", "evaluate_runs", "register", "run_sim_config"]
