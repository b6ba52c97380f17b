"""``snce-nav serve``: the headless side of a remote evaluation, reachable over one Zenoh endpoint.

Two simulators behind the endpoint, in ROS 2's Zenoh dialect either way:

- ``--sim ros`` (default for one lane): lockstep sim_node (``auto_reset`` off), policy_node with
  ``--policy``, and the zenoh_bridge node as the Zenoh router listening on ``--listen``, as processes on a
  private random ROS_DOMAIN_ID with discovery on this host only. With ``--lanes K`` > 1: K sim_nodes (and
  policy_nodes) in the namespaces /lane0 .. /lane{K-1}, all behind the one bridge.
- ``--sim batched`` (default for several lanes): this process is the router and serves K lanes of one
  batched simulator itself (``snce_nav.zenoh.lanes``), with ``--policy`` batched over the lanes.

SIGINT or SIGTERM stops everything it started. The endpoint defaults to ``tcp/127.0.0.1:7447``; one beyond
loopback is refused unless ``--allow-remote`` (then protect it: docs/zenoh.md, TLS or user/password in the
``--zenoh-config`` file).

``snce_nav.zenoh.serve_process.ServeProcess`` starts this command as a child process (the zenoh evaluation
backend without an endpoint).
"""
from __future__ import annotations

import argparse
import json
import signal
import tempfile
import threading
from pathlib import Path

from snce_nav.errors import SnceNavError
from snce_nav.sim.config import Phase, SimConfig
from snce_nav.zenoh.serve_process import DEFAULT_LISTEN, SIMS, default_sim


def register(subparsers: argparse._SubParsersAction) -> None:
    from snce_nav.flags import add_sim_arguments

    p = subparsers.add_parser("serve", help="serve the simulator (and optionally the policy) over Zenoh, headless")
    p.add_argument("--listen", default=None,
                   help="Zenoh endpoint to listen on (loopback unless --allow-remote; default: the --zenoh-config "
                        f"file's endpoints, else {DEFAULT_LISTEN})")
    p.add_argument("--policy", default=None, help="run this policy next to the simulator (placement a); "
                                                  "without it the client sends cmd_vel (placement b)")
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint (state_dict) for --policy")
    p.add_argument("--lanes", type=int, default=1, help="independent episode lanes (/lane0 .. when > 1)")
    p.add_argument("--sim", choices=SIMS, default=None,
                   help="ros: sim_node (+ policy_node) behind the zenoh_bridge node; batched: one batched "
                        "simulator in this process (default: ros for one lane, batched for more)")
    p.add_argument("--phase", default="test", choices=[x.value for x in Phase], help="phase of seed -1 resets")
    p.add_argument("--dialect", default="rmw_zenoh", choices=("rmw_zenoh", "ros2dds"), help="Zenoh key dialect")
    p.add_argument("--domain-id", type=int, default=0, help="ROS domain id written in the rmw_zenoh keys")
    p.add_argument("--reply-timeout", type=float, default=0.5, help="lockstep: publish an unanswered state again "
                                                                    "after this many seconds")
    p.add_argument("--abort-after", type=float, default=10.0, help="lockstep: end an episode ABORTED after this "
                                                                   "many seconds without a step (<= 0: never)")
    p.add_argument("--owner-timeout", type=float, default=30.0,
                   help="free a lane after this many seconds without a reset or command from the client that owns "
                        "it (at once when that client's session goes)")
    p.add_argument("--allow-remote", action="store_true", help="allow a listen endpoint beyond loopback")
    p.add_argument("--zenoh-config", type=Path, default=None, help="JSON5 Zenoh config (TLS, user/password)")
    p.add_argument("--log-dir", type=Path, default=None, help="--sim ros: write each node's log here")
    add_sim_arguments(p)
    p.set_defaults(func=cmd_serve)


def listen_endpoints(args: argparse.Namespace) -> list[str] | None:
    """--listen; without it, None when --zenoh-config is given (the file's listen endpoints, e.g. a tls/...
    one, stand: a default must not replace them), else the default endpoint."""
    if args.listen is not None:
        return [args.listen]
    return None if args.zenoh_config is not None else [DEFAULT_LISTEN]


def listen_label(args: argparse.Namespace) -> str:
    endpoints = listen_endpoints(args)
    return ", ".join(endpoints) if endpoints else f"the listen endpoints of {args.zenoh_config}"


def exposed_text(args: argparse.Namespace, sim: str) -> str:
    """What a stranger who reaches an unprotected endpoint of this serve can do."""
    topics = "crowd/state and episode/status" + (", odom and crowd/markers" if sim == "ros" else "")
    drive = "" if args.policy else ", publish cmd_vel that steps the episodes"
    return (f"read every lane's {topics}, reset the lanes through crowd/reset{drive}, read the serve's stats, "
            "and put, get or subscribe any other key through this Zenoh router")


