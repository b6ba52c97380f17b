"""zenoh_bridge between a real lockstep sim_node and Zenoh clients, all processes on loopback.

One graph for the module: sim_node (lockstep, auto-reset) on a random DDS domain and a second one in the
namespace /lane1, bridge A in the rmw_zenoh dialect for both namespaces (remote commands drive the simulators)
and bridge B in the ros2dds dialect for the root namespace (it also forwards the DDS cmd_vel to Zenoh), each a
Zenoh router on its own free port. The clients: zenoh-ros2-sdk, an rmw_zenoh-dialect
implementation nobody here wrote (it computes the type hashes itself from the .msg files and decodes with
rosbags), and plain zenoh sessions decoding with snce_nav.ros.cdr.
"""
from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from snce_nav.ros import cdr
from snce_nav.ros.processes import NodeGraph, NodeProcess, random_domain_id
from snce_nav.zenoh import dialect as zd
from snce_nav.zenoh.session import free_loopback_port, open_session, session_config
from snce_nav.zenoh.wire import LANE_QOS

DT = 0.25  # SimConfig's default dt
STARTUP_S = 40.0


def bridge_command(**params) -> list[str]:
    cmd = [sys.executable, "-m", "zenoh_bridge", "--ros-args"]
    for key, value in params.items():
        text = ("true" if value else "false") if isinstance(value, bool) else str(value)
        cmd += ["-p", f"{key}:={text}"]
    return cmd


def connect(port: int, deadline_s: float = STARTUP_S) -> zenoh.Session:
    """A client session to the bridge on ``port``, once the bridge is set up (its stats queryable answers)."""
    deadline = time.monotonic() + deadline_s
    while True:
        try:
            session = open_session(session_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]), 1.0)
            break
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    while not any(r.ok is not None for r in session.get(zd.bridge_stats_key(0), timeout=1.0)):
        assert time.monotonic() < deadline, f"the bridge on port {port} did not finish setting up"
        time.sleep(0.1)
    return session


def stats(session: zenoh.Session) -> dict:
    replies = list(session.get(zd.bridge_stats_key(0), timeout=5.0))
    assert replies and replies[0].ok is not None, "the bridge's stats queryable did not answer"
    return json.loads(replies[0].ok.payload.to_bytes())


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what}"
        time.sleep(0.02)


def reset_when_free(session: zenoh.Session, key: str, payload: bytes, attachment: bytes) -> list:
    """The replies to a reset query, asked again while an earlier test's client still owns the simulators
    (for the bridges' owner_timeout)."""
    deadline = time.monotonic() + 10.0
    while True:
        replies = list(session.get(key, payload=payload, attachment=attachment, timeout=10.0))
        if not (replies and replies[0].err is not None and replies[0].err.payload.to_bytes().startswith(b"lane in use")
                and time.monotonic() < deadline):
            return replies
        time.sleep(0.2)


class Graph:
    def __init__(self, workdir: Path) -> None:
        self.graph = NodeGraph(workdir, random_domain_id(), log_dir=workdir)
        self.port_rmw, self.port_dds = free_loopback_port(), free_loopback_port()
        sim = {"mode": "lockstep", "auto_reset": True, "markers_rate": 0.0, "abort_after": 60.0}
        self.graph.start("sim_node", sim)
        self.graph.start("sim_node", {**sim, "phase": "val"}, "sim_node_lane1", remaps=["__ns:=/lane1"])
        for name, port, params in (("bridge_rmw", self.port_rmw, {"namespaces": "/,/lane1"}),
                                   ("bridge_dds", self.port_dds, {"dialect": "ros2dds", "cmd_vel_source": "dds"})):
            # each test is another client: a short owner_timeout frees the simulators between them
            cmd = bridge_command(listen=f"tcp/127.0.0.1:{port}", stats_period=0.5, owner_timeout=1.0, **params)
            self.graph.processes[name] = NodeProcess(name, cmd, self.graph.env, workdir / f"{name}.log")

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.log_text()[-3000:]}" for p in self.graph.processes.values())


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    g = Graph(tmp_path_factory.mktemp("zenoh_bridge"))
    try:
        yield g
    finally:
        g.graph.close()


