"""The evaluation client as an rmw_zenoh graph sees it, and a client that shares no code with the project.

- Our client declares a node token and a token per endpoint (equal to zenoh-ros2-sdk's builders for the same
  fields), its cmd_vel samples carry the gid rmw_zenoh computes from its publisher token (XXH3-128 computed
  here with the xxhash package), and the serve identifies it by its session (a gid that is not one of its
  tokens' hashes would not be).
- A raw client (eclipse-zenoh, hand-written CDR, keys and tokens spelled out here, type hashes read from the
  installed type descriptions) is refused a reset without an attachment as rmw_zenoh refuses it, resets a
  lane with one, drives it with Twists, and a second such client is refused that serve's lanes.
- Both sims advertise the same node name and QoS for each of a lane's topics.
"""
from __future__ import annotations

import json
import os
import struct
import sys
import threading
import time
from pathlib import Path

import pytest
import xxhash
import zenoh

from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.zenoh.remote import evaluate_zenoh
from snce_nav.zenoh.serve_process import ServeProcess

CONFIG = SimConfig()
SHARE = Path(sys.prefix) / "share"


def rihs(ros_type: str) -> str:
    pkg, kind, name = ros_type.split("/")
    hashes = json.loads((SHARE / pkg / kind / f"{name}.json").read_text())["type_hashes"]
    return next(h["hash_string"] for h in hashes if h["type_name"] == ros_type)


def raw_session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def gid_of(token: str) -> bytes:
    h = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", h & (2**64 - 1), h >> 64)  # low 64 bits, then high, as rmw_zenoh copies them


def liveliness_keys(session: zenoh.Session, domain: int = 0) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=3.0)
            if r.ok is not None]



def serving_session(serve):
    """A raw session to ``serve`` once it answers its stats query (60 s at most)."""
    deadline = time.monotonic() + 60
    while True:
        try:
            session = raw_session(serve.endpoint)
            if any(r.ok is not None for r in session.get("@snce_nav/0/*/stats", timeout=1.0)):
                return session
            session.close()
        except Exception:
            pass
        assert time.monotonic() < deadline, serve.log_text()
        time.sleep(0.2)

def test_the_evaluation_client_is_an_rmw_zenoh_node(tmp_path):
    from zenoh_ros2_sdk.entity import EndpointEntity, EntityKind, NodeEntity
    from zenoh_ros2_sdk.keyexpr import endpoint_liveliness_keyexpr, node_liveliness_keyexpr

    serve = ServeProcess.start(CONFIG, lanes=2, sim="batched")
    seen: dict = {"tokens": set(), "cmd": []}
    result: dict = {}
    try:
        spy = None
        thread = threading.Thread(target=lambda: result.update(zip(("records", "stats"), evaluate_zenoh(
            "orca", CONFIG, phase_seeds("test", 6), connect=serve.endpoint, lanes=2, remote_policy=True))))
        deadline = time.monotonic() + 60
        while spy is None:
            try:
                spy = raw_session(serve.endpoint)
            except Exception:
                assert time.monotonic() < deadline
                time.sleep(0.2)
        cmd_key = f"0/lane0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{rihs('geometry_msgs/msg/Twist')}"
        sub = spy.declare_subscriber(cmd_key, lambda s: seen["cmd"].append(s.attachment.to_bytes()))
        live = spy.liveliness().declare_subscriber("@ros2_lv/0/**", lambda s: seen["tokens"].add(str(s.key_expr)),
                                                   history=True)
        thread.start()
        thread.join(120)
        live.undeclare()
        sub.undeclare()
        spy.close()
    finally:
        serve.stop()
    assert "records" in result and len(result["records"]) == 6
    ours = [k.split("/") for k in seen["tokens"] if "/snce_nav_evaluator" in k]
    zid = ours[0][2]
    node = NodeEntity(domain_id=0, session_id=zid, node_id=0, node_name="snce_nav_evaluator", namespace="/")
    expected = {node_liveliness_keyexpr(node)}
    kinds = {"MS": EntityKind.SUBSCRIPTION, "MP": EntityKind.PUBLISHER, "SC": EntityKind.CLIENT}
    for parts in ours:
        if parts[5] != "NN":  # rebuild each endpoint token with the sdk from its parsed fields
            expected.add(endpoint_liveliness_keyexpr(EndpointEntity(
                node=node, entity_id=int(parts[4]), kind=kinds[parts[5]], name=parts[9].replace("%", "/"),
                dds_type_name=parts[10], type_hash=parts[11], qos=parts[12])))
    assert {"/".join(p) for p in ours} == expected
    endpoints = {(p[5], p[9].replace("%", "/"), p[10]) for p in ours if p[5] != "NN"}
    for ns in ("/lane0", "/lane1"):
        assert {("MS", f"{ns}/crowd/state", "snce_nav_msgs::msg::dds_::CrowdState_"),
                ("MS", f"{ns}/episode/status", "snce_nav_msgs::msg::dds_::EpisodeStatus_"),
                ("SC", f"{ns}/crowd/reset", "snce_nav_msgs::srv::dds_::ResetEpisode_"),
                ("MP", f"{ns}/cmd_vel", "geometry_msgs::msg::dds_::Twist_")} <= endpoints
    publisher = next("/".join(p) for p in ours if p[5] == "MP" and p[9] == "%lane0%cmd_vel")
    gids = {a[17:] for a in seen["cmd"]}
    assert seen["cmd"] and gids == {gid_of(publisher)} and all(len(a) == 33 for a in seen["cmd"])
    sequence = [struct.unpack_from("<q", a)[0] for a in seen["cmd"]]
    assert sequence == list(range(sequence[0], sequence[0] + len(sequence)))
    # the serve tied the reset queries' gid to this session: they are its client tokens' hashes
    assert zid in result["stats"].far_side["ownership"]["clients"]


