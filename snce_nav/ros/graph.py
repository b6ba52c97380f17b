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
    return {"sim_node": sim, "policy_node": policy, "recorder_node": recorder}


def _episode_counter(domain_id: int | None):
    """A GraphClient that counts the episodes that ended (final EpisodeStatus) and prints each one."""
    from snce_nav_msgs.msg import EpisodeStatus

    from snce_nav.data.conventions import outcome_from_status
    from snce_nav.ros import names, qos
    from snce_nav.ros.client import GraphClient

    class EpisodeCounter(GraphClient):
        def __init__(self) -> None:
            super().__init__("snce_nav_graph", domain_id)
            self.ended = 0
        self.seen: set[int] = set()
        self.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS, self._on_status, qos.status_history())

    def _on_status(self, msg) -> None:
        if msg.outcome != msg.RUNNING and msg.episode_id not in self.seen:
            self.seen.add(msg.episode_id)
            self.ended += 1
            outcome = outcome_from_status(msg.outcome, EpisodeStatus).label
            print(f"snce-nav-graph: episode {msg.episode_id} seed {msg.seed}: {outcome} "
                  f"after {msg.steps} steps", flush=True)

    def spin_once(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def main(argv: Sequence[str] | None = None) -> int:
    from snce_nav.ros.params import read_params_file, write_params_file
    from snce_nav.ros.processes import NodeProcess, graph_environment, node_command, stop_all

    args = build_parser().parse_args(argv)
    params_file = args.params_file or default_params_file()
    read_params_file(params_file)  # fails on a broken YAML file before anything starts
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # the listener below, like the nodes
    env = graph_environment(args.domain_id)
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    stop = {"signal": None}

    def on_signal(signum, _frame) -> None:
        stop["signal"] = signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    nodes = ["sim_node", "policy_node"] + ([] if args.no_record else ["recorder_node"])
    processes: list[NodeProcess] = []
    counter = None
    with tempfile.TemporaryDirectory(prefix="snce_nav_graph_") as tmp:
        overrides = _overrides(args)
        override_sections = [n for n, v in overrides.items() if v and n in nodes]
        override_file = write_params_file(Path(tmp) / "overrides.yaml",
                                          {f"/**/{n}": overrides[n] for n in override_sections})
        if args.log_dir:
            args.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            counter = _EpisodeCounter(args.domain_id) if args.episodes else None  # before the first episode
            for name in nodes:
                cmd = node_command(name, params_file)
                if overrides.get(name) and name in override_sections:
                    cmd += ["--params-file", str(override_file)]
                log = args.log_dir / f"{name}.log" if args.log_dir else None
                processes.append(NodeProcess(name, cmd, env, log))
                print(f"snce-nav-graph: started {name} (pid {processes[-1].pid})", flush=True)
            while stop["signal"] is None:
                if counter is not None:
                    counter.spin_once(0.1)
                    if counter.ended >= args.episodes:
                        time.sleep(0.5)  # let the recorder take the last status
                        break
                else:
                    time.sleep(0.1)
                dead = [p for p in processes if not p.alive()]
                if dead:
                    print(f"snce-nav-graph: {dead[0].name} exited with code {dead[0].proc.returncode}",
                          file=sys.stderr)
                    return 1
            print(f"snce-nav-graph: stopping ({'signal' if stop['signal'] else f'{args.episodes} episodes done'})",
                  flush=True)
            return 0
        finally:
            stop_all(processes, grace=15.0)
            if counter is not None:
                counter.close()


if __name__ == "__main__":
    sys.exit(main())
