"""A realtime run through the standard robot interface: does the policy keep up without waiting on the sim?

    .venv/bin/python benchmarks/standard_realtime.py --policy bc-snce --episodes 20
    .venv/bin/python benchmarks/standard_realtime.py --policy sarl-unicycle --kinematics unicycle

sim_node runs in ``mode:=realtime`` (one step per dt of wall time: 4 Hz at CrowdNav's dt = 0.25 s) with
``interface:=standard``; policy_node reads odom, goal_pose and people and commands at ``control_rate`` Hz
(default 10) from the latest inputs, never waiting for the simulator; neither knows the other. Both run as
processes on a private ROS_DOMAIN_ID (localhost discovery only); sim_node runs the phase's first cases one
after another. The episodes' outcomes come from episode/status. Prints one JSON object: success /
collision / timeout over the episodes, their seeds and times, and the policy node's decision latency.
Optional sensor realism: ``--people-noise``, ``--people-range``, ``--people-dropout``.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    from snce_nav_msgs.msg import EpisodeStatus

    from snce_nav.data.conventions import outcome_from_status
    from snce_nav.ros import names, qos
    from snce_nav.ros.client import GraphClient
    from snce_nav.ros.params import sim_config_to_values
    from snce_nav.ros.processes import DISCOVERY_RANGE, NodeGraph, random_domain_id
    from snce_nav.sim.config import SimConfig
    from snce_nav.sim.episode import Outcome

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default="bc-snce")
    p.add_argument("--kinematics", default="holonomic")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--phase", default="test")
    p.add_argument("--control-rate", type=float, default=10.0)
    p.add_argument("--people-noise", type=float, default=0.0)
    p.add_argument("--people-range", type=float, default=0.0)
    p.add_argument("--people-dropout", type=float, default=0.0)
    args = p.parse_args(argv)
    import os

    os.environ[DISCOVERY_RANGE] = "LOCALHOST"
    config = SimConfig(kinematics=args.kinematics)
    sim_values = sim_config_to_values(config)
    results: list[tuple[int, Outcome, float]] = []
    with tempfile.TemporaryDirectory(prefix="snce_nav_rt_") as tmp:
        work = Path(tmp)
        graph = NodeGraph(work, random_domain_id(), log_dir=work)
        client = None
        try:
            stats_file = work / "policy_stats.json"
            graph.start("policy_node", {**sim_values, "policy": args.policy, "interface": "standard",
                                        "control_rate": args.control_rate, "stats_file": str(stats_file),
                                        "use_sim_time": False})
            client = GraphClient("realtime_probe", graph.domain_id)
            done: dict[int, tuple[int, Outcome, float]] = {}

            def on_status(msg: EpisodeStatus) -> None:
                outcome = outcome_from_status(msg.outcome, EpisodeStatus)
                if outcome is not Outcome.RUNNING:
                    done[int(msg.episode_id)] = (int(msg.seed), outcome, float(msg.time))
            client.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS, on_status, qos.status_history())
            client.spin_until(lambda: client.node.count_publishers(names.CMD_VEL) >= 1, 120, "policy_node",
                              list(graph.processes.values()))
            client.spin_for(1.0)
            graph.start("sim_node", {**sim_values, "mode": "realtime", "interface": "standard",
                                     "phase": args.phase, "episodes": args.episodes, "min_subscribers": 1,
                                     "people_noise": args.people_noise, "people_range": args.people_range,
                                     "people_dropout": args.people_dropout})
            t0 = time.monotonic()
            limit = args.episodes * (config.time_limit + 5.0) + 60
            client.spin_until(lambda: len(done) >= args.episodes, limit, f"{args.episodes} realtime episodes",
                              list(graph.processes.values()))
            wall = time.monotonic() - t0
        finally:
            graph.close()
            if client is not None:
                client.close()
        results = [done[k] for k in sorted(done)][:args.episodes]
        figures = json.loads(stats_file.read_text()) if stats_file.exists() else {}
    n = len(results)
    count = {o.label: sum(r[1] is o for r in results) for o in (Outcome.SUCCESS, Outcome.COLLISION, Outcome.TIMEOUT)}
    out = {"policy": args.policy, "kinematics": args.kinematics, "episodes": n, "phase": args.phase,
           "sim_rate_hz": 1 / config.dt, "control_rate_hz": args.control_rate,
           "sensor": {"people_noise": args.people_noise, "people_range": args.people_range,
                      "people_dropout": args.people_dropout},
           **{f"{k}_rate": v / n for k, v in count.items()},
           "episodes_detail": [{"seed": s, "outcome": o.label, "time": t} for s, o, t in results],
           "wall_s": round(wall, 1), "policy_node": figures}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
