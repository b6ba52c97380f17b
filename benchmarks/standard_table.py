"""The standard-interface tables of docs/ros.md, from the evaluation JSON in docs/results/standard/.

    .venv/bin/python benchmarks/standard_table.py [DIR]

Each ``ros_standard_<policy>_test500_<condition>.json`` is the output of
``snce-nav evaluate --backend ros --interface standard --policy <policy> [--kinematics unicycle]
--episodes 500 --json ...`` (``exact``: no sensor options; ``noise0.05_range4_drop0.1``: ``--people-noise 0.05
--people-range 4 --people-dropout 0.1``); ``inproc_<policy>_test500.json`` the same cases in process
(``snce-nav evaluate --policy <policy> --episodes 500 --json ...``). Prints, per run: success, collision and
timeout with 95 % bootstrap intervals over the cases (``snce_nav.eval.stats``), navigation time and reward,
and for exact runs how many episodes end as in process (outcome, and outcome and step).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from snce_nav.eval.stats import bootstrap_interval


def _rate(episodes: list[dict], outcome: str) -> str:
    hit = np.array([[[e["outcome"] == outcome for e in episodes]]], dtype=np.float64)
    i = bootstrap_interval(hit)
    return f"{100 * i.mean:.1f} [{100 * i.lo:.1f}, {100 * i.hi:.1f}]"


def main() -> int:
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/standard")
    print("| policy | robot | people | success % | collision % | timeout % | nav time (s) | reward | ends as in process |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in sorted(folder.glob("ros_standard_*_test500_*.json")):
        run = json.loads(path.read_text())
        condition = path.stem.split("_test500_")[1]
        eps = run["per_episode"]
        same = ""
        ref = folder / f"inproc_{run['policy']}_test500.json"
        if condition == "exact" and ref.is_file():
            want = json.loads(ref.read_text())["per_episode"]
            outcome = sum(a["outcome"] == b["outcome"] for a, b in zip(eps, want))
            step = sum(a["outcome"] == b["outcome"] and a["steps"] == b["steps"] for a, b in zip(eps, want))
            same = f"{outcome}/{len(eps)} outcomes, {step}/{len(eps)} also the step"
        people = "exact" if condition == "exact" else "noise 0.05 m, range 4 m, dropout 0.1"
        print(f"| {run['policy']} | {run['sim_config']['kinematics']} | {people} | {_rate(eps, 'success')} | {_rate(eps, 'collision')} | "
              f"{_rate(eps, 'timeout')} | {run['nav_time']:.2f} | {run['reward_mean']:.3f} | {same} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