def warn_if_exposed(args: argparse.Namespace, sim: str, config=None) -> None:
    """--allow-remote on an endpoint that neither mutual TLS nor user/password protects: say what is open."""
    from snce_nav.zenoh.session import exposure_warning, session_config, unprotected_endpoints

    if config is None:  # --sim ros: the bridge opens the session; the same config, checked here first
        config = session_config(mode="router", listen=listen_endpoints(args), config_file=args.zenoh_config,
                                allow_remote=args.allow_remote)
    open_to_all = unprotected_endpoints(config, "router")
    if open_to_all:
        print(exposure_warning(open_to_all, exposed_text(args, sim)), flush=True)


class _Stop:
    """SIGINT/SIGTERM set an event instead of raising, so the loop ends cleanly and children are stopped."""

    def __init__(self) -> None:
        self.event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.event.set())


def cmd_serve(args: argparse.Namespace) -> int:
    from snce_nav.flags import sim_config_from_args

    if args.lanes < 1:
        raise ValueError(f"--lanes must be >= 1, got {args.lanes}")
    config = sim_config_from_args(args)
    stop = _Stop()
    if (args.sim or default_sim(args.lanes)) == "batched":
        return serve_batched(args, config, stop.event)
    return serve_ros(args, config, stop.event)


def serve_batched(args: argparse.Namespace, config: SimConfig, stop: threading.Event) -> int:
    from snce_nav.zenoh.lanes import LaneServer
    from snce_nav.zenoh.session import open_session, session_config

    policy = None
    if args.policy is not None:
        from snce_nav.policies.registry import make_policy

        policy = make_policy(args.policy, args.checkpoint)
    zenoh_config = session_config(mode="router", listen=listen_endpoints(args), config_file=args.zenoh_config,
                                  allow_remote=args.allow_remote)
    warn_if_exposed(args, "batched", zenoh_config)
    session = open_session(zenoh_config)
    server = None
    try:
        server = LaneServer(session, config, args.lanes, policy=policy, dialect=args.dialect,
                            domain_id=args.domain_id, phase=args.phase, reply_timeout=args.reply_timeout,
                            abort_after=args.abort_after, owner_timeout=args.owner_timeout,
                            log=lambda text: print(text, flush=True))
        placement = f"policy '{args.policy}' here" if policy is not None else "policy on the client (cmd_vel)"
        print(f"serving {args.lanes} lane(s) of the batched simulator on {listen_label(args)} ({placement}); "
              "SIGINT/SIGTERM stops", flush=True)
        server.run(stop)
        print(f"figures: {json.dumps(server.figures())}", flush=True)
    finally:
        if server is not None:
            server.close()
        session.close()
    return 0


def serve_ros(args: argparse.Namespace, config: SimConfig, stop: threading.Event) -> int:
    from snce_nav.ros.params import sim_config_to_values
    from snce_nav.ros.processes import NodeGraph, random_domain_id
    from snce_nav.zenoh.wire import lane_namespace

    warn_if_exposed(args, "ros")
    with tempfile.TemporaryDirectory(prefix="snce_nav_serve_") as tmp:
        graph = NodeGraph(tmp, random_domain_id(), log_dir=args.log_dir or tmp)
        try:
            sim_values = sim_config_to_values(config)
            namespaces = [lane_namespace(k, args.lanes) for k in range(args.lanes)]
            for k, ns in enumerate(namespaces):
                remaps = [f"__ns:={ns}"] if ns else []
                # the bridge is one subscriber of crowd/state, policy_node (placement a) the other
                graph.start("sim_node", {**sim_values, "mode": "lockstep", "auto_reset": False, "phase": args.phase,
                                         "publish_clock": False, "publish_odom": False,
                                         "min_subscribers": 2 if args.policy else 1,
                                         "reply_timeout": args.reply_timeout, "abort_after": args.abort_after},
                            name=f"sim_node{k}", remaps=remaps)
                if args.policy:
                    graph.start("policy_node", {**sim_values, "policy": args.policy,
                                                "checkpoint": str(args.checkpoint or ""), "stale_after": -1.0},
                                name=f"policy_node{k}", remaps=remaps)
            bridge = {"zenoh_mode": "router", "dialect": args.dialect,
                      "domain_id": args.domain_id, "namespaces": ",".join(ns or "/" for ns in namespaces),
                      "allow_remote": args.allow_remote, "owner_timeout": args.owner_timeout}
            if listen_endpoints(args) is not None:  # else the bridge takes the --zenoh-config file's
                bridge["listen"] = ",".join(listen_endpoints(args))
            if args.zenoh_config is not None:
                bridge["zenoh_config"] = str(args.zenoh_config)
            graph.start("zenoh_bridge", bridge)
            print(f"serving {args.lanes} lane(s): sim_node{' + policy_node' if args.policy else ''} behind the "
                  f"zenoh_bridge on {listen_label(args)} (ROS_DOMAIN_ID {graph.domain_id}); SIGINT/SIGTERM stops",
                  flush=True)
            while not stop.wait(0.1):
                dead = graph.exited()
                if dead:
                    tail = dead[0].log_text().strip().splitlines()[-1:] or ["(no output)"]
                    raise SnceNavError(f"{dead[0].name} exited with code {dead[0].proc.returncode}: {tail[0]}")
        finally:
            graph.close()
    return 0