def test_a_client_that_shares_no_code_with_the_project():
    serve = ServeProcess.start(CONFIG, lanes=1, sim="batched")
    hashes = {t: rihs(t) for t in ("snce_nav_msgs/srv/ResetEpisode", "snce_nav_msgs/msg/CrowdState",
                                   "geometry_msgs/msg/Twist")}
    reset_key = f"0/crowd/reset/snce_nav_msgs::srv::dds_::ResetEpisode_/{hashes['snce_nav_msgs/srv/ResetEpisode']}"
    state_key = f"0/crowd/state/snce_nav_msgs::msg::dds_::CrowdState_/{hashes['snce_nav_msgs/msg/CrowdState']}"
    cmd_key = f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{hashes['geometry_msgs/msg/Twist']}"
    request = b"\x00\x01\x00\x00" + struct.pack("<I5s7xq", 5, b"test\x00", 1234)  # phase "test", seed 1234
    twist = b"\x00\x01\x00\x00" + struct.pack("<6d", 0.3, 0.0, 0.0, 0.0, 0.0, 0.0)
    steps: list = []
    try:
        session = serving_session(serve)
        zid = str(session.zid())
        base = f"@ros2_lv/0/{zid}/0"
        tokens = {"node": f"{base}/0/NN/%/%/raw_client",
                  "client": f"{base}/1/SC/%/%/raw_client/%crowd%reset/snce_nav_msgs::srv::dds_::ResetEpisode_/"
                            f"{hashes['snce_nav_msgs/srv/ResetEpisode']}/::,10:,:,:,,",
                  "pub": f"{base}/2/MP/%/%/raw_client/%cmd_vel/geometry_msgs::msg::dds_::Twist_/"
                         f"{hashes['geometry_msgs/msg/Twist']}/::,10:,:,:,,"}
        declared = [session.liveliness().declare_token(k) for k in tokens.values()]
        (bare,) = list(session.get(reset_key, payload=request, timeout=10.0))
        assert bare.err is not None and b"no attachment" in bare.err.payload.to_bytes()
        pub = session.declare_publisher(cmd_key)
        seq = [0]

        def on_state(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            (frame_len,) = struct.unpack_from("<I", data, 12)
            at = 16 + frame_len + (-(16 + frame_len - 4) % 4)  # episode_id, step after the frame id
            _episode, step = struct.unpack_from("<II", data, at)
            seed = struct.unpack_from("<q", data, at + 8 + (-(at + 8 - 4) % 8))[0]
            steps.append((seed, step))
            seq[0] += 1
            pub.put(twist, attachment=struct.pack("<qqB", seq[0], time.time_ns(), 16) + gid_of(tokens["pub"]))

        sub = session.declare_subscriber(state_key, on_state)
        time.sleep(0.3)
        attachment = struct.pack("<qqB", 1, time.time_ns(), 16) + gid_of(tokens["client"])
        (reply,) = list(session.get(reset_key, payload=request, attachment=attachment, timeout=10.0))
        assert reply.ok is not None, reply.err.payload.to_bytes()
        data = reply.ok.payload.to_bytes()
        assert data[4] == 1 and struct.unpack_from("<q", data, len(data) - 8)[0] == 1234  # success, seed
        assert reply.ok.attachment.to_bytes()[:8] == attachment[:8] and reply.ok.attachment.to_bytes()[17:] == \
            gid_of(tokens["client"])  # the reply echoes the request's sequence number and gid
        deadline = time.monotonic() + 30
        while sum(seed == 1234 for seed, _ in steps) < 10 and time.monotonic() < deadline:
            time.sleep(0.05)
        other = raw_session(serve.endpoint)
        try:
            foreign = struct.pack("<qqB", 1, 0, 16) + os.urandom(16)
            (refused,) = list(other.get(reset_key, payload=request, attachment=foreign, timeout=10.0))
        finally:
            other.close()
        sub.undeclare()
        pub.undeclare()
        for token in declared:
            token.undeclare()
        session.close()
    finally:
        serve.stop()
    mine = [step for seed, step in steps if seed == 1234]
    assert mine[:10] == list(range(10)), steps  # each Twist stepped the lane once
    assert refused.err is not None and refused.err.payload.to_bytes().startswith(b"lane in use")
    assert zid in refused.err.payload.to_bytes().decode()  # the refusal names the owner's session


def test_both_sims_advertise_one_node_name_and_qos_per_topic():
    pytest.importorskip("rclpy")

    def lane_tokens(sim: str) -> set:
        serve = ServeProcess.start(CONFIG, lanes=2, sim=sim)
        try:
            session = serving_session(serve)
            keys = liveliness_keys(session)
            session.close()
        finally:
            serve.stop()
        rows = set()
        for key in keys:
            p = key.split("/")
            if p[5] != "NN" and p[9].split("%")[-1] in ("state", "status", "cmd_vel", "reset"):
                rows.add((p[5], p[7], p[8], p[9], p[10], p[11], p[12]))  # kind, ns, node, topic, type, hash, qos
        return rows

    ros, batched = lane_tokens("ros"), lane_tokens("batched")
    assert ros == batched and len(ros) == 8
    assert {row[2] for row in ros} == {"sim_node"}
