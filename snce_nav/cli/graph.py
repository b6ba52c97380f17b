"""``snce-nav-graph``: start sim_node, policy_node and recorder_node with their parameters (pip installs).

The pip wheels have no ``ros2 launch``; this command does what ``launch/snce_nav.launch.py`` does in a ROS 2
install: the three nodes as processes, one parameters file (``config/snce_nav.yaml`` by default) plus the
overrides given here. With ``--episodes N`` it stops the graph (SIGINT, so the recorder closes its bag) once N
episodes have ended; otherwise it runs until Ctrl-C / SIGTERM and forwards that to the nodes.
"""
from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

PACKAGE = "snce_nav"
CONFIG_NAME = "snce_nav.yaml"


def default_params_file() -> Path:
    """config/snce_nav.yaml: the source tree's, else the installed share/snce_nav/config copy."""
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / "config" / CONFIG_NAME,
                  Path(sys.prefix) / "share" / PACKAGE / "config" / CONFIG_NAME]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)) / "config" / CONFIG_NAME)
    except Exception:  # not in an ament index (plain pip install): the first two cover it
        pass
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"{CONFIG_NAME} not found; looked in {', '.join(str(c) for c in candidates)}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="snce-nav-graph", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params-file", type=Path, default=None, help="ROS 2 parameters file (default: config/snce_nav.yaml)")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default=None, help="sim_node mode")
    p.add_argument("--policy", default=None, help="policy name for policy_node")
    p.add_argument("--checkpoint", default=None, help="checkpoint for policy_node")
    p.add_argument("--phase", choices=["train", "val", "test"], default=None, help="case set")
    p.add_argument("--episodes", type=int, default=0, help="stop after this many episodes (0: run until Ctrl-C)")
    p.add_argument("--bag", type=Path, default=None, help="bag directory the recorder creates")
    p.add_argument("--noise", type=float, default=0.0,
                   help="exploration noise: policy_node's and recorder_node's action_noise (the clean command is "
                        "recorded as the label)")
    p.add_argument("--noise-seed", type=int, default=0, help="policy_node's and recorder_node's noise_seed")
    p.add_argument("--no-record", action="store_true", help="do not start recorder_node")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    p.add_argument("--log-dir", type=Path, default=None, help="write each node's output to <dir>/<node>.log")
    return p


def _overrides(args: argparse.Namespace) -> dict[str, dict[str, object]]:
    sim: dict[str, object] = {}
    policy: dict[str, object] = {}
    recorder: dict[str, object] = {}
    if args.mode:
        sim["mode"] = args.mode
    if args.phase:
        sim["phase"] = args.phase
    if args.episodes:
        sim["auto_reset"], sim["episodes"] = True, args.episodes
    sim["min_subscribers"] = 1 if args.no_record else 2  # the policy and the recorder see the first state
    if args.policy:
        policy["policy"] = recorder["policy"] = args.policy
    if args.checkpoint:
        policy["checkpoint"] = args.checkpoint
    if args.bag:
        recorder["bag"] = str(args.bag)
    if args.noise or args.noise_seed:
        for node in (policy, recorder):
            node["action_noise"], node["noise_seed"] = float(args.noise), int(args.noise_seed)
    return {"sim_node": sim, "policy_node": policy, "recorder_node": recorder}


class _EpisodeCounter:
    """Counts the episodes that ended (final EpisodeStatus), printing each one; listens through its own GraphClient."""

    def __init__(self, domain_id: int | None) -> None:
        from snce_nav_msgs.msg import EpisodeStatus

        from snce_nav.ros import names, qos
        from snce_nav.ros.client import GraphClient

        self.client = GraphClient("snce_nav_graph", domain_id)
        self.ended = 0
        self.seen: set[int] = set()
        self.client.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS, self._on_status,
                                             qos.status_history())

    def _on_status(self, msg) -> None:
        from snce_nav.data.conventions import outcome_from_status

        if msg.outcome != msg.RUNNING and msg.episode_id not in self.seen:
            self.seen.add(msg.episode_id)
            self.ended += 1
            outcome = outcome_from_status(msg.outcome, type(msg)).label
            print(f"snce-nav-graph: episode {msg.episode_id} seed {msg.seed}: {outcome} "
                  f"after {msg.steps} steps", flush=True)


def last_error(log: str) -> str:
    """The last FATAL or ERROR line of a node's log (what made it exit), without the log prefix; "" if none."""
    for line in reversed(log.strip().splitlines()):
        for level in ("[FATAL]", "[ERROR]"):
            if level in line:
                text = line.split(level, 1)[1].strip()
                return text.split("]: ", 1)[1] if text.startswith("[") and "]: " in text else text
    return ""


def main(argv: Sequence[str] | None = None) -> int:
    from snce_nav.ros.params import read_params_file
    from snce_nav.ros.processes import NodeGraph

    args = build_parser().parse_args(argv)
    if not args.no_record and args.bag is not None and args.bag.exists():
        print(f"snce-nav-graph: error: bag directory {args.bag} exists already (the recorder never overwrites a "
              "bag); pass another --bag, or remove or rename that one", file=sys.stderr)
        return 2
    params_file = args.params_file or default_params_file()
    read_params_file(params_file)  # fails on a broken YAML file before anything starts
    stop = {"signal": None}

    def on_signal(signum, _frame) -> None:
        stop["signal"] = signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    nodes = ["sim_node", "policy_node"] + ([] if args.no_record else ["recorder_node"])
    overrides = _overrides(args)
    counter = None
    with tempfile.TemporaryDirectory(prefix="snce_nav_graph_") as tmp:
        # without --log-dir the nodes log into the temporary directory, so a node that exits can be quoted
        graph = NodeGraph(tmp, args.domain_id, log_dir=args.log_dir or tmp, grace=15.0)
        try:
            counter = _EpisodeCounter(args.domain_id) if args.episodes else None  # before the first episode
            for name in nodes:
                proc = graph.start(name, overrides[name], params_files=[params_file])
                print(f"snce-nav-graph: started {name} (pid {proc.pid})", flush=True)
            while stop["signal"] is None:
                if counter is not None:
                    counter.client.spin_once(0.1)
                    if counter.ended >= args.episodes:
                        time.sleep(0.5)  # let the recorder take the last status
                        break
                else:
                    time.sleep(0.1)
                dead = graph.exited()
                if dead:
                    why = last_error(dead[0].log_text())
                    print(f"snce-nav-graph: {dead[0].name} exited with code {dead[0].proc.returncode}"
                          + (f": {why}" if why else ""), file=sys.stderr)
                    return 1
            print(f"snce-nav-graph: stopping ({'signal' if stop['signal'] else f'{args.episodes} episodes done'})",
                  flush=True)
            return 0
        finally:
            graph.close()
            if counter is not None:
                counter.client.close()


if __name__ == "__main__":
    sys.exit(main())
