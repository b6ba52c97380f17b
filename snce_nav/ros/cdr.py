"""Fast CDR (XCDR1, little endian) encoding of the messages on the lockstep path, without Python message objects.

rclpy converts every message to and from nested Python objects, which costs about 0.1 ms per CrowdState on
this project's machines, on both ends of every simulation step. The nodes therefore publish and subscribe
the serialized bytes (``raw=True``) of the hot topics and use these codecs. The bytes are exactly what rmw
produces for the same message (tests compare against ``rclpy.serialization``), so every other subscriber,
recorder or tool sees ordinary ``snce_nav_msgs/msg/CrowdState`` and ``geometry_msgs/msg/Twist`` messages.

Layout rules used (OMG CDR v1, as Fast DDS writes it): a 4-byte encapsulation header ``00 01 00 00``;
primitives aligned to their size relative to the first byte after the header; strings as uint32 length
(including the NUL) + bytes + NUL; sequences as uint32 count + elements.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from snce_nav.ros.errors import MalformedMessageError

CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: CDR, little endian, no options
AGENT_DOUBLES = 12  # AgentState: position xyz, velocity xyz, radius, v_pref, theta, goal xyz
_U32 = struct.Struct("<I")


@dataclass
class CrowdStateData:
    """A decoded ``snce_nav_msgs/msg/CrowdState``. Agent rows: see ``AGENT_DOUBLES``; z components kept."""

    stamp_ns: int
    frame_id: str
    episode_id: int
    step: int
    seed: int
    robot_id: int
    robot: np.ndarray  # (12,) float64
    human_ids: np.ndarray  # (N,) int32
    humans: np.ndarray  # (N, 12) float64

    # Views in the simulator's terms (world frame `map`, SI units).
    @property
    def robot_pos(self) -> np.ndarray:  # (2,)
        return self.robot[0:2]

    @property
    def robot_vel(self) -> np.ndarray:  # (2,)
        return self.robot[3:5]

    @property
    def robot_radius(self) -> float:
        return float(self.robot[6])

    @property
    def robot_v_pref(self) -> float:
        return float(self.robot[7])

    @property
    def robot_theta(self) -> float:
        return float(self.robot[8])

    @property
    def robot_goal(self) -> np.ndarray:  # (2,)
        return self.robot[9:11]

    @property
    def human_pos(self) -> np.ndarray:  # (N, 2)
        return self.humans[:, 0:2]

    @property
    def human_vel(self) -> np.ndarray:  # (N, 2)
        return self.humans[:, 3:5]

    @property
    def human_radius(self) -> np.ndarray:  # (N,)
        return self.humans[:, 6]

    @property
    def human_v_pref(self) -> np.ndarray:  # (N,)
        return self.humans[:, 7]

    @property
    def human_goal(self) -> np.ndarray:  # (N, 2)
        return self.humans[:, 9:11]


def agent_row(pos, vel, radius: float, v_pref: float, theta: float, goal) -> np.ndarray:
    """One AgentState as the (12,) row the codec uses (z = 0)."""
    return np.array([pos[0], pos[1], 0.0, vel[0], vel[1], 0.0, radius, v_pref, theta, goal[0], goal[1], 0.0],
                    dtype=np.float64)


class Layout:
    """Builds a struct format while tracking CDR alignment (offsets relative to the payload start); the Zenoh
    side's codecs (``snce_nav.zenoh.wire``) build theirs with it too."""

    def __init__(self) -> None:
        self.fmt = ["<"]
        self.offset = 0

    def align(self, n: int) -> None:
        pad = (-self.offset) % n
        if pad:
            self.fmt.append(f"{pad}x")
            self.offset += pad

    def add(self, code: str, size: int, count: int = 1) -> None:
        self.align(size)
        self.fmt.append(f"{count}{code}" if count != 1 else code)
        self.offset += size * count

    def add_string(self, nbytes_with_nul: int) -> None:
        self.add("I", 4)
        self.fmt.append(f"{nbytes_with_nul}s")
        self.offset += nbytes_with_nul

    def struct(self) -> struct.Struct:
        return struct.Struct("".join(self.fmt))


