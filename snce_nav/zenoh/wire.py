"""One lane's ROS 2 wire format on Zenoh, without rclpy: the keys and codecs both ends use.

A *lane* is one simulator episode stream: ``crowd/state`` and ``episode/status`` out, ``cmd_vel`` in, the
``crowd/reset`` service; lane k of K lives in the namespace ``/lane<k>`` (K = 1: the root namespace, where
sim_node and the bridge put it). Both ends of the link use this module: the lanes server
(``snce_nav.zenoh.lanes``) and the remote evaluator (``snce_nav.zenoh.remote``); their publishers and
inbox are ``snce_nav.zenoh.endpoints``. The keys and attachments
are the dialect's (``snce_nav.zenoh.dialect``), so a stock rmw_zenoh peer, or the bridge, is the far side
just as well.

Codecs: CrowdState and Twist are ``snce_nav.ros.cdr``'s, wrapped here to take exactly one message of the
type; EpisodeStatus and the ResetEpisode request and response are here (the same CDR rules; tests compare
them with rclpy's serializer). ``LANE_NODE`` and ``LANE_QOS``: the one node name and QoS every side
advertises for a lane's endpoints.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from snce_nav.data.conventions import FRAME_ID
from snce_nav.ros import cdr, names
from snce_nav.ros.cdr import AGENT_DOUBLES, CDR_LE, CrowdStateData, Layout
from snce_nav.ros.episodes import StatusData
from snce_nav.ros.errors import MalformedMessageError
from snce_nav.sim.episode import Outcome
from snce_nav.zenoh import dialect as dl
from snce_nav.zenoh.dialect import Dialect, service_key, topic_key

STATE_TYPE = "snce_nav_msgs/msg/CrowdState"
STATUS_TYPE = "snce_nav_msgs/msg/EpisodeStatus"
TWIST_TYPE = "geometry_msgs/msg/Twist"
RESET_TYPE = "snce_nav_msgs/srv/ResetEpisode"
_U32 = struct.Struct("<I")


# One node name and one QoS per topic, whichever sim is behind the serve: a lane's endpoints are sim_node's
# (the node that owns them in the ROS graph of ``serve --sim ros``), reliable and volatile on Zenoh (neither
# side keeps history for late joiners), with the depths sim_node's DDS endpoints have.
LANE_NODE = "sim_node"
COMMAND_NODE = "policy_node"  # the bridge's cmd_vel publisher with cmd_vel_source dds
EVALUATOR_NODE = "snce_nav_evaluator"  # the remote evaluator's node
LANE_QOS: dict[str, str] = {
    names.CROWD_STATE: dl.qos_token(depth=10), names.EPISODE_STATUS: dl.qos_token(depth=100),
    names.CMD_VEL: dl.qos_token(depth=10), names.ODOM: dl.qos_token(depth=10), names.MARKERS: dl.qos_token(depth=10),
    names.RESET_SERVICE: dl.DEFAULT_QOS}


def lane_namespace(lane: int, lanes: int) -> str:
    """``/lane<k>`` when there are several lanes; the root namespace for a single one."""
    return "" if lanes == 1 else f"/lane{int(lane)}"


def stats_key(domain_id: int = 0) -> str:
    """The lanes server's queryable: JSON with its figures (steps, malformed payloads dropped, per lane)."""
    return f"@snce_nav/{int(domain_id)}/lanes/stats"


def ready_key(domain_id: int = 0) -> str:
    """Matches the stats queryable of a lanes server or a bridge; each declares it last, once serving."""
    return f"@snce_nav/{int(domain_id)}/*/stats"


@dataclass(frozen=True)
class LaneKeys:
    """The Zenoh keys of one lane's topics and reset service in a dialect."""

    namespace: str
    state: str
    status: str
    cmd_vel: str
    reset: str

    @classmethod
    def make(cls, dialect: Dialect | str, namespace: str = "", domain_id: int = 0) -> "LaneKeys":
        kw = {"domain_id": domain_id, "namespace": namespace}
        return cls(namespace=namespace, state=topic_key(dialect, names.CROWD_STATE, STATE_TYPE, **kw),
                   status=topic_key(dialect, names.EPISODE_STATUS, STATUS_TYPE, **kw),
                   cmd_vel=topic_key(dialect, names.CMD_VEL, TWIST_TYPE, **kw),
                   reset=service_key(dialect, names.RESET_SERVICE, RESET_TYPE, **kw))


