"""Why online Rainbow trails its offline self: validation dense return against gradient updates.

Reads committed run results only (no training): the online runs of ``snce-nav reproduce rl-online`` (at 1 and
at 2 updates per environment step), their candidates validated every 500 episodes, and the offline runs of
``reproduce rl-offline`` (all of the dataset), validated every 2,000 updates, all on the same first 100
validation cases; and the diagnostic run of ``train-rainbow --updates-per-step 2 --episodes 5000 --test-episodes
0`` (``docs/results/runs/rl-diag``). For each group it prints the mean validation dense return and collision rate over seeds
at matched update counts (each run's last validation at or before the count) and at matched episodes, and
writes every number to ``--json``. Validation only: no test case is read.

    python benchmarks/rainbow_online_offline.py --json docs/results/rainbow-online-offline.json
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

BUDGETS = (2000, 5000, 8000, 10000, 12000, 15000, 17000, 20000, 30000, 35000)
EPISODES = (1000, 2500, 5000, 7500, 10000)


def online_runs(root: Path, pattern: str) -> dict[str, list[dict]]:
    out = {}
    for p in sorted(root.glob(pattern)):
        d = json.loads(p.read_text())
        run = d.get("run", d)
        out[p.stem] = [{"episodes": v["episode"], "updates": v["updates"], "dense": v["dense_reward_mean"],
                        "collision": v["collision_rate"], "success": v["success_rate"]} for v in run["validation"]]
    return out


def offline_runs(root: Path, pattern: str) -> dict[str, list[dict]]:
    out = {}
    for p in sorted(root.glob(pattern)):
        d = json.loads(p.read_text())
        out[p.stem] = [{"updates": v["updates"], "dense": v["dense_reward_mean"], "collision": v["collision_rate"],
                        "success": v["success_rate"]} for v in d["validation"]]
    return out


def at(runs: dict[str, list[dict]], key: str, value: int) -> dict | None:
    """Mean over the runs of each one's last validation at or before ``key`` == ``value`` (None when a run has
    none, or has not got that far)."""
    picked = []
    for vals in runs.values():
        if not vals or vals[-1][key] < value * 0.98:
            return None
        before = [v for v in vals if v[key] <= value]
        if not before:
            return None
        picked.append(before[-1])
    if not picked:
        return None
    return {"runs": len(picked), "updates": float(np.mean([v["updates"] for v in picked])),
            "dense": float(np.mean([v["dense"] for v in picked])), "dense_sd": float(np.std([v["dense"] for v in picked],
                                                                                            ddof=1)) if len(picked) > 1
            else None, "collision": float(np.mean([v["collision"] for v in picked])),
            "success": float(np.mean([v["success"] for v in picked]))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=Path("docs/results"))
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    args = ap.parse_args()
    r = args.results / "runs"
    groups = {}
    for snce in ("none", "social"):
        groups[f"online {snce}, 1 update/step"] = online_runs(r / "rl-online", f"{snce}_s*_e5000.json")
        groups[f"online {snce}, 2 updates/step"] = {
            **online_runs(r.parent / "rl-online-e10000-ups2" / "runs" / "rl-online", f"{snce}_s*_e10000_ups2.json")}
        groups[f"online {snce}, 2 updates/step, 5,000 episodes (diagnostic)"] = online_runs(
            r / "rl-diag", f"{snce}_s*_e5000_ups2.json")
        groups[f"offline {snce}, 100 % of the data"] = offline_runs(r / "rl-offline", f"{snce}_n100_s*_u20000.json")
    groups = {k: v for k, v in groups.items() if v}
    table = {}
    print("validation dense return (collision rate) at matched gradient updates, mean over runs [runs]")
    for name, runs in groups.items():
        row = {str(b): at(runs, "updates", b) for b in BUDGETS}
        table[name] = {"runs": list(runs), "by_updates": row}
        if name.startswith("online"):
            table[name]["by_episodes"] = {str(e): at(runs, "episodes", e) for e in EPISODES}
        cells = [f"{b // 1000}k: {c['dense']:.3f} ({c['collision']:.3f}) [{c['runs']}]"
                 for b, c in ((b, row[str(b)]) for b in BUDGETS) if c is not None]
        print(f"  {name}: " + "; ".join(cells))
    for name in (n for n in table if "by_episodes" in table[n]):
        cells = [f"{e}: {c['dense']:.3f} ({c['collision']:.3f}, {c['updates']:.0f} updates)"
                 for e, c in ((e, table[name]["by_episodes"][str(e)]) for e in EPISODES) if c is not None]
        print(f"  {name}, by episodes: " + "; ".join(cells))
    if args.json is not None:
        args.json.write_text(json.dumps({"command": "python benchmarks/rainbow_online_offline.py"
                                                    + (f" --json {args.json}"), "groups": table}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