@pytest.fixture(scope="module")
def sdk_messages(tmp_path_factory):
    """The .msg/.srv files zenoh-ros2-sdk needs, laid out as its registry reads them (no download); the
    sdk's shared session is closed at the end."""
    from zenoh_ros2_sdk import ZenohSession

    root = tmp_path_factory.mktemp("sdk_messages")
    share = Path(sys.prefix) / "share"
    for pkg, kind in (("snce_nav_msgs", "msg"), ("snce_nav_msgs", "srv"), ("std_msgs", "msg"),
                      ("builtin_interfaces", "msg"), ("geometry_msgs", "msg")):
        dst = root / pkg / kind
        dst.mkdir(parents=True)
        for f in (share / pkg / kind).glob(f"*.{kind}"):
            shutil.copy2(f, dst / f.name)
    yield root
    if ZenohSession._instance is not None:
        ZenohSession._instance.close()
        ZenohSession._instance = None


def test_sdk_subscribes_to_crowd_state_and_its_twist_moves_the_robot(graph, sdk_messages):
    """zenoh-ros2-sdk decodes the bridged crowd/state and answers every state with a Twist on cmd_vel; the
    lockstep simulator applies exactly that command (the robot's velocity and displacement)."""
    import zenoh_ros2_sdk.message_registry as registry
    from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber

    connect(graph.port_rmw).close()  # the bridge is up
    registry._registry = registry.MessageRegistry(str(sdk_messages))
    common = dict(domain_id=0, router_ip="127.0.0.1", router_port=graph.port_rmw)
    pub = ROS2Publisher("/cmd_vel", "geometry_msgs/msg/Twist", **common)
    vector3 = pub.session_mgr.store.types["geometry_msgs/msg/Vector3"]
    states: list = []
    lock = threading.Lock()

    def on_state(msg) -> None:
        with lock:
            states.append((msg.episode_id, msg.step, msg.robot.position.x, msg.robot.position.y,
                           msg.robot.velocity.x, msg.robot.velocity.y, len(msg.humans)))
        pub.publish(linear=vector3(x=0.3, y=0.0, z=0.0), angular=vector3(x=0.0, y=0.0, z=0.0))

    sub = ROS2Subscriber("/crowd/state", "snce_nav_msgs/msg/CrowdState", on_state, **common)
    try:
        wait_for(lambda: len(states) >= 25, STARTUP_S, f"25 crowd states through zenoh-ros2-sdk\n{graph.logs()}")
    finally:
        sub.close()
        pub.close()
    with lock:
        rows = np.array(states[:25], dtype=float)
    assert (rows[:, 6] == 5).all()  # five humans, decoded by rosbags from the bridged CDR
    # consecutive steps of one episode: the robot moved exactly by the commanded velocity
    same = (rows[1:, 0] == rows[:-1, 0]) & (rows[1:, 1] == rows[:-1, 1] + 1)
    assert same.sum() >= 15, rows
    after = rows[1:][same]
    np.testing.assert_allclose(after[:, 4:6], np.tile([0.3, 0.0], (len(after), 1)), atol=1e-12)
    np.testing.assert_allclose(rows[1:][same][:, 2] - rows[:-1][same][:, 2], 0.3 * DT, atol=1e-9)
    np.testing.assert_allclose(rows[1:][same][:, 3], rows[:-1][same][:, 3], atol=1e-9)


def test_sdk_calls_the_reset_service(graph, sdk_messages):
    """zenoh-ros2-sdk's service client (rmw_zenoh's query + attachment) resets the simulator to a seed."""
    import zenoh_ros2_sdk.message_registry as registry
    from zenoh_ros2_sdk import ROS2ServiceClient

    connect(graph.port_rmw).close()
    registry._registry = registry.MessageRegistry(str(sdk_messages))
    client = ROS2ServiceClient("/crowd/reset", "snce_nav_msgs/srv/ResetEpisode", domain_id=0,
                               router_ip="127.0.0.1", router_port=graph.port_rmw, timeout=10.0)
    try:
        deadline = time.monotonic() + 10.0
        response = client.call(phase="test", seed=1234)
        while response is None and time.monotonic() < deadline:  # an earlier test's client may own the lanes
            time.sleep(0.2)
            response = client.call(phase="test", seed=1234)
    finally:
        client.close()
    assert response is not None, graph.logs()
    assert response.success and response.seed == 1234 and response.message == ""


