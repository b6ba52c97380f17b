"""The Zenoh dialects: keys, RIHS01 type hashes, attachment and liveliness tokens.

The oracles are independent of snce_nav.zenoh: rmw's own view of a type (the type hash rclpy reports for a
publisher it created), zenoh-ros2-sdk's RIHS01 computation from the .msg/.srv text, its attachment codec and
its liveliness key builders.
"""
from __future__ import annotations

import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from snce_nav.zenoh import dialect as zd
from snce_nav.zenoh.errors import InvalidNameError, MalformedPayloadError, TypeHashError
from snce_nav.zenoh.type_hashes import SHIPPED_TYPE_HASHES

SHARE = Path(sys.prefix) / "share"
CROWD_HASH = SHIPPED_TYPE_HASHES["snce_nav_msgs/msg/CrowdState"]


def test_keys_of_every_bridged_topic_and_service_in_both_dialects():
    for name, ros_type in zd.TOPIC_TYPES.items():
        pkg, _, type_name = ros_type.split("/")
        h = zd.type_hash(ros_type)
        assert zd.topic_key("rmw_zenoh", name, ros_type) == f"0/{name}/{pkg}::msg::dds_::{type_name}_/{h}"
        assert zd.topic_key(zd.Dialect.RMW_ZENOH, "/" + name, ros_type, domain_id=42) == \
            f"42/{name}/{pkg}::msg::dds_::{type_name}_/{h}"
        assert zd.topic_key("rmw_zenoh", name, ros_type, namespace="/lane3") == \
            f"0/lane3/{name}/{pkg}::msg::dds_::{type_name}_/{h}"
        assert zd.topic_key("ros2dds", name, ros_type, domain_id=42) == name
        assert zd.topic_key("ros2dds", name, ros_type, namespace="lane3/") == f"lane3/{name}"
        assert zd.topic_key("ros2dds", "/" + name, ros_type, namespace="/lane3") == name  # absolute stays
    (name, srv_type), = zd.SERVICE_TYPES.items()
    assert zd.service_key("rmw_zenoh", name, srv_type, domain_id=7) == \
        f"7/crowd/reset/snce_nav_msgs::srv::dds_::ResetEpisode_/{zd.type_hash(srv_type)}"
    assert zd.service_key("ros2dds", name, srv_type, namespace="/robot1") == "robot1/crowd/reset"
    # the example of the module docstring, in full
    assert zd.topic_key("rmw_zenoh", "crowd/state", "snce_nav_msgs/msg/CrowdState") == \
        f"0/crowd/state/snce_nav_msgs::msg::dds_::CrowdState_/{CROWD_HASH}"
    assert CROWD_HASH.startswith("RIHS01_") and len(CROWD_HASH) == 7 + 64


@pytest.mark.parametrize("bad,namespace", [("", ""), ("~/private", ""), ("a//b", ""), ("trailing/", ""),
                                           ("crowd/state/", ""), ("crowd/*", ""), ("crowd/$x", ""), ("1st", ""),
                                           ("crowd/state", "/a//b"), ("crowd/state", "/lane 1"), ("x", "/**")])
def test_names_the_dialects_do_not_resolve(bad, namespace):
    with pytest.raises(InvalidNameError, match="not a topic or service name"):
        zd.topic_key("rmw_zenoh", bad, "snce_nav_msgs/msg/CrowdState", namespace=namespace)


def test_type_names():
    assert zd.dds_type_name("geometry_msgs/msg/Twist") == "geometry_msgs::msg::dds_::Twist_"
    assert zd.ros_type_name("snce_nav_msgs::srv::dds_::ResetEpisode_") == "snce_nav_msgs/srv/ResetEpisode"
    for bad in ("geometry_msgs::msg::Twist", "a::b::dds_::C_", "x"):
        with pytest.raises(MalformedPayloadError):
            zd.ros_type_name(bad)
    with pytest.raises(InvalidNameError):
        zd.dds_type_name("geometry_msgs/Twist")
    with pytest.raises(InvalidNameError):
        zd.service_key("rmw_zenoh", "crowd/reset", "snce_nav_msgs/msg/CrowdState")