def _header(layout: Layout, frame_len: int) -> None:
    layout.add("i", 4)  # stamp.sec
    layout.add("I", 4)  # stamp.nanosec
    layout.add_string(frame_len)


@lru_cache(maxsize=64)
def _crowd_struct(frame_len: int, n_humans: int) -> tuple[struct.Struct, int]:
    """The struct of a CrowdState whose frame_id takes ``frame_len`` bytes (with NUL) and with N humans."""
    lay = Layout()
    _header(lay, frame_len)
    lay.add("I", 4)  # episode_id
    lay.add("I", 4)  # step
    lay.add("q", 8)  # seed
    lay.add("i", 4)  # robot.id
    lay.add("d", 8, AGENT_DOUBLES)
    lay.add("I", 4)  # humans: sequence length
    seq_offset = lay.offset - 4
    for _ in range(n_humans):
        lay.add("i", 4)
        lay.add("d", 8, AGENT_DOUBLES)
    return lay.struct(), seq_offset


def _split_stamp(stamp_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(int(stamp_ns), 10**9)
    return sec, nanosec


def encode_crowd_state(state: CrowdStateData) -> bytes:
    """Serialize a CrowdState (as rmw would) from arrays."""
    frame = state.frame_id.encode("utf-8") + b"\x00"
    humans = np.asarray(state.humans, dtype=np.float64).reshape(-1, AGENT_DOUBLES)
    n = len(humans)
    st, _ = _crowd_struct(len(frame), n)
    sec, nanosec = _split_stamp(state.stamp_ns)
    values: list = [sec, nanosec, len(frame), frame, int(state.episode_id), int(state.step), int(state.seed),
                    int(state.robot_id), *np.asarray(state.robot, dtype=np.float64).tolist(), n]
    ids = np.asarray(state.human_ids).tolist()
    for i, row in enumerate(humans.tolist()):
        values.append(int(ids[i]))
        values.extend(row)
    try:
        return CDR_LE + st.pack(*values)
    except struct.error as err:
        raise MalformedMessageError(f"CrowdState seed={state.seed} step={state.step}: cannot encode: {err}") from err


def _check_header(data: bytes, what: str) -> None:
    if len(data) < 4 or data[:2] != CDR_LE[:2]:
        raise MalformedMessageError(f"{what}: not little-endian CDR (header {bytes(data[:4]).hex()})")


def decode_crowd_state(data: bytes) -> CrowdStateData:
    """Deserialize a CrowdState; raises MalformedMessageError on anything that does not decode."""
    data = bytes(data)
    _check_header(data, "CrowdState")
    try:
        (frame_len,) = _U32.unpack_from(data, 4 + 8)
        if frame_len < 1 or frame_len > 4096:
            raise MalformedMessageError(f"CrowdState: field 'header.frame_id' has an impossible length {frame_len}")
        _, seq_offset = _crowd_struct(frame_len, 0)
        (n,) = _U32.unpack_from(data, 4 + seq_offset)
        if n > 10_000:
            raise MalformedMessageError(f"CrowdState: field 'humans' has an impossible length {n}")
        st, _ = _crowd_struct(frame_len, n)
        if len(data) < 4 + st.size:
            raise MalformedMessageError(f"CrowdState: {len(data)} bytes, {4 + st.size} needed for {n} humans")
        v = st.unpack_from(data, 4)
    except struct.error as err:
        raise MalformedMessageError(f"CrowdState: does not decode: {err}") from err
    frame = v[3].rstrip(b"\x00").decode("utf-8", errors="replace")
    robot = np.array(v[8:8 + AGENT_DOUBLES], dtype=np.float64)
    rest = v[8 + AGENT_DOUBLES + 1:]
    if n:
        table = np.array(rest, dtype=np.float64).reshape(n, 1 + AGENT_DOUBLES)
        human_ids = table[:, 0].astype(np.int32)
        humans = np.ascontiguousarray(table[:, 1:])
    else:
        human_ids = np.zeros(0, dtype=np.int32)
        humans = np.zeros((0, AGENT_DOUBLES))
    return CrowdStateData(stamp_ns=v[0] * 10**9 + v[1], frame_id=frame, episode_id=v[4], step=v[5], seed=v[6],
                          robot_id=v[7], robot=robot, human_ids=human_ids, humans=humans)


# ------------------------------------------------------------------------------------------ Twist
_TWIST = struct.Struct("<6d")


def encode_twist(linear_x: float, linear_y: float, angular_z: float) -> bytes:
    """geometry_msgs/msg/Twist with linear (x, y, 0) and angular (0, 0, z)."""
    return CDR_LE + _TWIST.pack(float(linear_x), float(linear_y), 0.0, 0.0, 0.0, float(angular_z))


def decode_twist(data: bytes) -> np.ndarray:
    """geometry_msgs/msg/Twist -> (6,) linear xyz, angular xyz."""
    data = bytes(data)
    _check_header(data, "Twist")
    try:
        return np.array(_TWIST.unpack_from(data, 4), dtype=np.float64)
    except struct.error as err:
        raise MalformedMessageError(f"Twist: does not decode: {err}") from err


@lru_cache(maxsize=16)
def _twist_stamped_struct(frame_len: int) -> struct.Struct:
    lay = Layout()
    _header(lay, frame_len)
    lay.add("d", 8, 6)
    return lay.struct()


def encode_twist_stamped(stamp_ns: int, frame_id: str, linear_x: float, linear_y: float, angular_z: float) -> bytes:
    """geometry_msgs/msg/TwistStamped."""
    frame = frame_id.encode("utf-8") + b"\x00"
    sec, nanosec = _split_stamp(stamp_ns)
    return CDR_LE + _twist_stamped_struct(len(frame)).pack(
        sec, nanosec, len(frame), frame, float(linear_x), float(linear_y), 0.0, 0.0, 0.0, float(angular_z))


def decode_twist_stamped(data: bytes) -> tuple[int, str, np.ndarray]:
    """geometry_msgs/msg/TwistStamped -> (stamp_ns, frame_id, (6,) linear xyz, angular xyz)."""
    data = bytes(data)
    _check_header(data, "TwistStamped")
    try:
        (frame_len,) = _U32.unpack_from(data, 4 + 8)
        if frame_len < 1 or frame_len > 4096:
            raise MalformedMessageError(f"TwistStamped: field 'header.frame_id' has an impossible length {frame_len}")
        v = _twist_stamped_struct(frame_len).unpack_from(data, 4)
    except struct.error as err:
        raise MalformedMessageError(f"TwistStamped: does not decode: {err}") from err
    frame = v[3].rstrip(b"\x00").decode("utf-8", errors="replace")
    return v[0] * 10**9 + v[1], frame, np.array(v[4:10], dtype=np.float64)


# ------------------------------------------------------------------------------------- Odometry, Clock
_CLOCK = struct.Struct("<iI")


def encode_clock(stamp_ns: int) -> bytes:
    """rosgraph_msgs/msg/Clock."""
    return CDR_LE + _CLOCK.pack(*_split_stamp(stamp_ns))


@lru_cache(maxsize=16)
def _odometry_struct(frame_len: int, child_len: int) -> struct.Struct:
    lay = Layout()
    _header(lay, frame_len)
    lay.add_string(child_len)
    lay.add("d", 8, 7 + 36 + 6 + 36)  # pose (position, orientation), covariance, twist, covariance
    return lay.struct()


_ZERO_COV = (0.0,) * 36


def encode_odometry(stamp_ns: int, frame_id: str, child_frame_id: str, position, orientation_xyzw, linear,
                    angular) -> bytes:
    """nav_msgs/msg/Odometry with zero covariances (the simulator's state is exact)."""
    frame = frame_id.encode("utf-8") + b"\x00"
    child = child_frame_id.encode("utf-8") + b"\x00"
    sec, nanosec = _split_stamp(stamp_ns)
    return CDR_LE + _odometry_struct(len(frame), len(child)).pack(
        sec, nanosec, len(frame), frame, len(child), child, *map(float, position), *map(float, orientation_xyzw),
        *_ZERO_COV, *map(float, linear), *map(float, angular), *_ZERO_COV)
