"""The one-observation decisions (snce_nav/policies/single.py) against torch's, on the 500 test cases.

For each shipped imitation and Rainbow policy: the 500 test cases played one episode at a time (B = 1, what a
ROS lane and a gymnasium user run), once with the one-observation path and once with the module forward it replaces, in
process. Prints per policy whether every episode is the same (outcome, steps, return to 1e-9), the largest
difference of an action, for Rainbow the decisions whose two best actions were a near tie (decided by the module's
operations), the metrics against the model card's test figures, and the decision latency of both
paths (p50 / p99 over every decision of the first 10 cases, after 20 decisions not counted). Exits 1 if an
episode differs or the metrics are not the card's.

    python benchmarks/single_decisions.py --json docs/results/single-decisions.json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from snce_nav.eval.metrics import summarize  # noqa: E402
from snce_nav.eval.rollout import run_batch  # noqa: E402
from snce_nav.jobs.bench import decision_latency  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.sim.config import SimConfig, phase_seeds  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402

NAMES = ("bc-snce", "bc-vanilla", "bc-random", "rainbow", "rainbow-snce")
KEYS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "reward_mean")


def one_at_a_time(policy, config: SimConfig, seeds) -> list:
    return [run_batch(policy, config, [seed])[0] for seed in seeds]


def q_deviation(policy, config: SimConfig, seeds) -> dict:
    """Rainbow: along the episodes of ``seeds`` (the one-observation path deciding), the largest difference of the
    numpy Q-values to the module's, and how many decisions had their two best actions within the tie margin."""
    import torch

    from snce_nav.policies.single import observation_joint_state

    largest, ties, decisions = 0.0, 0, 0
    for seed in seeds:
        sim = CrowdSim(config)
        policy.reset(config, 1)
        obs = sim.reset([seed])
        while not sim.done[0]:
            mask = obs.human_mask[0]
            if mask.any():
                state = observation_joint_state(obs)[0]
                with torch.inference_mode():
                    module = policy.model.q_values(torch.from_numpy(state[None]), torch.from_numpy(mask[None]))[0]
                module = module.numpy()
                largest = max(largest, float(np.abs(policy.single.q_values(state, mask) - module).max()))
                top = np.sort(module)[-2:]
                ties += bool(top[1] - top[0] < policy.single.TIE)
                decisions += 1
            obs, _ = sim.step(policy.act(obs))
    return {"decisions": decisions, "largest_q_difference": largest, "tie_margin": policy.single.TIE,
            "near_ties": ties}


def compare(name: str, episodes: int) -> dict:
    config, seeds = SimConfig(), phase_seeds("test", episodes)
    policy = make_policy(name)
    if getattr(policy, "single", None) is None:
        return {"name": name, "ok": False, "error": "no one-observation path"}
    fast = one_at_a_time(policy, config, seeds)
    ties = getattr(policy.single, "exact_decisions", None)  # Rainbow: near ties decided by the module's operations
    deviation = q_deviation(policy, config, seeds) if ties is not None else None
    fast_latency = decision_latency(policy, config)
    layers, policy.single = policy.single, None
    slow = one_at_a_time(policy, config, seeds)
    torch_latency = decision_latency(policy, config)
    policy.single = layers
    same = sum(a.outcome == b.outcome and a.steps == b.steps and abs(a.ret - b.ret) < 1e-9
               for a, b in zip(fast, slow))
    action_diff = max(float(np.abs(np.asarray(a.actions) - np.asarray(b.actions)).max())
                      for a, b in zip(fast, slow) if a.steps == b.steps and a.steps > 0)
    figures = {k: summarize(fast).get(k) for k in KEYS}
    card = json.loads((REPO / "snce_nav" / "checkpoints" / f"{name}.json").read_text())["metrics"].get("test_500", {})
    card = {k: card.get(k) for k in KEYS}
    as_card = episodes == 500 and all(
        card[k] is not None and (figures[k] == card[k] if k.endswith("_rate") else abs(figures[k] - card[k]) < 1e-6)
        for k in KEYS)
    return {"name": name, "episodes": episodes, "same_episodes": same, "largest_action_difference": action_diff,
            "metrics": figures, "card": card, "as_card": as_card, "near_ties": ties,
            "q_deviation": deviation, "single_decision": fast_latency,
            "torch_decision": torch_latency, "ok": same == episodes and (as_card or episodes != 500)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help=f"policies (default: {' '.join(NAMES)})")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = []
    for name in args.names or NAMES:
        r = compare(name, args.episodes)
        results.append(r)
        if "error" in r:
            print(f"{name}: {r['error']}", flush=True)
            continue
        print(f"{name}: {r['same_episodes']}/{r['episodes']} episodes the same as torch's (largest action difference "
              f"{r['largest_action_difference']:.1e}"
              + ("" if r["near_ties"] is None else
                 f"; near ties decided exactly: {r['near_ties']}; Q-values within "
                 f"{r['q_deviation']['largest_q_difference']:.1e} of the module's over "
                 f"{r['q_deviation']['decisions']} decisions, tie margin {r['q_deviation']['tie_margin']:.0e}")
              + "); "
              f"success {r['metrics']['success_rate']:.3f} collision "
              f"{r['metrics']['collision_rate']:.3f} reward {r['metrics']['reward_mean']:.4f}"
              f"{' = card' if r['as_card'] else ' (card: ' + json.dumps(r['card']) + ')'}; decision p50/p99 "
              f"one-observation path {r['single_decision']['p50_ms']:.3f}/{r['single_decision']['p99_ms']:.3f} ms, torch "
              f"{r['torch_decision']['p50_ms']:.3f}/{r['torch_decision']['p99_ms']:.3f} ms", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps({"command": "python benchmarks/single_decisions.py" + f" --json {args.json}",
                                         "load_average": [round(x, 2) for x in os.getloadavg()],
                                         "results": results}, indent=1) + "\n")
    return 0 if all(r["ok"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