# ------------------------------------------------------------------------------------------ codecs
# Every decoder here takes exactly one message of its type: the right encapsulation, strings that end in
# their NUL, booleans and enums with a meaning, and exactly as many bytes as those fields take (a payload of
# another type, truncated or with bytes appended, raises MalformedMessageError).
def _check(data: bytes, what: str) -> bytes:
    data = bytes(data)
    if len(data) < 4 or data[:2] != CDR_LE[:2]:
        raise MalformedMessageError(f"{what}: not little-endian CDR (header {data[:4].hex()})")
    return data


def _exact(data: bytes, size: int, what: str) -> None:
    if len(data) != size:
        raise MalformedMessageError(f"{what}: {len(data)} bytes, a {what} with these fields has exactly {size}")


def _nul(data: bytes, end: int, what: str, field_name: str) -> None:
    if end > len(data) or data[end - 1] != 0:
        raise MalformedMessageError(f"{what}: field '{field_name}' does not end in NUL")


TWIST_SIZE = 4 + 48  # encapsulation + linear xyz, angular xyz


def decode_twist(data: bytes) -> np.ndarray:
    """geometry_msgs/msg/Twist -> (6,) linear xyz, angular xyz; exactly ``TWIST_SIZE`` bytes."""
    data = _check(data, "Twist")
    _exact(data, TWIST_SIZE, "Twist")
    return cdr.decode_twist(data)


@lru_cache(maxsize=16)
def _twist_stamped_size(frame_len: int) -> int:
    lay = Layout()
    lay.add("i", 4)
    lay.add("I", 4)
    lay.add_string(frame_len)
    lay.add("d", 8, 6)
    return 4 + lay.offset


def decode_twist_stamped(data: bytes) -> tuple[int, str, np.ndarray]:
    """geometry_msgs/msg/TwistStamped, exactly its size."""
    data = _check(data, "TwistStamped")
    frame_len = _string_length(data, 4 + 8, "TwistStamped", "header.frame_id")
    _exact(data, _twist_stamped_size(frame_len), "TwistStamped")
    _nul(data, 4 + 12 + frame_len, "TwistStamped", "header.frame_id")
    return cdr.decode_twist_stamped(data)


@lru_cache(maxsize=64)
def _crowd_layout(frame_len: int, n_humans: int) -> tuple[int, int]:
    """(offset of the humans count, total size) of a CrowdState."""
    lay = Layout()
    lay.add("i", 4)
    lay.add("I", 4)
    lay.add_string(frame_len)
    lay.add("I", 4)  # episode_id
    lay.add("I", 4)  # step
    lay.add("q", 8)  # seed
    lay.add("i", 4)  # robot.id
    lay.add("d", 8, AGENT_DOUBLES)
    lay.add("I", 4)
    count_at = 4 + lay.offset - 4
    for _ in range(n_humans):
        lay.add("i", 4)
        lay.add("d", 8, AGENT_DOUBLES)
    return count_at, 4 + lay.offset


def decode_crowd_state(data: bytes) -> CrowdStateData:
    """snce_nav_msgs/msg/CrowdState, exactly its size for the frame id and number of humans it declares."""
    data = _check(data, "CrowdState")
    frame_len = _string_length(data, 4 + 8, "CrowdState", "header.frame_id")
    _nul(data, 4 + 12 + frame_len, "CrowdState", "header.frame_id")
    count_at, _ = _crowd_layout(frame_len, 0)
    try:
        (n,) = _U32.unpack_from(data, count_at)
    except struct.error as err:
        raise MalformedMessageError(f"CrowdState: does not decode: {err}") from err
    if n > 10_000:
        raise MalformedMessageError(f"CrowdState: field 'humans' has an impossible length {n}")
    _exact(data, _crowd_layout(frame_len, n)[1], "CrowdState")
    return cdr.decode_crowd_state(data)


def _string_length(data: bytes, offset: int, what: str, field_name: str) -> int:
    try:
        (n,) = _U32.unpack_from(data, offset)
    except struct.error as err:
        raise MalformedMessageError(f"{what}: does not decode: {err}") from err
    if n < 1 or n > 4096:
        raise MalformedMessageError(f"{what}: field '{field_name}' has an impossible length {n}")
    return n


def _status_layout(frame_len: int) -> Layout:
    """EpisodeStatus up to its phase string: header, episode_id, seed."""
    lay = Layout()
    lay.add("i", 4)  # header.stamp.sec
    lay.add("I", 4)  # header.stamp.nanosec
    lay.add_string(frame_len)
    lay.add("I", 4)  # episode_id
    lay.add("q", 8)  # seed
    return lay


@lru_cache(maxsize=64)
def _status_struct(frame_len: int, phase_len: int) -> struct.Struct:
    lay = _status_layout(frame_len)
    lay.add_string(phase_len)
    lay.add("B", 1)  # outcome
    lay.add("d", 8, 3)  # time, discounted_return, min_separation
    lay.add("I", 4)  # steps
    return lay.struct()