def test_type_hashes_equal_what_rmw_reports_for_the_generated_types():
    """rclpy's endpoint info carries the hash rmw takes from the type support: independent of the JSON files."""
    import rclpy
    from rclpy.context import Context
    from geometry_msgs.msg import Twist, TwistStamped
    from nav_msgs.msg import Odometry
    from snce_nav_msgs.msg import CrowdState, EpisodeStatus
    from visualization_msgs.msg import MarkerArray

    classes = {"snce_nav_msgs/msg/CrowdState": CrowdState, "snce_nav_msgs/msg/EpisodeStatus": EpisodeStatus,
               "geometry_msgs/msg/Twist": Twist, "geometry_msgs/msg/TwistStamped": TwistStamped,
               "nav_msgs/msg/Odometry": Odometry, "visualization_msgs/msg/MarkerArray": MarkerArray}
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = Context()
    rclpy.init(context=context, domain_id=int.from_bytes(os.urandom(1), "big") % 100 + 1)
    try:
        node = rclpy.create_node("type_hash_probe", context=context)
        for i, (ros_type, cls) in enumerate(classes.items()):
            node.create_publisher(cls, f"/probe{i}", 1)
            (info,) = node.get_publishers_info_by_topic(f"/probe{i}")
            assert str(info.topic_type_hash) == zd.type_hash(ros_type), ros_type
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_type_hashes_equal_an_independent_rihs01_computation():
    """zenoh-ros2-sdk hashes the .msg/.srv text itself (its own RIHS01 implementation)."""
    from zenoh_ros2_sdk.utils import compute_service_type_hash, get_type_hash

    def text(ros_type: str) -> str:
        pkg, kind, name = ros_type.split("/")
        return (SHARE / pkg / kind / f"{name}.{kind}").read_text()

    request, response = text("snce_nav_msgs/srv/ResetEpisode").split("\n---\n")
    assert compute_service_type_hash("snce_nav_msgs/srv/ResetEpisode", request, response) == \
        zd.type_hash("snce_nav_msgs/srv/ResetEpisode")
    assert get_type_hash("geometry_msgs/msg/Twist", text("geometry_msgs/msg/Twist"),
                         {"geometry_msgs/msg/Vector3": text("geometry_msgs/msg/Vector3")}) == \
        zd.type_hash("geometry_msgs/msg/Twist")
    deps = {t: text(t) for t in ("snce_nav_msgs/msg/AgentState", "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                                 "geometry_msgs/msg/Point", "geometry_msgs/msg/Vector3")}
    assert get_type_hash("snce_nav_msgs/msg/CrowdState", text("snce_nav_msgs/msg/CrowdState"), deps) == CROWD_HASH


def test_shipped_table_equals_the_installed_interfaces():
    assert SHIPPED_TYPE_HASHES == zd.type_hash_table()
    assert set(SHIPPED_TYPE_HASHES) == set(zd.HASHED_TYPES)


def test_type_hash_without_ros_interfaces_uses_the_shipped_table(tmp_path):
    """A client machine with no ROS at all: an interpreter whose prefixes hold no share/<pkg>."""
    code = ("import sys; from snce_nav.zenoh import dialect as zd; "
            "zd.interface_prefixes = lambda: [__import__('pathlib').Path(sys.argv[1])]; "
            "print(zd.installed_type_hash('snce_nav_msgs/msg/CrowdState'), zd.type_hash('snce_nav_msgs/msg/CrowdState'));"
            "import snce_nav.zenoh.session; print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60,
                         check=True).stdout.split()
    assert out == ["None", CROWD_HASH, "False"]


def test_unknown_type_and_broken_type_description(tmp_path, monkeypatch):
    monkeypatch.setattr(zd, "interface_prefixes", lambda: [tmp_path])
    zd.type_hash.cache_clear()
    try:
        with pytest.raises(TypeHashError, match="no RIHS01 type hash for my_msgs/msg/Nope"):
            zd.type_hash("my_msgs/msg/Nope")
        broken = tmp_path / "share" / "my_msgs" / "msg"
        broken.mkdir(parents=True)
        (broken / "Cut.json").write_text('{"type_hashes": [')
        with pytest.raises(TypeHashError, match="Cut.json"):
            zd.type_hash("my_msgs/msg/Cut")
    finally:
        zd.type_hash.cache_clear()


# --- attachment --------------------------------------------------------------------------------------------

def test_attachment_layout_and_round_trip():
    from zenoh_ros2_sdk.attachment import Attachment as SdkAttachment

    gid = bytes(range(16))
    a = zd.Attachment(sequence_number=42, source_timestamp_ns=1_797_000_000_123_456_789, source_gid=gid)
    data = a.encode()
    assert data == struct.pack("<qq", 42, 1_797_000_000_123_456_789) + b"\x10" + gid
    assert zd.Attachment.decode(data) == a
    other = SdkAttachment.from_bytes(data)  # what an rmw_zenoh peer reads from it
    assert (other.sequence_id, other.timestamp_ns, other.gid) == (42, 1_797_000_000_123_456_789, gid)
    assert zd.Attachment.decode(SdkAttachment(7, 8, gid).to_bytes()) == zd.Attachment(7, 8, gid)


@pytest.mark.parametrize("garbage", [b"", b"\x00" * 16, b"\x00" * 32, b"\x00" * 34,
                                     struct.pack("<qqB", 1, 2, 8) + bytes(16), struct.pack("<qqB", 1, 2, 16) + bytes(15)])
def test_malformed_attachments_are_rejected(garbage):
    with pytest.raises(MalformedPayloadError):
        zd.Attachment.decode(garbage)


def test_attachment_refuses_a_wrong_gid_size():
    with pytest.raises(ValueError):
        zd.Attachment(1, 2, b"short").encode()


# --- liveliness tokens -------------------------------------------------------------------------------------

def test_mangling_as_rmw_zenoh_describes_it():
    assert zd.mangle("/") == "%" and zd.mangle("") == "%"  # an empty namespace is "%"
    assert zd.mangle("/robot1/crowd/state") == "%robot1%crowd%state"
    assert zd.demangle("%robot1%crowd%state") == "/robot1/crowd/state" and zd.demangle("%") == "/"
    assert zd.qos_token() == zd.DEFAULT_QOS == "::,10:,:,:,,"
    assert zd.qos_token(reliable=False, transient_local=True, depth=100) == "2:1:,100:,:,:,,"


def test_tokens_equal_zenoh_ros2_sdk_builders():
    from zenoh_ros2_sdk.entity import EndpointEntity, EntityKind, NodeEntity
    from zenoh_ros2_sdk.keyexpr import endpoint_liveliness_keyexpr, node_liveliness_keyexpr
    from zenoh_ros2_sdk.qos import QosProfile

    zid = "1f2e3d4c5b6a79880123456789abcdef"
    for namespace in ("/", "/robot1"):
        node = NodeEntity(domain_id=3, session_id=zid, node_id=2, node_name="zenoh_bridge", namespace=namespace)
        assert zd.node_token(domain_id=3, zid=zid, node_id=2, node_name="zenoh_bridge", namespace=namespace) == \
            node_liveliness_keyexpr(node)
        cases = [(zd.publisher_token, EntityKind.PUBLISHER, "/crowd/state", "snce_nav_msgs/msg/CrowdState"),
                 (zd.subscription_token, EntityKind.SUBSCRIPTION, "/cmd_vel", "geometry_msgs/msg/Twist"),
                 (zd.service_token, EntityKind.SERVICE, "/crowd/reset", "snce_nav_msgs/srv/ResetEpisode"),
                 (zd.client_token, EntityKind.CLIENT, "/crowd/reset", "snce_nav_msgs/srv/ResetEpisode")]
        for builder, kind, name, ros_type in cases:
            ours = builder(domain_id=3, zid=zid, node_id=2, entity_id=9, node_name="zenoh_bridge", name=name,
                           ros_type=ros_type, namespace=namespace, qos=zd.qos_token())
            theirs = endpoint_liveliness_keyexpr(EndpointEntity(
                node=node, entity_id=9, kind=kind, name=name, dds_type_name=zd.dds_type_name(ros_type),
                type_hash=zd.type_hash(ros_type), qos=QosProfile().encode()))
            assert ours == theirs


def test_tokens_parse_back():
    key = zd.publisher_token(domain_id=5, zid="abc", node_id=0, entity_id=3, node_name="zenoh_bridge",
                             name="crowd/state", ros_type="snce_nav_msgs/msg/CrowdState", namespace="/lane1")
    assert key == (f"@ros2_lv/5/abc/0/3/MP/%/%lane1/zenoh_bridge/%lane1%crowd%state/"
                   f"snce_nav_msgs::msg::dds_::CrowdState_/{CROWD_HASH}/::,10:,:,:,,")
    info = zd.parse_token(key)
    assert info == {"domain_id": 5, "zid": "abc", "node_id": "0", "entity_id": "3", "kind": zd.EntityKind.PUBLISHER,
                    "enclave": "/", "namespace": "/lane1", "node_name": "zenoh_bridge", "name": "/lane1/crowd/state",
                    "dds_type": "snce_nav_msgs::msg::dds_::CrowdState_", "ros_type": "snce_nav_msgs/msg/CrowdState",
                    "type_hash": CROWD_HASH, "qos": "::,10:,:,:,,"}
    node = zd.parse_token(zd.node_token(domain_id=0, zid="abc", node_id=1, node_name="n"))
    assert node["kind"] is zd.EntityKind.NODE and node["namespace"] == "/" and "name" not in node


@pytest.mark.parametrize("key", ["", "0/crowd/state", "@ros2_lv/0/abc/0/0/XX/%/%/n", "@ros2_lv/x/abc/0/0/NN/%/%/n",
                                 "@ros2_lv/0/abc/0/0/NN/%/%/n/extra", "@ros2_lv/0/abc/0/1/MP/%/%/n/%t/not_a_type/h/q",
                                 "@ros2_lv/0/abc/0/1/MP/%/%/n/%t"])
def test_parse_token_rejects_other_keys(key):
    assert zd.parse_token(key) is None


def test_entity_gid_is_rmw_zenohs_xxh3_of_the_token():
    """rmw_zenoh (liveliness_utils.cpp): XXH3-128 of the token key, memcpy'd as low64 then high64 on a
    little-endian machine. Oracles: XXH3-128's published value for the empty input, and the xxhash
    package's canonical (big-endian) digest rearranged by hand."""
    import xxhash

    canonical = bytes.fromhex("99aa06d3014798d86001c324468d497f")  # XXH3_128bits(""): high64, low64
    assert zd.entity_gid("") == canonical[8:][::-1] + canonical[:8][::-1]
    key = zd.publisher_token(domain_id=0, zid="1f2e3d4c5b6a79880123456789abcdef", node_id=1, entity_id=2,
                             node_name="sim_node", name="crowd/state", ros_type="snce_nav_msgs/msg/CrowdState")
    digest = xxhash.xxh3_128(key.encode()).digest()
    assert zd.entity_gid(key) == digest[8:][::-1] + digest[:8][::-1]
    assert len(zd.entity_gid(key)) == zd.GID_SIZE and zd.entity_gid(key) != zd.entity_gid(key + "x")


@pytest.mark.parametrize("raw", [None, b"", b"\x00" * 5, b"\x00" * 32])
def test_a_missing_or_short_attachment_is_refused(raw):
    with pytest.raises(MalformedPayloadError):
        zd.required_attachment(raw)
