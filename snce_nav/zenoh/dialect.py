"""How ROS 2 topics and services look on Zenoh, in the two dialects the bridge speaks.

``rmw_zenoh`` is ROS 2's own Zenoh middleware (``RMW_IMPLEMENTATION=rmw_zenoh_cpp``):

- data key ``<domain_id>/<fully qualified name without the leading slash>/<DDS type name>/<type hash>``,
  e.g. ``0/crowd/state/snce_nav_msgs::msg::dds_::CrowdState_/RIHS01_<64 hex>``; a service is a queryable on
  the same form of key built from its service type;
- every sample (and every service request and reply) carries an attachment: sequence number, source timestamp
  and the 16-byte source gid (``Attachment``);
- graph discovery through liveliness tokens under ``@ros2_lv/<domain_id>/...``, one per node, publisher,
  subscription, service server and service client, with every ``/`` in a name replaced by ``%`` (an empty
  namespace or enclave becomes ``%``), and the endpoint's QoS in rmw_zenoh's compact form (``qos_token``).

``ros2dds`` is zenoh-bridge-ros2dds's (zenoh-plugin-ros2dds): the key is the fully qualified name without the
leading slash (``crowd/state``), no domain, no type in the key, no liveliness tokens.

In both dialects the payload is the CDR serialization with its 4-byte encapsulation header, byte for byte what
rmw produces on DDS, so the bridge forwards it untouched (``snce_nav.ros.cdr`` decodes it where needed).
"""
from __future__ import annotations

import enum
import json
import os
import re
import struct
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import xxhash

from snce_nav.ros import names
from snce_nav.zenoh.errors import InvalidNameError, MalformedPayloadError, TypeHashError
from snce_nav.zenoh.type_hashes import SHIPPED_TYPE_HASHES

ADMIN_SPACE = "@ros2_lv"
_FQ_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")  # a fully qualified ROS name
GID_SIZE = 16  # rmw's RMW_GID_STORAGE_SIZE
DEFAULT_QOS = "::,10:,:,:,,"  # rmw_zenoh's QoS token for reliable, volatile, keep_last 10 (every field default)

# The graph's endpoints and their interfaces (the names are relative: a namespace moves them all).
TOPIC_TYPES: dict[str, str] = {
    names.CROWD_STATE: "snce_nav_msgs/msg/CrowdState",
    names.EPISODE_STATUS: "snce_nav_msgs/msg/EpisodeStatus",
    names.CMD_VEL: "geometry_msgs/msg/Twist",
    names.ODOM: "nav_msgs/msg/Odometry",
    names.MARKERS: "visualization_msgs/msg/MarkerArray",
}
SERVICE_TYPES: dict[str, str] = {names.RESET_SERVICE: "snce_nav_msgs/srv/ResetEpisode"}
# Every interface whose hash the shipped table carries (the bridged ones plus TwistStamped, the other cmd_vel type).
HASHED_TYPES: tuple[str, ...] = tuple(sorted({*TOPIC_TYPES.values(), *SERVICE_TYPES.values(),
                                              "geometry_msgs/msg/TwistStamped"}))


class Dialect(str, enum.Enum):
    """The key and discovery conventions of the Zenoh side."""

    RMW_ZENOH = "rmw_zenoh"
    ROS2DDS = "ros2dds"


class EntityKind(str, enum.Enum):
    """rmw_zenoh's entity kinds in liveliness tokens."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


def fully_qualified_name(name: str, namespace: str = "") -> str:
    """``name`` resolved as ROS resolves it: absolute names stay, relative ones go under ``namespace``.

    >>> fully_qualified_name("crowd/state", "/robot1")
    '/robot1/crowd/state'
    """
    if name.startswith("/"):
        fq = name
    else:
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        fq = f"{ns}/{name}"
    if not _FQ_NAME.match(fq):  # also keeps Zenoh's wildcard and reserved characters out of the keys
        raise InvalidNameError(f"not a topic or service name the dialects resolve: {name!r} in namespace "
                               f"{namespace or '/'!r} (tokens of letters, digits and _, not starting with a digit)")
    return fq


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_`` (the DDS type name rmw uses, in keys and tokens)."""
    pkg, kind, type_name = _split_type(ros_type)
    return f"{pkg}::{kind}::dds_::{type_name}_"


