"""Lockstep evaluation through ROS vs in process: env-steps/s, policy decision latency, per-seed equality.

    .venv/bin/python benchmarks/ros_lockstep.py --policy orca --episodes 50 --phase test

sim_node and policy_node run as processes on a private ROS_DOMAIN_ID (localhost discovery only), exactly as
`snce-nav evaluate --backend ros` runs them; the same seeds then run in process. Prints one JSON object;
exit code 1 if any episode differs (outcome, time, return, robot path or actions).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main(argv=None) -> int:
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.policies.registry import make_policy
    from snce_nav.ros.backend import evaluate_ros
    from snce_nav.sim.config import SimConfig, phase_seeds

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default="orca")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--phase", default="test")
    p.add_argument("--stamped", action="store_true", help="cmd_vel as TwistStamped")
    args = p.parse_args(argv)
    config = SimConfig()
    seeds = phase_seeds(args.phase, args.episodes)
    ros, stats = evaluate_ros(args.policy, config, seeds, phase=args.phase, stamped=args.stamped)
    t = time.perf_counter()
    ref = run_episodes(make_policy(args.policy), config, seeds, phase=args.phase)
    inproc_s = time.perf_counter() - t
    differ = [a.seed for a, b in zip(ros, ref)
              if (a.outcome, a.time, a.ret) != (b.outcome, b.time, b.ret)
              or not np.array_equal(a.robot_path, b.robot_path) or not np.array_equal(a.actions, b.actions)]
    report = {"policy": args.policy, "episodes": len(seeds), "seeds": [seeds[0], seeds[-1]], **stats.to_dict(),
              "inproc_env_steps_per_s (batched)": round(sum(r.steps for r in ref) / inproc_s, 1),
              "per_seed_equal": len(seeds) - len(differ), "differing_seeds": differ,
              "summary_equal": summarize(ros) == summarize(ref)}
    print(json.dumps(report, indent=1))
    return 0 if not differ else 1


if __name__ == "__main__":
    sys.exit(main())