def test_ros2dds_dialect_with_plain_zenoh(graph):
    """Bridge B's keys are the bare topic names; the payload is CDR with its 4-byte header, which the
    project's codecs decode; B also forwards the DDS cmd_vel (published by bridge A for a Zenoh client)."""
    rmw, dds = connect(graph.port_rmw), connect(graph.port_dds)
    states, commands = [], []
    cmd_pub = rmw.declare_publisher(zd.topic_key("rmw_zenoh", "cmd_vel", "geometry_msgs/msg/Twist"))

    def on_state(sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        states.append((data[:4], cdr.decode_crowd_state(data)))
        cmd_pub.put(cdr.encode_twist(0.2, -0.1, 0.0), attachment=zd.Attachment(len(states), 0, b"p" * 16).encode())

    subs = [dds.declare_subscriber("crowd/state", on_state),
            dds.declare_subscriber("cmd_vel", lambda s: commands.append(cdr.decode_twist(s.payload.to_bytes())))]
    try:
        wait_for(lambda: len(states) >= 10 and len(commands) >= 5, STARTUP_S,
                 f"states and commands in the ros2dds dialect\n{graph.logs()}")
    finally:
        for sub in subs:
            sub.undeclare()
        rmw.close()
        dds.close()
    assert all(header == cdr.CDR_LE for header, _ in states)
    assert all(s.frame_id == "map" and s.humans.shape == (5, cdr.AGENT_DOUBLES) for _, s in states)
    np.testing.assert_array_equal(commands[0], [0.2, -0.1, 0.0, 0.0, 0.0, 0.0])


def test_ros2dds_reset_and_a_second_namespace(graph):
    """Bridge B serves the reset on the bare key ``crowd/reset``; bridge A bridges /lane1 next to the root
    namespace, under ``0/lane1/...``, driving that lane's own simulator."""
    from rclpy.serialization import deserialize_message, serialize_message
    from snce_nav_msgs.srv import ResetEpisode

    rmw, dds = connect(graph.port_rmw), connect(graph.port_dds)
    try:
        request = serialize_message(ResetEpisode.Request(phase="test", seed=1010))
        (reply,) = list(dds.get("crowd/reset", payload=request, timeout=10.0))
        assert reply.ok is not None, reply.err.payload.to_bytes()
        assert deserialize_message(reply.ok.payload.to_bytes(), ResetEpisode.Response).seed == 1010
        (reply,) = reset_when_free(rmw, zd.service_key("rmw_zenoh", "crowd/reset", "snce_nav_msgs/srv/ResetEpisode",
                                                       namespace="/lane1"),
                                   serialize_message(ResetEpisode.Request(phase="val", seed=3)),
                                   zd.Attachment(1, 0, b"r" * 16).encode())
        assert deserialize_message(reply.ok.payload.to_bytes(), ResetEpisode.Response).seed == 3
        lane1 = []
        cmd_key = zd.topic_key("rmw_zenoh", "cmd_vel", "geometry_msgs/msg/Twist", namespace="/lane1")

        def on_lane1(sample: zenoh.Sample) -> None:
            state = cdr.decode_crowd_state(sample.payload.to_bytes())
            lane1.append((state.seed, state.step, state.robot_vel.copy()))
            rmw.put(cmd_key, cdr.encode_twist(-0.4, 0.0, 0.0), attachment=zd.Attachment(len(lane1), 0, b"q" * 16).encode())

        sub = rmw.declare_subscriber(zd.topic_key("rmw_zenoh", "crowd/state", "snce_nav_msgs/msg/CrowdState",
                                                  namespace="/lane1"), on_lane1)
        try:
            wait_for(lambda: sum(seed == 3 and step > 0 for seed, step, _ in lane1) >= 5, STARTUP_S,
                     f"lane1's states of seed 3\n{graph.logs()}")
        finally:
            sub.undeclare()
    finally:
        rmw.close()
        dds.close()
    moved = [vel for seed, step, vel in lane1 if seed == 3 and step > 0]
    np.testing.assert_allclose(moved, np.tile([-0.4, 0.0], (len(moved), 1)), atol=1e-12)


def test_garbage_from_zenoh_is_dropped_counted_and_the_bridge_keeps_bridging(graph):
    from rclpy.serialization import deserialize_message, serialize_message
    from snce_nav_msgs.srv import ResetEpisode

    session = connect(graph.port_rmw)
    try:
        before = stats(session)
        cmd_key = zd.topic_key("rmw_zenoh", "cmd_vel", "geometry_msgs/msg/Twist")
        good_attachment = zd.Attachment(1, time.time_ns(), bytes(16)).encode()
        garbage = [(b"", None), (b"not cdr at all", None), (cdr.encode_twist(1.0, 0.0, 0.0)[:20], None),
                   (b"\x00\x00\x00\x00" + bytes(48), None),  # big-endian CDR: not what rmw writes here
                   (cdr.encode_twist(1.0, 0.0, 0.0), b"short"),  # a valid Twist with a malformed attachment
                   (cdr.encode_twist(1.0, 0.0, 0.0), good_attachment[:-1]),
                   (cdr.encode_twist(1.0, 0.0, 0.0), None),  # no attachment: rmw_zenoh drops it too
                   (cdr.encode_twist(1.0, 0.0, 0.0) + bytes(8), good_attachment),  # not exactly a Twist
                   (cdr.encode_crowd_state(cdr.CrowdStateData(0, "map", 0, 0, 0, 0, np.zeros(12), np.zeros(3, np.int32),
                                                              np.zeros((3, 12)))), good_attachment)]
        for payload, attachment in garbage:
            session.put(cmd_key, payload, attachment=attachment)
        reset_key = zd.service_key("rmw_zenoh", "crowd/reset", "snce_nav_msgs/srv/ResetEpisode")
        bad = list(session.get(reset_key, payload=b"\x00\x01\x00\x00\xff", attachment=good_attachment, timeout=10.0))
        assert len(bad) == 1 and bad[0].err is not None and b"malformed" in bad[0].err.payload.to_bytes()
        wait_for(lambda: stats(session)["dropped"].get("/cmd_vel", 0) - before["dropped"].get("/cmd_vel", 0)
                 >= len(garbage), 10.0, "the dropped count")
        after = stats(session)
        assert after["dropped"]["/cmd_vel"] - before["dropped"].get("/cmd_vel", 0) == len(garbage)
        assert after["dropped"]["/crowd/reset"] - before["dropped"].get("/crowd/reset", 0) == 1
        assert "Twist" in after["last_error"]["/cmd_vel"] or "attachment" in after["last_error"]["/cmd_vel"]
        # still bridging: a well-formed reset and commands that drive the new episode
        request = serialize_message(ResetEpisode.Request(phase="test", seed=1007))
        good = reset_when_free(session, reset_key, request, zd.Attachment(7, 1, b"g" * 16).encode())
        assert len(good) == 1 and good[0].ok is not None, good[0].err.payload.to_bytes() if good else None
        assert zd.Attachment.decode(good[0].ok.attachment.to_bytes()).sequence_number == 7
        assert zd.Attachment.decode(good[0].ok.attachment.to_bytes()).source_gid == b"g" * 16
        response = deserialize_message(good[0].ok.payload.to_bytes(), ResetEpisode.Response)
        assert response.success and response.seed == 1007
        seeds = []

        def on_state(sample: zenoh.Sample) -> None:
            state = cdr.decode_crowd_state(sample.payload.to_bytes())
            seeds.append(state.seed)
            session.put(cmd_key, cdr.encode_twist(0.0, 0.5, 0.0), attachment=good_attachment)

        sub = session.declare_subscriber(zd.topic_key("rmw_zenoh", "crowd/state", "snce_nav_msgs/msg/CrowdState"),
                                         on_state)
        try:
            wait_for(lambda: seeds.count(1007) >= 5, STARTUP_S, f"states of seed 1007\n{graph.logs()}")
        finally:
            sub.undeclare()
        assert all(p.alive() for p in graph.graph.processes.values()), graph.logs()
    finally:
        session.close()
    assert "malformed payloads from Zenoh" in graph.graph.processes["bridge_rmw"].log_text()


def test_liveliness_tokens_list_the_bridged_graph(graph, sdk_messages):
    """What an rmw_zenoh graph cache sees: the node and each endpoint, parsed back with the topic types; and
    zenoh-ros2-sdk's equivalents of ``ros2 topic list -t`` and ``ros2 service list -t``."""
    from zenoh_ros2_sdk.discovery import get_service_names_and_types, get_topic_names_and_types

    where = dict(domain_id=0, router_ip="127.0.0.1", router_port=graph.port_rmw, timeout=2.0)
    session = connect(graph.port_rmw)
    topics = dict(get_topic_names_and_types(**where))
    services = dict(get_service_names_and_types(**where))
    for ns in ("", "/lane1"):
        for name, ros_type in zd.TOPIC_TYPES.items():
            assert ros_type in topics.get(f"{ns}/{name}", []), (name, topics)
        assert services.get(f"{ns}/crowd/reset") == ["snce_nav_msgs/srv/ResetEpisode"], services
    try:
        keys = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=5.0)]
    finally:
        session.close()
    parsed = [zd.parse_token(k) for k in keys]
    assert None not in parsed, keys
    bridge = [p for p in parsed if p["zid"] == parsed[[q["node_name"] for q in parsed].index("zenoh_bridge")]["zid"]]
    endpoints = {(p["kind"].value, p["name"], p["ros_type"]) for p in bridge if p["kind"] is not zd.EntityKind.NODE}
    # the endpoints are sim_node's, in its namespace, with the QoS the batched serve advertises too
    assert {p["node_name"] for p in bridge if p["kind"] is not zd.EntityKind.NODE} == {"sim_node"}
    assert {(p["node_name"], p["namespace"]) for p in bridge if p["kind"] is zd.EntityKind.NODE} == \
        {("zenoh_bridge", "/"), ("sim_node", "/"), ("sim_node", "/lane1")}
    assert all(p["namespace"] == ("/lane1" if p["name"].startswith("/lane1/") else "/") for p in bridge
               if p["kind"] is not zd.EntityKind.NODE)
    assert all(p["qos"] == LANE_QOS[p["name"].removeprefix("/lane1").lstrip("/")] for p in bridge if "qos" in p)
    root = {("MP", "/crowd/state", "snce_nav_msgs/msg/CrowdState"),
            ("MP", "/episode/status", "snce_nav_msgs/msg/EpisodeStatus"),
            ("MP", "/odom", "nav_msgs/msg/Odometry"),
            ("MP", "/crowd/markers", "visualization_msgs/msg/MarkerArray"),
            ("MS", "/cmd_vel", "geometry_msgs/msg/Twist"),
            ("SS", "/crowd/reset", "snce_nav_msgs/srv/ResetEpisode")}
    assert endpoints == root | {(kind, "/lane1" + name, ros_type) for kind, name, ros_type in root}
    assert all(p["type_hash"] == zd.type_hash(p["ros_type"]) for p in bridge if "type_hash" in p)