def encode_episode_status(status: StatusData, stamp_ns: int, frame_id: str = FRAME_ID) -> bytes:
    """snce_nav_msgs/msg/EpisodeStatus (its outcome constants equal ``Outcome``'s values)."""
    frame, phase = frame_id.encode() + b"\x00", status.phase.encode() + b"\x00"
    sec, nanosec = divmod(int(stamp_ns), 10**9)
    return CDR_LE + _status_struct(len(frame), len(phase)).pack(
        sec, nanosec, len(frame), frame, int(status.episode_id), int(status.seed), len(phase), phase,
        int(status.outcome), float(status.time), float(status.discounted_return), float(status.min_separation),
        int(status.steps))


def decode_episode_status(data: bytes) -> StatusData:
    """EpisodeStatus -> StatusData; MalformedMessageError on anything that does not decode."""
    data = _check(data, "EpisodeStatus")
    frame_len = _string_length(data, 4 + 8, "EpisodeStatus", "header.frame_id")
    _nul(data, 4 + 12 + frame_len, "EpisodeStatus", "header.frame_id")
    phase_at = 4 + _status_layout(frame_len).offset
    phase_len = _string_length(data, phase_at, "EpisodeStatus", "phase")
    _nul(data, phase_at + 4 + phase_len, "EpisodeStatus", "phase")
    st = _status_struct(frame_len, phase_len)
    _exact(data, 4 + st.size, "EpisodeStatus")
    try:
        v = st.unpack_from(data, 4)
    except struct.error as err:
        raise MalformedMessageError(f"EpisodeStatus: does not decode: {err}") from err
    try:
        outcome = Outcome(v[8])
    except ValueError:
        raise MalformedMessageError(f"EpisodeStatus: field 'outcome' has no meaning: {v[8]}") from None
    return StatusData(episode_id=v[4], seed=v[5], phase=v[7].rstrip(b"\x00").decode(errors="replace"),
                      outcome=outcome, time=v[9], discounted_return=v[10], min_separation=v[11], steps=v[12])


@lru_cache(maxsize=16)
def _request_struct(phase_len: int) -> struct.Struct:
    lay = Layout()
    lay.add_string(phase_len)
    lay.add("q", 8)
    return lay.struct()


def encode_reset_request(phase: str, seed: int) -> bytes:
    """ResetEpisode.Request (phase "" = the simulator's own; seed -1 = its next case)."""
    raw = phase.encode() + b"\x00"
    return CDR_LE + _request_struct(len(raw)).pack(len(raw), raw, int(seed))


def decode_reset_request(data: bytes) -> tuple[str, int]:
    data = _check(data, "ResetEpisode request")
    n = _string_length(data, 4, "ResetEpisode request", "phase")
    _nul(data, 8 + n, "ResetEpisode request", "phase")
    _exact(data, 4 + _request_struct(n).size, "ResetEpisode request")
    try:
        _, raw, seed = _request_struct(n).unpack_from(data, 4)
    except struct.error as err:
        raise MalformedMessageError(f"ResetEpisode request: does not decode: {err}") from err
    return raw.rstrip(b"\x00").decode(errors="replace"), seed


@dataclass
class ResetResponse:
    success: bool
    message: str
    episode_id: int
    seed: int


@lru_cache(maxsize=64)
def _response_struct(message_len: int) -> struct.Struct:
    lay = Layout()
    lay.add("?", 1)
    lay.add_string(message_len)
    lay.add("I", 4)
    lay.add("q", 8)
    return lay.struct()


def encode_reset_response(response: ResetResponse) -> bytes:
    raw = response.message.encode() + b"\x00"
    return CDR_LE + _response_struct(len(raw)).pack(bool(response.success), len(raw), raw,
                                                    int(response.episode_id), int(response.seed))


def decode_reset_response(data: bytes) -> ResetResponse:
    data = _check(data, "ResetEpisode response")
    n = _string_length(data, 8, "ResetEpisode response", "message")
    _nul(data, 12 + n, "ResetEpisode response", "message")
    _exact(data, 4 + _response_struct(n).size, "ResetEpisode response")
    try:
        ok, _, raw, episode_id, seed = _response_struct(n).unpack_from(data, 4)
    except struct.error as err:
        raise MalformedMessageError(f"ResetEpisode response: does not decode: {err}") from err
    if data[4] > 1:
        raise MalformedMessageError(f"ResetEpisode response: field 'success' is {data[4]}, not a boolean")
    return ResetResponse(bool(ok), raw.rstrip(b"\x00").decode(errors="replace"), episode_id, seed)
