"""Recorder completeness: publish N crowd messages at R Hz over loopback DDS, count what the bag holds.

    .venv/bin/python benchmarks/recorder_loss.py --messages 100000 --rate 1000

Real CrowdSim episodes (ORCA robot, train cases) are replayed onto crowd/state and episode/status exactly as
sim_node publishes them; recorder_node runs as its own process on a private ROS_DOMAIN_ID (localhost
discovery only) and is stopped with SIGINT, which closes the bag. Messages in the bag are counted with the
mcap package's reader. Prints one JSON object (with the recorder's closing figures); exit code 1 if any
message is missing or the recorder's figures do not add up (received = written + discarded, per topic).

The replay and the bag count are the recorder tests' own (tests/ros_support.py, test support that the shipped
package leaves out), so this script puts tests/ on sys.path.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def run(messages: int, rate: float, out: Path | None = None, keep_bag: bool = False) -> dict:
    from ros_support import count_bag_messages, prepare_episodes, replay

    from snce_nav.ros.client import GraphClient
    from snce_nav.ros.processes import NodeGraph, random_domain_id

    t = time.perf_counter()
    episodes, _ = prepare_episodes(messages)
    prepare_s = time.perf_counter() - t
    with tempfile.TemporaryDirectory(prefix="snce_nav_recbench_") as tmp:
        bag = (out or Path(tmp)) / "bag"
        graph = NodeGraph(tmp, random_domain_id(), log_dir=tmp, grace=60.0)
        client = None
        try:
            recorder = graph.start("recorder_node", {"bag": str(bag), "policy": "orca"})
            client = GraphClient("replay", graph.domain_id)
            result = replay(client.node, episodes, rate)
            time.sleep(0.5)
            code = recorder.stop(grace=60)  # SIGINT: the recorder closes its bag
        finally:
            graph.close()
            if client is not None:
                client.close()
        counts = count_bag_messages(bag)
        stored = counts.get("/crowd/state", 0) + counts.get("/episode/status", 0)
        report = {
            "published": {"messages": result.messages, "crowd_state": result.states, "episode_status": result.statuses},
            "in_bag": counts, "lost": result.messages - stored,
            "episodes": len(episodes), "target_rate_hz": rate, "achieved_rate_hz": round(result.rate_hz, 1),
            "schedule_late_max_ms": round(result.late_ms_max, 3), "publish_wall_s": round(result.wall_s, 3),
            "prepare_s": round(prepare_s, 1), "recorder_exit_code": code,
            "recorder_log_tail": recorder.log_text().strip().splitlines()[-2:],
            # the recorder's own closing figures: received = written + discarded per topic, and the reasons
            "recorder": next((json.loads(line.split("closed ", 1)[1]) for line in
                              reversed(recorder.log_text().splitlines()) if "closed {" in line), None),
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
    figures = report["recorder"] or {}
    silent = any(figures.get("received", {}).get(k, 0) != figures.get("written", {}).get(k, 0)
                 + figures.get("discarded", {}).get(k, 0) for k in ("state", "status", "clock"))
    return 0 if report["lost"] == 0 and figures and not silent else 1


if __name__ == "__main__":
    sys.exit(main())
