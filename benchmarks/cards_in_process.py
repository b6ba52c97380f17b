"""Every shipped policy's model card against an in-process evaluation of the 500 test cases, now.

What ``snce-nav evaluate --policy NAME --episodes 500`` gives (the batched runner, B = 500), compared with the
card's test figures (``metrics.test_500``; the SARL card's ``test_oracle`` and ``test_constant_velocity`` for
``sarl`` and ``sarl-cv``): the rates must be equal, navigation time and reward to 1e-9. A change to how a policy
computes its decisions (the lookahead's chunks, the joint state's arithmetic) must leave every row equal. Prints
one line per policy and the wall time of its evaluation; exits 1 if a figure differs.

    python benchmarks/cards_in_process.py --json docs/results/cards-in-process.json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.shipped_through_ros import KEYS, card_metrics, shipped_names  # noqa: E402
from snce_nav.eval.metrics import summarize  # noqa: E402
from snce_nav.eval.rollout import run_episodes  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.sim.config import SimConfig, phase_seeds  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="policies (default: every shipped one with a card)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = []
    for name in args.names or shipped_names():
        t0 = time.perf_counter()
        summary = summarize(run_episodes(make_policy(name), SimConfig(), phase_seeds("test", 500)))
        wall = time.perf_counter() - t0
        card = card_metrics(name)
        now = {k: summary.get(k) for k, _ in KEYS}
        was = {k: card.get(c) for k, c in KEYS}
        ok = all(was[k] is not None and (now[k] == was[k] if k.endswith("_rate") else abs(now[k] - was[k]) < 1e-9)
                 for k, _ in KEYS)
        results.append({"name": name, "now": now, "card": was, "equal": ok, "wall_s": round(wall, 2)})
        print(f"{name}: success {now['success_rate']:.3f} collision {now['collision_rate']:.3f} nav time "
              f"{now['nav_time']:.3f} reward {now['reward_mean']:.4f} in {wall:.1f} s: "
              f"{'equal to its card' if ok else 'DIFFERENT from its card ' + json.dumps(was)}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps({"command": f"python benchmarks/cards_in_process.py --json {args.json}",
                                         "load_average": [round(x, 2) for x in os.getloadavg()],
                                         "results": results}, indent=1) + "\n")
    return 0 if all(r["equal"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