def ros_type_name(dds_type: str) -> str:
    """The inverse of ``dds_type_name``; raises ``MalformedPayloadError`` on anything else."""
    parts = dds_type.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or parts[1] not in ("msg", "srv"):
        raise MalformedPayloadError(f"not a DDS type name: {dds_type!r}")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def _split_type(ros_type: str) -> tuple[str, str, str]:
    parts = ros_type.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv") or not all(parts):
        raise InvalidNameError(f"not a ROS interface type (pkg/msg/Name or pkg/srv/Name): {ros_type!r}")
    return parts[0], parts[1], parts[2]


def topic_key(dialect: Dialect | str, name: str, ros_type: str, *, domain_id: int = 0, namespace: str = "") -> str:
    """The Zenoh key of topic ``name`` (type ``pkg/msg/Name``) in ``dialect``; see the module docstring."""
    fq = fully_qualified_name(name, namespace).lstrip("/")
    if Dialect(dialect) is Dialect.ROS2DDS:
        return fq
    return f"{int(domain_id)}/{fq}/{dds_type_name(ros_type)}/{type_hash(ros_type)}"


def service_key(dialect: Dialect | str, name: str, srv_type: str, *, domain_id: int = 0, namespace: str = "") -> str:
    """The key of the queryable that serves ``name`` (type ``pkg/srv/Name``): the same form as a topic's."""
    if _split_type(srv_type)[1] != "srv":
        raise InvalidNameError(f"not a service type: {srv_type!r}")
    return topic_key(dialect, name, srv_type, domain_id=domain_id, namespace=namespace)


def bridge_stats_key(domain_id: int = 0) -> str:
    """The bridge's own queryable: JSON with what it forwarded and dropped (not a ROS key in either dialect)."""
    return f"@snce_nav/{int(domain_id)}/zenoh_bridge/stats"


# --- type hashes -------------------------------------------------------------------------------------------

def interface_prefixes() -> list[Path]:
    """Install prefixes that may hold generated interfaces: ``AMENT_PREFIX_PATH`` (a sourced ROS or colcon
    install), then this interpreter's prefix (the pip-installed ROS wheels put ``share/<pkg>`` there)."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for p in (Path(sys.prefix), Path(sys.base_prefix)):
        if p not in prefixes:
            prefixes.append(p)
    return prefixes


def installed_type_hash(ros_type: str) -> str | None:
    """The RIHS01 hash rosidl generated for ``ros_type``, read from its type description
    ``share/<pkg>/<msg|srv>/<Name>.json`` under ``interface_prefixes()``; None where no prefix has it."""
    pkg, kind, type_name = _split_type(ros_type)
    for prefix in interface_prefixes():
        path = prefix / "share" / pkg / kind / f"{type_name}.json"
        if path.is_file():
            try:
                hashes = json.loads(path.read_text(encoding="utf-8"))["type_hashes"]
                return next(h["hash_string"] for h in hashes if h["type_name"] == ros_type)
            except (OSError, ValueError, KeyError, TypeError, StopIteration) as exc:
                raise TypeHashError(f"{path}: no type hash for {ros_type} in this type description ({exc!r})") from exc
    return None


@lru_cache(maxsize=None)
def type_hash(ros_type: str) -> str:
    """``RIHS01_<64 hex>`` of ``ros_type`` as rosidl computed it (never typed by hand).

    Taken from the installed type description (``installed_type_hash``) where this machine has the generated
    interfaces; a client without any ROS interfaces falls back to ``SHIPPED_TYPE_HASHES``, a table generated
    from those same files (``python -m snce_nav.zenoh.dialect``; a test checks it still equals them)."""
    found = installed_type_hash(ros_type)
    if found is None:
        found = SHIPPED_TYPE_HASHES.get(ros_type)
    if found is None:
        prefixes = ", ".join(map(str, interface_prefixes()))
        raise TypeHashError(f"no RIHS01 type hash for {ros_type}: no share/{ros_type.split('/')[0]}/ type "
                            f"description under {prefixes}, and not in the shipped table")
    return found


def type_hash_table(types: tuple[str, ...] = HASHED_TYPES) -> dict[str, str]:
    """The installed hashes of ``types``, as ``SHIPPED_TYPE_HASHES`` holds them."""
    table = {t: installed_type_hash(t) for t in types}
    missing = [t for t, h in table.items() if h is None]
    if missing:
        raise TypeHashError(f"no installed type description for {', '.join(missing)}")
    return table  # type: ignore[return-value]


def write_type_hash_table(path: Path) -> None:
    """Regenerate the shipped table module from the installed interfaces."""
    body = "".join(f"    {t!r}: {h!r},\n" for t, h in type_hash_table().items())
    doc = ('"""RIHS01 type hashes of the bridged interfaces, generated from rosidl\'s type descriptions by\n'
           '``python -m snce_nav.zenoh.dialect``; the fallback of ``dialect.type_hash`` on machines without ROS\n'
           'interfaces. Do not edit: the tests compare it with the installed interfaces."""\n')
    path.write_text(doc + f"SHIPPED_TYPE_HASHES: dict[str, str] = {{\n{body}}}\n", encoding="utf-8")


