"""Recorder completeness: publish N crowd messages at R Hz over loopback DDS, count what the bag holds.

    .venv/bin/python benchmarks/recorder_loss.py --messages 100000 --rate 1000

Real CrowdSim episodes (ORCA robot, train cases) are replayed onto crowd/state and episode/status exactly as
sim_node publishes them; recorder_node runs as its own process on a private ROS_DOMAIN_ID (localhost
discovery only) and is stopped with SIGINT, which closes the bag. Messages in the bag are counted with the
mcap package's reader. Prints one JSON object; exit code 1 if any message is missing.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def run(messages: int, rate: float, out: Path | None = None, keep_bag: bool = False) -> dict:
    import rclpy
    from rclpy.context import Context

    from snce_nav.ros.params import write_params_file
    from snce_nav.ros.processes import NodeProcess, graph_environment, node_command, random_domain_id
    from snce_nav.ros.replay import count_bag_messages, prepare_episodes, replay

    t = time.perf_counter()
    episodes, _ = prepare_episodes(messages)
    prepare_s = time.perf_counter() - t
    domain = random_domain_id()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    with tempfile.TemporaryDirectory(prefix="snce_nav_recbench_") as tmp:
        bag = (out or Path(tmp)) / "bag"
        params = write_params_file(Path(tmp) / "params.yaml",
                                   {"recorder_node": {"bag": str(bag), "policy": "orca"}})
        recorder = NodeProcess("recorder_node", node_command("recorder_node", params), graph_environment(domain),
                               Path(tmp) / "recorder.log")
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node("replay", context=context)
        try:
            result = replay(node, episodes, rate)
            time.sleep(0.5)
        finally:
            code = recorder.stop(grace=60)
            node.destroy_node()
            rclpy.shutdown(context=context)
        counts = count_bag_messages(bag)
        stored = counts.get("/crowd/state", 0) + counts.get("/episode/status", 0)
        report = {
            "published": {"messages": result.messages, "crowd_state": result.states, "episode_status": result.statuses},
            "in_bag": counts, "lost": result.messages - stored,
            "episodes": len(episodes), "target_rate_hz": rate, "achieved_rate_hz": round(result.rate_hz, 1),
            "schedule_late_max_ms": round(result.late_ms_max, 3), "publish_wall_s": round(result.wall_s, 3),
            "prepare_s": round(prepare_s, 1), "recorder_exit_code": code,
            "recorder_log_tail": recorder.log_text().strip().splitlines()[-2:],
        }
        if keep_bag and out is None:
            report["bag"] = None
        return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--messages", type=int, default=100_000, help="messages to publish (whole episodes, at least this many)")
    p.add_argument("--rate", type=float, default=1000.0, help="messages per second")
    p.add_argument("--out", type=Path, default=None, help="keep the bag under this folder")
    args = p.parse_args(argv)
    report = run(args.messages, args.rate, args.out)
    print(json.dumps(report, indent=1))
    return 0 if report["lost"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
