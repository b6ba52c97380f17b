"""DDS of the node processes stays on the loopback interface: the processes NodeGraph starts bind every UDP
and TCP socket to 127.0.0.1 (a Fast DDS profile), unless the user configured DDS themselves."""
from __future__ import annotations

import os
import socket
import struct
from pathlib import Path

import pytest

from snce_nav.ros.processes import DISCOVERY_RANGE, PROFILES_VARIABLES, graph_environment


def bound_addresses(pid: int) -> list[tuple[str, str, int]]:
    """(table, address, port) of every inet socket process ``pid`` holds, from /proc/PID/fd and /proc/net."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table in ("udp", "udp6", "tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] not in inodes:
                continue
            hex_ip, hex_port = fields[1].split(":")
            raw = b"".join(struct.pack("<I", int(hex_ip[i:i + 8], 16)) for i in range(0, len(hex_ip), 8))
            family = socket.AF_INET if len(raw) == 4 else socket.AF_INET6
            out.append((table, socket.inet_ntop(family, raw), int(hex_port, 16)))
    return out


def test_the_environment_keeps_what_the_user_configured(tmp_path):
    env = graph_environment(7, base={})
    assert env[DISCOVERY_RANGE] == "SYSTEM_DEFAULT"  # rmw leaves the profile's transports alone
    profile = Path(env[PROFILES_VARIABLES[0]]).read_text()
    assert "<interfaceWhiteList><address>127.0.0.1</address>" in profile and "useBuiltinTransports>false" in profile
    assert graph_environment(7, base={DISCOVERY_RANGE: "LOCALHOST"})[DISCOVERY_RANGE] == "SYSTEM_DEFAULT"
    for base in ({DISCOVERY_RANGE: "SUBNET"}, {PROFILES_VARIABLES[0]: "/mine.xml"},
                 {PROFILES_VARIABLES[1]: "/mine.xml"}, {"ROS_STATIC_PEERS": "10.0.0.2"},
                 {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        env = graph_environment(7, base=base)
        assert {k: env[k] for k in base} == base
        assert env.get(PROFILES_VARIABLES[0], "/mine.xml") == "/mine.xml", base


def test_node_processes_bind_dds_sockets_on_loopback_only(tmp_path):
    pytest.importorskip("snce_nav_msgs")
    from snce_nav_msgs.msg import CrowdState

    from ros_support import ros_graph
    from snce_nav.ros import cdr, names, qos

    with ros_graph(tmp_path) as (graph, probe):
        steps = []
        probe.node.create_subscription(CrowdState, names.CROWD_STATE,
                                       lambda d: steps.append(cdr.decode_crowd_state(d).step), qos.reliable(1000),
                                       raw=True)
        sim = graph.start("sim_node", {"min_subscribers": 2, "markers_rate": 0.0})
        policy = graph.start("policy_node", {"policy": "orca"})
        # the probe (rmw's own LOCALHOST mode) and the two nodes find each other; states are answered
        probe.spin_until(lambda: max(steps, default=0) >= 5, 90, "5 lockstep steps", [sim, policy])
        for proc in (sim, policy):
            bound = bound_addresses(proc.pid)
            assert bound, proc.name
            assert all(addr == "127.0.0.1" for _, addr, _ in bound), (proc.name, bound)


def test_private_domains_are_claimed_host_wide_and_freed_when_their_process_ends():
    """Two processes picking private domains at once never get the same one (the flock claim), a process
    does not hand out its own latest claims twice, and a claim ends with the process that held it."""
    import subprocess
    import sys

    from snce_nav.ros import processes

    child = subprocess.Popen([sys.executable, "-c", "import sys\nfrom snce_nav.ros.processes import random_domain_id\n"
                              "print(*[random_domain_id() for _ in range(10)], flush=True)\nsys.stdin.read()"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        theirs = [int(x) for x in child.stdout.readline().split()]
        assert len(set(theirs)) == 10
        ours = [processes.random_domain_id() for _ in range(processes.MAX_DOMAIN_ID - 10)]
        assert not set(ours) & set(theirs)
        kept = processes.CLAIMS_KEPT
        assert all(len(set(ours[i:i + kept])) == kept for i in range(len(ours) - kept))
        assert not processes._claim(theirs[0])  # held by the child
    finally:
        child.communicate("", timeout=30)
    assert processes._claim(theirs[0])  # freed with the child
