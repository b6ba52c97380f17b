"""One lane's ROS 2 endpoints on a Zenoh session, without rclpy: keys, codecs, publishers with attachments.

A *lane* is one simulator episode stream: ``crowd/state`` and ``episode/status`` out, ``cmd_vel`` in, the
``crowd/reset`` service; lane k of K lives in the namespace ``/lane<k>`` (K = 1: the root namespace, where
sim_node and the bridge put it). Both ends of the link use this module: the lanes server
(``snce_nav.zenoh.lanes``) and the remote evaluator (``snce_nav.zenoh.remote``). The keys and attachments
are the dialect's (``snce_nav.zenoh.dialect``), so a stock rmw_zenoh peer, or the bridge, is the far side
just as well.

Codecs: CrowdState and Twist are ``snce_nav.ros.cdr``'s; EpisodeStatus and the ResetEpisode request and
response are here (the same CDR rules; tests compare them with rclpy's serializer).
"""
from __future__ import annotations

import math
import os
import queue
import struct
import time
from dataclasses import dataclass, field
from functools import lru_cache

import zenoh

from snce_nav.data.conventions import FRAME_ID
from snce_nav.ros import names
from snce_nav.ros.cdr import CDR_LE, _Layout
from snce_nav.ros.episodes import StatusData
from snce_nav.ros.errors import MalformedMessageError
from snce_nav.sim.episode import Outcome
from snce_nav.zenoh.dialect import GID_SIZE, Attachment, Dialect, service_key, topic_key

STATE_TYPE = "snce_nav_msgs/msg/CrowdState"
STATUS_TYPE = "snce_nav_msgs/msg/EpisodeStatus"
TWIST_TYPE = "geometry_msgs/msg/Twist"
RESET_TYPE = "snce_nav_msgs/srv/ResetEpisode"
_U32 = struct.Struct("<I")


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
def _check(data: bytes, what: str) -> bytes:
    data = bytes(data)
    if len(data) < 4 or data[:2] != CDR_LE[:2]:
        raise MalformedMessageError(f"{what}: not little-endian CDR (header {data[:4].hex()})")
    return data


def _string_length(data: bytes, offset: int, what: str, field_name: str) -> int:
    try:
        (n,) = _U32.unpack_from(data, offset)
    except struct.error as err:
        raise MalformedMessageError(f"{what}: does not decode: {err}") from err
    if n < 1 or n > 4096:
        raise MalformedMessageError(f"{what}: field '{field_name}' has an impossible length {n}")
    return n


def _status_layout(frame_len: int) -> _Layout:
    """EpisodeStatus up to its phase string: header, episode_id, seed."""
    lay = _Layout()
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
    phase_len = _string_length(data, 4 + _status_layout(frame_len).offset, "EpisodeStatus", "phase")
    st = _status_struct(frame_len, phase_len)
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
    lay = _Layout()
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
    lay = _Layout()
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
    try:
        ok, _, raw, episode_id, seed = _response_struct(n).unpack_from(data, 4)
    except struct.error as err:
        raise MalformedMessageError(f"ResetEpisode response: does not decode: {err}") from err
    return ResetResponse(bool(ok), raw.rstrip(b"\x00").decode(errors="replace"), episode_id, seed)


# ------------------------------------------------------------------------------------------ endpoints
class Publisher:
    """A Zenoh publisher that puts every sample with rmw_zenoh's attachment (sequence number, wall-clock
    source timestamp, this publisher's gid). Reliable and blocking on congestion: lockstep loses nothing."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.key = key
        self.gid = os.urandom(GID_SIZE)
        self.sequence = 0
        self.publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                   reliability=zenoh.Reliability.RELIABLE)

    def put(self, payload: bytes) -> None:
        self.sequence += 1
        self.publisher.put(payload, attachment=Attachment(self.sequence, time.time_ns(), self.gid).encode())

    def matching(self) -> bool:
        """Whether a subscriber listens on the key."""
        return bool(self.publisher.matching_status.matching)

    def undeclare(self) -> None:
        self.publisher.undeclare()


class Inbox:
    """What one thread receives: samples from FIFO subscribers it polls, and events that callbacks queue.

    A sample waits in Zenoh's own channel, filled by Zenoh's network thread without Python or the GIL, until
    the loop takes it. A Python callback per sample (Zenoh's default) runs on a thread of its own that needs
    the GIL, and holds up the loop thread meanwhile: a put took until the far side's answer came
    (``benchmarks/zenoh_lanes.py --profile``). A full channel holds Zenoh's network thread up, so lockstep
    loses nothing. Rare events (query replies, liveliness, reset queries) still come through callbacks into
    ``events``. ``wait`` spins (yielding the CPU) until ``spin`` seconds after the last thing came, since in
    lockstep the next one usually comes within a fraction of a millisecond, then naps, from ``nap`` seconds
    growing to ``max_nap`` (an idle loop wakes some 500 times a second and spins not at all).
    """

    def __init__(self, capacity: int = 4096, spin: float = 0.002, nap: float = 0.0002,
                 max_nap: float = 0.002) -> None:
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.capacity, self.spin, self.nap, self.max_nap = capacity, spin, nap, max_nap
        self._subscribers: list[tuple[str, int, zenoh.Subscriber]] = []
        self._last_got, self._nap = -math.inf, nap  # when something last came; the next nap

    def subscribe(self, session: zenoh.Session, key: str, kind: str, lane: int) -> zenoh.Subscriber:
        """Samples on ``key`` arrive from ``take`` as ``(kind, lane, payload bytes)``."""
        subscriber = session.declare_subscriber(key, zenoh.handlers.FifoChannel(self.capacity))
        self._subscribers.append((kind, lane, subscriber))
        return subscriber

    def take(self) -> list[tuple]:
        """Everything that came, without waiting: the samples first, then the queued events (an event's
        samples that came before it are in their channels by the time it is queued)."""
        events = []
        while True:
            try:
                events.append(self.events.get_nowait())
            except queue.Empty:
                break
        samples = []
        for kind, lane, subscriber in self._subscribers:
            sample = subscriber.try_recv()
            while sample is not None:
                samples.append((kind, lane, sample.payload.to_bytes()))
                sample = subscriber.try_recv()
        return samples + events

    def wait(self, timeout: float) -> list[tuple]:
        """What ``take`` returns, once something came or ``timeout`` seconds passed (then maybe nothing)."""
        got = self.take()
        now = time.monotonic()
        deadline = now + timeout
        while not got and now < deadline:
            if now < self._last_got + self.spin:
                os.sched_yield()
            else:
                time.sleep(min(self._nap, deadline - now))
                self._nap = min(self._nap * 1.5, self.max_nap)
            got = self.take()
            now = time.monotonic()
        if got:
            self._last_got, self._nap = now, self.nap
        return got

    def close(self) -> None:
        for *_, subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()


@dataclass
class Dropped:
    """Payloads that did not decode, per key, and the last reason (figures for the JSON and the logs)."""

    counts: dict[str, int] = field(default_factory=dict)
    last: str = ""

    def add(self, key: str, err: Exception) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1
        self.last = f"{key}: {err}"

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def to_dict(self) -> dict:
        return {"total": self.total, "per_key": dict(self.counts), "last": self.last}
