"""``snce-nav eval-checkpoints``: evaluate the checkpoints of train-bc runs inside a window of epochs.

    snce-nav eval-checkpoints runs/reproduce/social_..._s0 runs/reproduce/social_..._s1 --epochs 90 135

train-bc (and so ``snce-nav reproduce``) evaluates the last 10 checkpoints of a run. This command applies
the same protocol (each checkpoint on the cases of ``--phase``, mean ± std over the checkpoints, pooled
over the runs given) to any window of epochs, for example the epochs before a learning-rate schedule
first changes the rate. It prints a table and, with ``--json``, writes every number.
"""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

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


def evaluate_runs(run_dirs: list[Path], first: int, last: int, episodes: int = 500, phase: str = "test") -> dict:
    from snce_nav.learn.bc import evaluate_checkpoints
    from snce_nav.learn.reproduce import pool_checkpoints

    if first > last:
        raise ValueError(f"--epochs {first} {last}: the first epoch is after the last")
    windows = [checkpoints_in_window(Path(d), first, last) for d in run_dirs]  # every check before any episode
    runs = [{"run": str(d), **evaluate_checkpoints(paths, episodes, phase)} for d, paths in zip(run_dirs, windows)]
    return {"epochs": [first, last], "phase": phase, "episodes": episodes, "runs": runs,
            "pooled": pool_checkpoints(runs)}


def _run(ns: argparse.Namespace) -> int:
    out = evaluate_runs([Path(d) for d in ns.runs], ns.epochs[0], ns.epochs[1], ns.episodes, ns.phase)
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
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--phase", choices=["test", "val"], default="test")
    p.add_argument("--json", type=Path, default=None, help="also write every number here")
    p.set_defaults(func=_run)


__all__ = ["checkpoints_in_window", "evaluate_runs", "register"]