# --- attachment --------------------------------------------------------------------------------------------

_ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE}s")


@dataclass
class Attachment:
    """rmw_zenoh's per-sample attachment: int64 sequence number, int64 source timestamp (ns), then the gid as
    a serialized sequence (length byte, 16 bytes), little endian: 33 bytes."""

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes

    def encode(self) -> bytes:
        if len(self.source_gid) != GID_SIZE:
            raise ValueError(f"source_gid must be {GID_SIZE} bytes, got {len(self.source_gid)}")
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp_ns, GID_SIZE, bytes(self.source_gid))

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        """Parse an attachment; anything but exactly rmw_zenoh's layout raises ``MalformedPayloadError``."""
        if len(data) != _ATTACHMENT.size:
            raise MalformedPayloadError(f"attachment of {len(data)} bytes, expected {_ATTACHMENT.size}")
        seq, stamp, gid_len, gid = _ATTACHMENT.unpack(data)
        if gid_len != GID_SIZE:
            raise MalformedPayloadError(f"attachment gid length {gid_len}, expected {GID_SIZE}")
        return cls(seq, stamp, gid)


def entity_gid(token_key: str) -> bytes:
    """The 16-byte gid of the entity behind liveliness token ``token_key``, as rmw_zenoh computes it: the
    XXH3-128 hash of the key, its low 64 bits then its high 64 bits, each little endian (the 128-bit value
    little endian)."""
    return xxhash.xxh3_128_intdigest(token_key.encode()).to_bytes(GID_SIZE, "little")


def required_attachment(raw: bytes | None) -> Attachment:
    """A sample's or query's attachment, which rmw_zenoh requires: ``MalformedPayloadError`` when it is
    missing or is not exactly rmw_zenoh's 33 bytes (rmw_zenoh drops such samples and refuses such requests)."""
    if raw is None:
        raise MalformedPayloadError("no attachment (rmw_zenoh drops samples and requests without one)")
    return Attachment.decode(raw)


# --- liveliness tokens -------------------------------------------------------------------------------------

def mangle(name: str) -> str:
    """A name as a single key chunk: ``/`` -> ``%``; an empty name or ``/`` is ``%``."""
    return name.replace("/", "%") if name and name != "/" else "%"


def demangle(chunk: str) -> str:
    """The inverse of ``mangle`` (``%`` alone is the root namespace ``/``)."""
    return "/" if chunk == "%" else chunk.replace("%", "/")