def test_bridge_as_a_client_of_another_router(tmp_path):
    """zenoh_mode client: the bridge listens nowhere (its listen default does not apply) and connects to a router
    (here a plain session.py router); the far client reaches the bridge through that router."""
    from rclpy.serialization import serialize_message
    from snce_nav_msgs.srv import ResetEpisode

    from snce_nav.ros.processes import graph_environment

    port = free_loopback_port()
    router = open_session(session_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"]), 5.0)
    bridge = NodeProcess("bridge", bridge_command(zenoh_mode="client", connect=f"tcp/127.0.0.1:{port}",
                                                  service_timeout=0.5),
                         graph_environment(random_domain_id()), tmp_path / "bridge.log")
    try:
        session = connect(port)  # to the router; returns once the bridge's stats answer through it
        try:
            keys = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=5.0)]
            # no simulator behind this bridge: a reset gets an error reply, not silence
            (reply,) = list(session.get(zd.service_key("rmw_zenoh", "crowd/reset", "snce_nav_msgs/srv/ResetEpisode"),
                                        payload=serialize_message(ResetEpisode.Request(seed=-1)), timeout=10.0,
                                        attachment=zd.Attachment(1, 0, b"c" * 16).encode()))
        finally:
            session.close()
        assert any(zd.parse_token(k)["node_name"] == "zenoh_bridge" for k in keys), keys
        assert reply.err is not None
        assert reply.err.payload.to_bytes() == b"/crowd/reset: the DDS service is not available (waited 0.5 s)"
        assert "zenoh client" in bridge.log_text() and "listen none" in bridge.log_text()
    finally:
        bridge.stop()
        router.close()


def test_mode_and_listen_from_a_json5_file(tmp_path):
    """With ``zenoh_config`` and no zenoh_mode/listen parameters, the file's mode and endpoints apply."""
    from snce_nav.ros.processes import graph_environment

    port = free_loopback_port()
    config = tmp_path / "bridge.json5"
    config.write_text(f'{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}  // JSON5\n')
    bridge = NodeProcess("bridge", bridge_command(zenoh_config=config), graph_environment(random_domain_id()),
                         tmp_path / "bridge.log")
    try:
        connect(port).close()
        assert "zenoh router" in bridge.log_text() and f"listen tcp/127.0.0.1:{port}," in bridge.log_text()
    finally:
        bridge.stop()
