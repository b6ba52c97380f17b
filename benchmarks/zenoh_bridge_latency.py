"""Latency the Zenoh bridge adds, on loopback: DDS publisher -> zenoh_bridge -> Zenoh subscriber and back.

    .venv/bin/python benchmarks/zenoh_bridge_latency.py --samples 2000

zenoh_bridge runs as a process (router, rmw_zenoh dialect) on a private ROS_DOMAIN_ID; this process holds an
rclpy node (raw CrowdState publisher on crowd/state, raw subscriptions on crowd/state and cmd_vel, spun by
FastSpinner in a thread) and Zenoh client sessions connected to the bridge, so every figure is one clock.
One message at a time (the next goes out once the last arrived), as in lockstep:

- dds_to_zenoh: a 5-human CrowdState published on DDS until it arrives at the Zenoh subscriber;
- dds_direct: the same message until it arrives at this process's own DDS subscription (the DDS hop alone);
- bridge_added: dds_to_zenoh - dds_direct, per message (the bridge's DDS take, its put, one Zenoh hop);
- zenoh_to_dds: a Twist put on Zenoh until it arrives at the DDS subscription (through the bridge);
- zenoh_round_trip: Zenoh alone, put -> another client session that answers -> back, via the bridge's router.

Prints one JSON object with p50/p99 in ms. ``--express`` runs the bridge with ``express:=true`` (each put
written at once from its spinning thread instead of by Zenoh's transmit thread).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def percentiles(samples_ns: list[int]) -> dict[str, float]:
    a = np.asarray(samples_ns, dtype=np.float64) / 1e6
    return {"p50_ms": round(float(np.percentile(a, 50)), 4), "p99_ms": round(float(np.percentile(a, 99)), 4),
            "n": int(a.size)}


class Pinger:
    """Send one message, wait until ``arrived`` is set by a callback, record the delay."""

    def __init__(self, timeout_s: float = 5.0) -> None:
        self.arrived = threading.Event()
        self.t_arrived = 0
        self.timeout_s = timeout_s

    def mark(self, *_args) -> None:
        self.t_arrived = time.perf_counter_ns()
        self.arrived.set()

    def ping(self, send) -> int:
        self.arrived.clear()
        t0 = time.perf_counter_ns()
        send()
        if not self.arrived.wait(self.timeout_s):
            raise TimeoutError(f"a message did not arrive within {self.timeout_s:g} s")
        return self.t_arrived - t0


def main(argv=None) -> int:
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from snce_nav_msgs.msg import CrowdState

    from snce_nav.ros import cdr, names, qos
    from snce_nav.ros.processes import NodeProcess, graph_environment, random_domain_id
    from snce_nav.ros.spin import FastSpinner
    from snce_nav.zenoh import dialect as zd
    from snce_nav.zenoh.session import free_loopback_port, open_session, session_config

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--express", action="store_true", help="the bridge writes each put at once (express:=true)")
    args = p.parse_args(argv)

    domain, port = random_domain_id(), free_loopback_port()
    env = graph_environment(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]  # this process's rclpy too
    workdir = Path(tempfile.mkdtemp(prefix="zenoh_bridge_latency_"))
    bridge = NodeProcess("zenoh_bridge", [sys.executable, "-m", "zenoh_bridge", "--ros-args",
                                          "-p", f"listen:=tcp/127.0.0.1:{port}",
                                          "-p", f"express:={'true' if args.express else 'false'}"],
                         env, workdir / "bridge.log")
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    stop = threading.Event()
    sessions = []
    try:
        node = rclpy.create_node("latency_probe", context=context)
        to_zenoh, to_dds, direct = Pinger(), Pinger(), Pinger()
        pub_state = node.create_publisher(CrowdState, names.CROWD_STATE, qos.reliable(qos.COMMAND_DEPTH))
        subs = [node.create_subscription(CrowdState, names.CROWD_STATE, direct.mark, qos.reliable(qos.COMMAND_DEPTH),
                                         raw=True),
                node.create_subscription(Twist, names.CMD_VEL, to_dds.mark, qos.reliable(qos.COMMAND_DEPTH), raw=True)]
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        spinner = FastSpinner(node, executor, subs)

        def spin() -> None:
            while not stop.is_set():
                spinner.spin_once(0.01)

        threading.Thread(target=spin, daemon=True).start()
        connect = session_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
        deadline = time.monotonic() + 60
        while not sessions:
            try:
                sessions.append(open_session(connect, 1.0))
            except Exception:
                if not bridge.alive() or time.monotonic() > deadline:
                    raise RuntimeError(f"zenoh_bridge did not come up:\n{bridge.log_text()}")
                time.sleep(0.2)
        client = sessions[0]
        sessions.append(open_session(session_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]), 5.0))
        echo = sessions[1]
        state_key = zd.topic_key("rmw_zenoh", names.CROWD_STATE, "snce_nav_msgs/msg/CrowdState")
        sessions_subs = [client.declare_subscriber(state_key, to_zenoh.mark)]
        while pub_state.get_subscription_count() < 2 or subs[1].get_publisher_count() < 1:  # the bridge matched
            if time.monotonic() > deadline:
                raise RuntimeError(f"the bridge's DDS endpoints did not match:\n{bridge.log_text()}")
            time.sleep(0.05)
        state = cdr.CrowdStateData(stamp_ns=0, frame_id="map", episode_id=0, step=0, seed=1000, robot_id=0,
                                   robot=np.arange(12.0), human_ids=np.arange(1, 6, dtype=np.int32),
                                   humans=np.ones((5, 12)))
        data = cdr.encode_crowd_state(state)
        twist = cdr.encode_twist(0.5, 0.0, 0.0)
        cmd_pub = client.declare_publisher(zd.topic_key("rmw_zenoh", names.CMD_VEL, "geometry_msgs/msg/Twist"),
                                           express=True)
        attachment = zd.Attachment(1, 0, bytes(zd.GID_SIZE)).encode()
        ping_pub = client.declare_publisher("bench/ping", express=True)
        pong_pub = echo.declare_publisher("bench/pong", express=True)
        rtt = Pinger()
        sessions_subs += [echo.declare_subscriber("bench/ping", lambda s: pong_pub.put(s.payload)),
                          client.declare_subscriber("bench/pong", rtt.mark)]
        time.sleep(0.5)

        def both() -> tuple[int, int]:
            """One CrowdState: (to the Zenoh subscriber, to the direct DDS subscriber)."""
            to_zenoh.arrived.clear()
            direct.arrived.clear()
            t0 = time.perf_counter_ns()
            pub_state.publish(data)
            if not (to_zenoh.arrived.wait(5.0) and direct.arrived.wait(5.0)):
                raise TimeoutError("a CrowdState did not arrive within 5 s")
            return to_zenoh.t_arrived - t0, direct.t_arrived - t0

        figures: dict[str, list[int]] = {"dds_to_zenoh": [], "dds_direct": [], "bridge_added": [],
                                         "zenoh_to_dds": [], "zenoh_round_trip": []}
        for i in range(args.warmup + args.samples):
            via_zenoh, via_dds = both()
            back = to_dds.ping(lambda: cmd_pub.put(twist, attachment=attachment))
            round_trip = rtt.ping(lambda: ping_pub.put(b"x" * 64))
            if i >= args.warmup:
                figures["dds_to_zenoh"].append(via_zenoh)
                figures["dds_direct"].append(via_dds)
                figures["bridge_added"].append(via_zenoh - via_dds)
                figures["zenoh_to_dds"].append(back)
                figures["zenoh_round_trip"].append(round_trip)
        for sub in sessions_subs:
            sub.undeclare()
        report = {"date": time.strftime("%Y-%m-%d"), "cpus": os.cpu_count(), "message_bytes": len(data),
                  "bridge_express": args.express,
                  **{k: percentiles(v) for k, v in figures.items()}}
        print(json.dumps(report, indent=1))
        return 0
    finally:
        stop.set()
        for s in sessions:
            s.close()
        bridge.stop()
        time.sleep(0.05)
        rclpy.shutdown(context=context)


if __name__ == "__main__":
    sys.exit(main())