def qos_token(*, reliable: bool = True, transient_local: bool = False, depth: int = 10) -> str:
    """rmw_zenoh's compact QoS field: ``<reliability>:<durability>:<history>,<depth>:<deadline>:<lifespan>:
    <liveliness>``, empty where the value is rmw's default (reliable, volatile, keep_last, infinite durations)."""
    return f"{'' if reliable else '2'}:{'1' if transient_local else ''}:,{int(depth)}:,:,:,,"


def _node_part(domain_id: int, zid: str, node_id: int, entity_id: int, kind: EntityKind, namespace: str,
               node_name: str, enclave: str) -> str:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    return (f"{ADMIN_SPACE}/{int(domain_id)}/{zid}/{int(node_id)}/{int(entity_id)}/{kind.value}/"
            f"{mangle(enclave)}/{mangle(ns)}/{mangle(node_name)}")


def node_token(*, domain_id: int, zid: str, node_id: int, node_name: str, namespace: str = "/",
               enclave: str = "/") -> str:
    """``@ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node_name>``.

    ``zid`` is the session's Zenoh id (``str(session.zid())``), ``node_id`` a number unique in the session."""
    return _node_part(domain_id, zid, node_id, node_id, EntityKind.NODE, namespace, node_name, enclave)


def _endpoint_token(kind: EntityKind, *, domain_id: int, zid: str, node_id: int, entity_id: int, node_name: str,
                    name: str, ros_type: str, namespace: str = "/", enclave: str = "/", qos: str = DEFAULT_QOS) -> str:
    fq = fully_qualified_name(name, namespace)
    return (_node_part(domain_id, zid, node_id, entity_id, kind, namespace, node_name, enclave)
            + f"/{mangle(fq)}/{dds_type_name(ros_type)}/{type_hash(ros_type)}/{qos}")


def publisher_token(**kw) -> str:
    """``.../MP/<enclave>/<namespace>/<node>/<mangled fq topic>/<DDS type>/<type hash>/<qos>``; keywords:
    domain_id, zid, node_id, entity_id (unique in the session), node_name, name (relative names resolve under
    namespace), ros_type, namespace, enclave, qos (``qos_token``)."""
    return _endpoint_token(EntityKind.PUBLISHER, **kw)


def subscription_token(**kw) -> str:
    """As ``publisher_token``, kind ``MS``."""
    return _endpoint_token(EntityKind.SUBSCRIPTION, **kw)


def service_token(**kw) -> str:
    """As ``publisher_token`` for a service server (kind ``SS``), ``ros_type`` a ``pkg/srv/Name``."""
    return _endpoint_token(EntityKind.SERVICE, **kw)


def client_token(**kw) -> str:
    """As ``service_token`` for a service client (kind ``SC``)."""
    return _endpoint_token(EntityKind.CLIENT, **kw)


def parse_token(key: str) -> dict | None:
    """A liveliness key as a dict, or None for a key that is not an rmw_zenoh entity token.

    Keys: domain_id (int), zid, node_id, entity_id, kind (``EntityKind``), enclave, namespace, node_name; for
    endpoints also name (fully qualified), dds_type, ros_type, type_hash, qos."""
    parts = str(key).split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE:
        return None
    try:
        kind = EntityKind(parts[5])
        info: dict = {"domain_id": int(parts[1]), "zid": parts[2], "node_id": parts[3], "entity_id": parts[4],
                      "kind": kind, "enclave": demangle(parts[6]), "namespace": demangle(parts[7]),
                      "node_name": demangle(parts[8])}
        if kind is EntityKind.NODE:
            return info if len(parts) == 9 else None
        if len(parts) != 13:
            return None
        info.update(name=demangle(parts[9]), dds_type=parts[10], ros_type=ros_type_name(parts[10]),
                    type_hash=parts[11], qos=parts[12])
        return info
    except (ValueError, MalformedPayloadError):  # InvalidNameError is a ValueError too
        return None


if __name__ == "__main__":
    write_type_hash_table(Path(__file__).with_name("type_hashes.py"))
    print(f"wrote {Path(__file__).with_name('type_hashes.py')}")
