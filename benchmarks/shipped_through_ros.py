"""Every shipped policy through the ROS 2 graph, against its model card.

For each name (default: every policy with a card in ``snce_nav/checkpoints``), runs what ``make demo
POLICY=NAME`` runs: ``snce-nav evaluate --backend ros --policy NAME --episodes 500 --phase test --json ...``
(sim_node and policy_node as processes, lockstep, a private DDS domain on localhost), and compares success,
collision, timeout, navigation time and reward with the card's test figures (``metrics.test_500``), which
the in-process evaluation made. Lockstep is exact: the rates must be equal, times and returns equal to 1e-6. Prints one line per policy and
writes every figure to ``--json`` (with names given, their entries replace those of the same names in the file and
the others stay, each entry dated); exits 1 if a policy failed or differs from its card.

    python benchmarks/shipped_through_ros.py --json docs/results/shipped-through-ros.json
"""
from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CARD_DIR = Path(__file__).resolve().parent.parent / "snce_nav" / "checkpoints"
KEYS = (("success_rate", "success_rate"), ("collision_rate", "collision_rate"), ("timeout_rate", "timeout_rate"),
        ("nav_time", "nav_time"), ("reward_mean", "reward_mean"))


# the SARL expert's card holds both lookahead modes: sarl (oracle) and sarl-cv (constant velocity)
CARD_KEYS = {"sarl": ("sarl", "test_oracle"), "sarl-cv": ("sarl", "test_constant_velocity")}


def shipped_names() -> list[str]:
    """Every holonomic policy with a card and 500 test cases in it (the diff-drive ones need --kinematics)."""
    return sorted(list(CARD_KEYS) + [p.stem for p in CARD_DIR.glob("*.json")
                                     if "test_500" in json.loads(p.read_text()).get("metrics", {})
                                     and not p.stem.endswith("-unicycle")])


def card_metrics(name: str) -> dict:
    card, key = CARD_KEYS.get(name, (name, "test_500"))
    return json.loads((CARD_DIR / f"{card}.json").read_text())["metrics"][key]


def run_one(name: str, episodes: int, timeout: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "eval.json"
        env = {**os.environ, "ROS_DOMAIN_ID": str(random.randint(1, 200)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        cmd = [sys.executable, "-m", "snce_nav.cli.main", "evaluate", "--backend", "ros", "--policy", name,
               "--episodes", str(episodes), "--phase", "test", "--json", str(out), "--no-progress"]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
        except subprocess.TimeoutExpired:
            return {"name": name, "ok": False, "error": f"no result in {timeout:.0f} s"}
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not out.is_file():
            return {"name": name, "ok": False, "error": (proc.stderr.strip().splitlines() or ["(no output)"])[-1]}
        return {"name": name, "wall_s": round(wall, 1), "summary": json.loads(out.read_text())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="policies (default: every shipped one with a card)")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per policy")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results, bad = [], 0
    for name in args.names or shipped_names():
        r = run_one(name, args.episodes, args.timeout)
        if "summary" in r:
            card = card_metrics(name)
            s = r["summary"]
            r["card"] = {k: card.get(c) for k, c in KEYS}
            r["ros"] = {k: s.get(k) for k, _ in KEYS}
            # the rates must be equal; times and returns to 1e-6 (the graph carries states as CDR doubles
            # through a few more operations, so returns may differ in the ninth digit)
            r["ok"] = args.episodes == 500 and all(
                r["card"][k] is not None and r["ros"][k] is not None
                and (r["card"][k] == r["ros"][k] if k.endswith("_rate") else abs(r["card"][k] - r["ros"][k]) < 1e-6)
                for k, _ in KEYS)
            print(f"{name}: through ROS success {r['ros']['success_rate']:.3f} collision {r['ros']['collision_rate']:.3f} "
                  f"reward {r['ros']['reward_mean']:.4f} in {r['wall_s']} s; card {r['card']['success_rate']:.3f} / "
                  f"{r['card']['collision_rate']:.3f} / {r['card']['reward_mean']:.4f}: "
                  f"{'equal' if r['ok'] else 'DIFFERENT'}", flush=True)
        else:
            print(f"{name}: FAILED: {r['error']}", flush=True)
        bad += not r["ok"]
        r["date"] = time.strftime("%Y-%m-%d %H:%M")
        results.append(r)
    if args.json is not None:
        # names given: their entries replace the file's ones of the same names, the others are kept (each entry
        # has its date)
        kept = []
        if args.names and args.json.is_file():
            kept = [r for r in json.loads(args.json.read_text()).get("results", []) if r["name"] not in args.names]
        args.json.write_text(json.dumps({"command": "python benchmarks/shipped_through_ros.py [NAME ...]"
                                         + (f" --json {args.json}"), "episodes": args.episodes,
                                         "results": sorted(kept + results, key=lambda r: r["name"])},
                                        indent=1) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
