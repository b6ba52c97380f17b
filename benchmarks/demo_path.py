"""The demonstration path, measured end to end: noisy SARL demonstrations recorded through the ROS 2 graph
train bc-snce as well as the same number collected in process.

    python benchmarks/demo_path.py [--episodes 1000] [--seeds 0 1 2] [--json docs/results/demo-path.json]

Steps (each skipped when its output is there, so a killed run goes on where it stopped):

1. ``snce-nav evaluate --backend ros --policy sarl --phase train --episodes N --noise 0.2 --noise-seed 0
   --record data/demos/ros_sarl_train_<N>_n0.2``: sim_node, policy_node (action_noise 0.2, the clean command
   on expert/cmd_vel) and recorder_node in lockstep; the bag the recorder writes is the dataset.
2. ``snce-nav collect --policy sarl --phase train --episodes N --noise 0.2 --out
   data/demos/collect_sarl_train_<N>_n0.2``: the same cases in process (collect's default noise stream, the one
   the shipped datasets were made with, so the two datasets share the cases, not the noise draws).
3. ``snce-nav train-bc --preset ours --data BAG --demos N --seed S --eval-last 1 --out
   runs/bag-path/<ros|collect>_ours_d<N>_s<S>``: the shipped bc-snce recipe on each dataset, its final
   checkpoint evaluated once on the 500 test cases.

Prints the table (collision and success rates over seeds and cases with the 95 % bootstrap interval of
``snce_nav.eval.stats``, and the paired difference graph - collect) and writes it as JSON.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from snce_nav.eval.stats import bootstrap_interval, paired_difference

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "snce_nav.cli.main"]
NOISE = 0.2


def _run(cmd: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    print("$ snce-nav " + " ".join(cmd), flush=True)
    with log.open("w") as f:
        if subprocess.run([*CLI, *cmd], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode != 0:
            sys.exit(f"demo_path: `snce-nav {' '.join(cmd)}` failed; see {log}")


def _bags(episodes: int) -> dict[str, Path]:
    tag = f"{episodes // 1000}k" if episodes % 1000 == 0 else str(episodes)
    return {"ros": Path(f"data/demos/ros_sarl_train_{tag}_n{NOISE:g}"),
            "collect": Path(f"data/demos/collect_sarl_train_{tag}_n{NOISE:g}")}


def make(episodes: int, seeds: list[int], runs: Path) -> dict[str, list[Path]]:
    bags = _bags(episodes)
    if not (ROOT / bags["ros"] / "metadata.yaml").is_file():
        _run(["evaluate", "--backend", "ros", "--policy", "sarl", "--phase", "train", "--episodes", str(episodes),
              "--noise", str(NOISE), "--noise-seed", "0", "--record", str(bags["ros"]), "--no-progress",
              "--json", str(runs / "ros_record.json")], ROOT / runs / "ros_record.log")
    if not (ROOT / bags["collect"] / "metadata.yaml").is_file():
        _run(["collect", "--policy", "sarl", "--phase", "train", "--episodes", str(episodes), "--noise", str(NOISE),
              "--out", str(bags["collect"]), "--no-progress"], ROOT / runs / "collect.log")
    out: dict[str, list[Path]] = {}
    for arm, bag in bags.items():
        out[arm] = []
        for s in seeds:
            run = runs / f"{arm}_ours_d{episodes}_s{s}"
            if not (ROOT / run / "run.json").is_file():
                _run(["train-bc", "--preset", "ours", "--data", str(bag), "--demos", str(episodes), "--seed", str(s),
                      "--eval-last", "1", "--no-progress", "--out", str(run)], ROOT / f"{run}.log")
            out[arm].append(run)
    return out


def _outcomes(run: Path) -> np.ndarray:
    """(1, C) outcome letters of the final checkpoint on the test cases."""
    card = json.loads((ROOT / run / "run.json").read_text())
    if card["args"].get("eval_phase") != "test":
        sys.exit(f"demo_path: {run} was evaluated on {card['args'].get('eval_phase')}, not test")
    return np.array([list(card["cases"]["outcome"][-1])])


def summarize(runs: dict[str, list[Path]]) -> dict:
    table: dict = {"arms": {}, "runs": {arm: [str(r) for r in rs] for arm, rs in runs.items()}}
    letters = {arm: np.stack([_outcomes(r) for r in rs]) for arm, rs in runs.items()}  # (S, 1, C)
    for arm, x in letters.items():
        table["arms"][arm] = {k: bootstrap_interval((x == c).astype(float)).to_dict()
                              for k, c in (("collision", "C"), ("success", "S"))}
        table["arms"][arm]["collision_per_seed"] = (x == "C").mean(axis=(1, 2)).tolist()
    table["difference_ros_minus_collect"] = {
        k: paired_difference((letters["ros"] == c).astype(float), (letters["collect"] == c).astype(float)).to_dict()
        for k, c in (("collision", "C"), ("success", "S"))}
    return table


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--runs", type=Path, default=Path("runs/bag-path"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    table = {"episodes": args.episodes, "seeds": args.seeds, "noise": NOISE,
             **summarize(make(args.episodes, args.seeds, args.runs))}
    fmt = lambda d: f"{100 * d['mean']:.2f} % [{100 * d['lo']:.2f}, {100 * d['hi']:.2f}]"  # noqa: E731
    print(f"| data ({args.episodes} SARL demos, noise {NOISE:g}) | collision (test) | success (test) |")
    print("|---|---|---|")
    for arm, label in (("ros", "recorded through the ROS graph"), ("collect", "snce-nav collect")):
        a = table["arms"][arm]
        print(f"| {label} | {fmt(a['collision'])} | {fmt(a['success'])} |")
    d = table["difference_ros_minus_collect"]
    print(f"| graph - collect (paired) | {fmt(d['collision'])} | {fmt(d['success'])} |")
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
