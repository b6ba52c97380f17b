"""Read crowd bags back into per-episode arrays.

The MCAP files are read front to back (no index needed), so the same code reads a finished bag, a bag
directory without metadata.yaml, and, with `allow_partial=True`, a file cut short by a crash. Messages are
decoded with the schemas embedded in the bag. An episode is the run of `/crowd/state` messages from step 0
to the `/episode/status` with a final outcome; `/cmd_vel` (and `/expert/cmd_vel`) messages received after
state t and before state t+1 are action t, exactly one per step. A command after the final state is ignored.

Nothing is decoded before it is checked: the MCAP records are walked here (not by mcap's StreamReader) so
that every CRC the file carries (chunks, data section, summary) is verified and any damage is reported
with the file and the byte offset of the damaged record; `allow_partial` keeps only verified chunks.
"""
from __future__ import annotations

import json
import math
import os
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path, PurePath
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import MCAP0_MAGIC
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

from snce_nav.data import messages as m
from snce_nav.data.conventions import (
    CUSTOM_DATA_KEY,
    SIDECAR_NAME,
    TOPIC_CMD_VEL,
    TOPIC_CROWD_STATE,
    TOPIC_EPISODE_STATUS,
    TOPIC_EXPERT_CMD_VEL,
    Kinematics,
    outcome_from_status,
    twists_to_actions,
)
from snce_nav.data.errors import BagReadError
from snce_nav.sim.episode import EpisodeRecord, Outcome

_TOPIC_TYPES: dict[str, tuple[str, ...]] = {
    TOPIC_CROWD_STATE: (m.CROWD_STATE,),
    TOPIC_CMD_VEL: (m.TWIST, m.TWIST_STAMPED),
    TOPIC_EXPERT_CMD_VEL: (m.TWIST, m.TWIST_STAMPED),
    TOPIC_EPISODE_STATUS: (m.EPISODE_STATUS,),
}


# -- files and metadata ----------------------------------------------------------------------------
def _load_yaml(path: Path) -> dict[str, Any]:
    try:
        data = YAML(typ="safe").load(path.read_text(encoding="utf-8"))
        return dict(data["rosbag2_bagfile_information"])
    except Exception as err:  # unreadable, not YAML, or not a rosbag2 metadata file
        raise BagReadError(f"{path}: not a rosbag2 metadata file: {err}") from err


def _bag_files(path: Path) -> tuple[list[Path], dict[str, Any] | None]:
    """The bag's MCAP files in order and its metadata.yaml content (None when there is none)."""
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise BagReadError(f"{path}: no such bag")
    meta_path = path / "metadata.yaml"
    if not meta_path.exists():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise BagReadError(f"{path}: not a bag: no metadata.yaml and no .mcap file")
        return files, None
    info = _load_yaml(meta_path)
    storage = info.get("storage_identifier")
    if storage != "mcap":
        raise BagReadError(f"{meta_path}: storage {storage!r} is not supported, only 'mcap'")
    if info.get("compression_mode", "") not in ("", "none", "NONE", None):
        raise BagReadError(f"{meta_path}: compression mode {info['compression_mode']!r} is not supported")
    files = [path / PurePath(name).name for name in info.get("relative_file_paths", [])]
    missing = [str(x) for x in files if not x.exists()]
    if missing or not files:
        raise BagReadError(f"{meta_path}: storage files missing: {missing or 'none listed'}")
    return files, info


def read_metadata(path: Path | str) -> dict[str, Any]:
    """The JSON metadata stored by BagWriter (metadata.yaml custom_data, else the sidecar); {} if none."""
    path = Path(path)
    if not path.exists():
        raise BagReadError(f"{path}: no such bag")
    bag_dir = path if path.is_dir() else path.parent
    meta_path = bag_dir / "metadata.yaml"
    if meta_path.exists():
        custom = _load_yaml(meta_path).get("custom_data") or {}
        if CUSTOM_DATA_KEY in custom:
            try:
                return dict(json.loads(custom[CUSTOM_DATA_KEY]))
            except ValueError as err:
                raise BagReadError(f"{meta_path}: custom_data[{CUSTOM_DATA_KEY!r}] is not JSON: {err}") from err
    sidecar = bag_dir / SIDECAR_NAME
    if sidecar.exists():
        try:
            return dict(json.loads(sidecar.read_text(encoding="utf-8")))
        except ValueError as err:
            raise BagReadError(f"{sidecar}: not JSON: {err}") from err
    return {}


# -- MCAP scanning ---------------------------------------------------------------------------------
# the opcodes read here, as plain ints (compared on every record)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _DATA_END = (int(o) for o in (
    Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.DATA_END))
_PREFIX = struct.Struct("<BQ")  # every MCAP record: opcode, body length
_MESSAGE_FIELDS = struct.Struct("<HIQQ")  # a message record's channel id, sequence, log time, publish time


class _Damage(Exception):
    """A file is unreadable from byte `offset` on; `truncated` when the bytes simply end there."""

    def __init__(self, offset: int, text: str, truncated: bool = False) -> None:
        super().__init__(text)
        self.offset, self.text, self.truncated = offset, text, truncated


@dataclass
class _Scan:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[tuple[int, int, int, bytes]] = field(default_factory=list)  # (log_time, seq, channel, data)
    complete: bool = True
    problem: str = ""
    truncated: bool = False

    def add(self, records: list[Any]) -> None:
        for record in records:
            if isinstance(record, tuple):  # (log_time, channel_id, data) of a message
                self.messages.append((record[0], len(self.messages), record[1], record[2]))
            elif isinstance(record, Message):
                self.messages.append((record.log_time, len(self.messages), record.channel_id, record.data))
            elif isinstance(record, Channel):
                self.channels.setdefault(record.id, record)
            elif isinstance(record, Schema):
                self.schemas.setdefault(record.id, record)


class _Exact(BytesIO):
    """A record body whose short reads raise: a damaged length never yields a shortened field."""

    def read(self, size: int | None = -1) -> bytes:
        data = super().read(size)
        if size is not None and size > 0 and len(data) < size:
            raise ValueError(f"field of {size} bytes runs past the end of the record")
        return data


def _parse(opcode: int, body: bytes) -> Any:
    """The mcap record of `body`; fields that run past the body raise (trailing bytes are padding)."""
    stream = ReadDataStream(_Exact(body))
    if opcode == _MESSAGE:
        return Message.read(stream, len(body))
    kind = {_HEADER: Header, _SCHEMA: Schema, _CHANNEL: Channel, _CHUNK: Chunk, _DATA_END: DataEnd, _FOOTER: Footer}
    return kind[opcode].read(stream)


def _chunk_records(chunk: Chunk, offset: int, checked: bool) -> list[Any]:
    """The schemas, channels and messages of a chunk whose CRC matches (`checked`: the file has CRCs)."""
    if chunk.uncompressed_crc == 0 and checked:
        raise _Damage(offset, "chunk without CRC in a file whose chunks carry CRCs")
    try:
        stream, size = get_chunk_data_stream(chunk)
        data = stream.read(size) if size else b""
    except UnsupportedCompressionError as err:
        raise _Damage(offset, f"chunk compression {chunk.compression!r} is not supported here: {err}") from None
    except Exception as err:  # damaged compressed data
        raise _Damage(offset, f"chunk does not decompress ({chunk.compression!r}): {err}") from None
    if len(data) != chunk.uncompressed_size:
        raise _Damage(offset, f"chunk holds {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Damage(offset, f"chunk CRC mismatch (stored {chunk.uncompressed_crc:#010x}, "
                              f"computed {zlib.crc32(data):#010x})")
    records, at, end = [], 0, len(data)
    while at < end:
        if at + 9 > end:
            raise _Damage(offset, f"chunk ends inside a record at chunk byte {at}")
        opcode, length = _PREFIX.unpack_from(data, at)
        if at + 9 + length > end:
            raise _Damage(offset, f"record at chunk byte {at} runs past the end of the chunk")
        if opcode == _MESSAGE:  # the hot path: channel id, sequence, log time, publish time, data
            if length < 22:
                raise _Damage(offset, f"message record at chunk byte {at} of {length} bytes (at least 22)")
            channel_id, _, log_time, _ = _MESSAGE_FIELDS.unpack_from(data, at + 9)
            records.append((log_time, channel_id, data[at + 31:at + 9 + length]))
        elif opcode in (_SCHEMA, _CHANNEL):
            try:
                records.append(_parse(opcode, data[at + 9:at + 9 + length]))
            except Exception as err:
                raise _Damage(offset, f"record at chunk byte {at} does not parse: {err!r}") from None
        at += 9 + length
    return records


def _check_summary(handle: Any, size: int, summary_from: int) -> None:
    """Check the magic, footer and summary CRC after the data section (which ends at `summary_from`)."""
    footer_at = size - len(MCAP0_MAGIC) - 9 - 20
    handle.seek(summary_from)
    rest = handle.read()
    if footer_at < summary_from or rest[-len(MCAP0_MAGIC):] != MCAP0_MAGIC:
        raise _Damage(max(summary_from, size - len(MCAP0_MAGIC)), "no MCAP magic at the end of the file")
    prefix = rest[footer_at - summary_from:footer_at - summary_from + 9]
    if _PREFIX.unpack(prefix) != (_FOOTER, 20):
        raise _Damage(footer_at, "no MCAP footer before the closing magic")
    footer = _parse(_FOOTER, rest[footer_at - summary_from + 9:footer_at - summary_from + 29])
    start = footer.summary_start or footer_at
    if not summary_from <= start <= footer_at:
        raise _Damage(footer_at, f"footer's summary start {footer.summary_start} is outside the summary section")
    if footer.summary_crc:
        crc = zlib.crc32(rest[start - summary_from:footer_at - summary_from + 25])
        if crc != footer.summary_crc:
            raise _Damage(start, f"summary CRC mismatch (stored {footer.summary_crc:#010x}, computed {crc:#010x})")


def _scan_file(file: Path, scan: _Scan, summary: bool) -> None:
    """Add the records of one MCAP file to `scan`; raises _Damage at the first problem.

    Chunks are added only when their CRC matches (or the file carries no CRCs at all); records outside
    chunks only once the data-section CRC confirms them. `summary`: check the summary section too.
    """
    with file.open("rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        magic = handle.read(len(MCAP0_MAGIC))
        if magic != MCAP0_MAGIC:
            if MCAP0_MAGIC.startswith(magic):
                raise _Damage(len(magic), "file ends inside the MCAP magic", truncated=True)
            raise _Damage(0, "no MCAP magic at the start of the file")
        offset, crc = len(MCAP0_MAGIC), zlib.crc32(MCAP0_MAGIC)
        checked: bool | None = None  # whether the file's chunks carry CRCs (the first chunk decides)
        loose: list[Any] = []  # records outside chunks, held until the data-section CRC confirms them
        while True:
            prefix = handle.read(9)
            if len(prefix) < 9:
                raise _Damage(offset, "file ends before the MCAP data-end record", truncated=True)
            opcode, length = _PREFIX.unpack(prefix)
            if offset == len(MCAP0_MAGIC) and opcode != _HEADER:
                raise _Damage(offset, f"first record is opcode {opcode:#04x}, not the MCAP header")
            if length > size - offset - 9:
                raise _Damage(offset, f"record (opcode {opcode:#04x}) of {length} bytes runs past the end of the "
                                      f"file ({size} bytes)", truncated=offset + 9 + length > size)
            body = handle.read(length)
            if opcode == _DATA_END:
                if length < 4:
                    raise _Damage(offset, f"data-end record of {length} bytes (expected 4)")
                stored = _parse(_DATA_END, body).data_section_crc
                if stored and stored != crc:
                    raise _Damage(offset, f"data section CRC mismatch (stored {stored:#010x}, computed {crc:#010x})")
                if loose and checked and not stored:
                    raise _Damage(offset, "records outside chunks and no data-section CRC to check them, in a "
                                          "file whose chunks carry CRCs")
                scan.add(loose)  # checked by the data-section CRC, or a file without any CRC
                if summary:
                    _check_summary(handle, size, offset + 9 + length)
                return
            crc = zlib.crc32(body, zlib.crc32(prefix, crc))
            if opcode == _HEADER:
                try:
                    _parse(_HEADER, body)
                except Exception as err:
                    raise _Damage(offset, f"MCAP header record does not parse: {err!r}") from None
            elif opcode == _CHUNK:
                try:
                    chunk = _parse(_CHUNK, body)
                except Exception as err:
                    raise _Damage(offset, f"chunk record does not parse: {err!r}") from None
                if checked is None:
                    checked = chunk.uncompressed_crc != 0
                scan.add(_chunk_records(chunk, offset, checked))
            elif opcode in (_SCHEMA, _CHANNEL, _MESSAGE):
                try:
                    loose.append(_parse(opcode, body))
                except Exception as err:
                    raise _Damage(offset, f"record (opcode {opcode:#04x}) does not parse: {err!r}") from None
            offset += 9 + length


def _scan(files: list[Path], summary: bool) -> _Scan:
    """Every verified record of `files`, front to back; stops at the first damaged file."""
    scan = _Scan()
    for file in files:
        try:
            _scan_file(file, scan, summary)
        except _Damage as damage:
            scan.complete, scan.truncated = False, damage.truncated
            scan.problem = f"{file}: {damage.text} at byte offset {damage.offset}"
            return scan
        except OSError as err:
            scan.complete, scan.problem = False, f"{file}: cannot read: {err}"
            return scan
    return scan


# -- decoding --------------------------------------------------------------------------------------
def _decoder(scan: _Scan, channels: dict[str, Channel], where: str) -> Typestore:
    """A typestore built from the schemas embedded in the bag (the project's own when none are)."""
    schemas = [scan.schemas.get(c.schema_id) for c in channels.values()]
    if not schemas or any(s is None or s.encoding != "ros2msg" or not s.data for s in schemas):
        return m.typestore()
    store = get_typestore(Stores.EMPTY)
    try:
        for schema in schemas:
            assert schema is not None
            store.register(get_types_from_msg(schema.data.decode("utf-8"), schema.name))
    except Exception as err:
        raise BagReadError(f"{where}: cannot parse the embedded message schemas: {err}") from err
    return store


@dataclass
class _Pending:
    """An episode being assembled from its messages."""

    episode_id: int
    seed: int
    stamps: list[int] = field(default_factory=list)
    robot: list[list[float]] = field(default_factory=list)  # per state: px, py, vx, vy, theta
    humans: list[list[list[float]]] = field(default_factory=list)  # per state, per human: px, py, vx, vy
    first: Any = None  # the decoded step-0 CrowdState (radii, goals)
    twists: dict[int, list[float]] = field(default_factory=dict)
    labels: dict[int, list[float]] = field(default_factory=dict)


def _twist_row(msg: Any) -> list[float]:
    twist = getattr(msg, "twist", msg)  # TwistStamped or Twist
    return [twist.linear.x, twist.linear.y, twist.angular.z]


class _Assembler:
    def __init__(self, where: str, kinematics: Kinematics) -> None:
        self.where = where
        self.kinematics = kinematics
        self.status_type = m.typestore().types[m.EPISODE_STATUS]
        self.pending: _Pending | None = None
        self.episodes: list[EpisodeRecord] = []

    def fail(self, topic: str, text: str) -> BagReadError:
        return BagReadError(f"{self.where}: topic {topic}: {text}")

    def on_state(self, msg: Any) -> None:
        cur = self.pending
        if msg.step == 0:
            if cur is not None:
                self.episodes.append(self.finish(cur, None))
            cur = self.pending = _Pending(int(msg.episode_id), int(msg.seed), first=msg)
        elif cur is None:
            return  # recording began mid-episode: skip to the next reset
        elif msg.episode_id != cur.episode_id or msg.step != len(cur.stamps):
            raise self.fail(
                TOPIC_CROWD_STATE,
                f"episode {cur.episode_id} (seed {cur.seed}) expected step {len(cur.stamps)}, "
                f"got episode {msg.episode_id} step {msg.step}",
            )
        if len(msg.humans) != len(cur.first.humans):
            raise self.fail(TOPIC_CROWD_STATE, f"seed {cur.seed} step {msg.step}: field 'humans' changed length")
        stamp = msg.header.stamp
        cur.stamps.append(int(stamp.sec) * 10**9 + int(stamp.nanosec))
        r = msg.robot
        cur.robot.append([r.position.x, r.position.y, r.velocity.x, r.velocity.y, r.theta])
        cur.humans.append([[h.position.x, h.position.y, h.velocity.x, h.velocity.y] for h in msg.humans])

    def on_twist(self, topic: str, msg: Any) -> None:
        cur = self.pending
        if cur is None:
            return
        target = cur.twists if topic == TOPIC_CMD_VEL else cur.labels
        step = len(cur.stamps) - 1
        if step in target:
            raise self.fail(topic, f"seed {cur.seed}: two commands for step {step}")
        target[step] = _twist_row(msg)

    def on_status(self, msg: Any) -> None:
        try:
            outcome = outcome_from_status(msg.outcome, self.status_type)
        except ValueError as err:
            raise self.fail(TOPIC_EPISODE_STATUS, f"seed {msg.seed}: field 'outcome': {err}") from None
        if not outcome.final:
            return  # RUNNING: progress report, not an episode end
        cur = self.pending
        if cur is None or msg.episode_id != cur.episode_id or msg.seed != cur.seed:
            raise self.fail(TOPIC_EPISODE_STATUS, f"status of episode {msg.episode_id} (seed {msg.seed}) has no states")
        if msg.steps != len(cur.stamps) - 1:
            raise self.fail(
                TOPIC_EPISODE_STATUS,
                f"seed {cur.seed}: field 'steps' = {msg.steps} but {len(cur.stamps)} states were recorded",
            )
        self.episodes.append(self.finish(cur, msg))
        self.pending = None

    def finish(self, cur: _Pending, status: Any) -> EpisodeRecord:
        steps = len(cur.stamps) - 1
        missing = [t for t in range(steps) if t not in cur.twists]
        if missing:
            raise self.fail(TOPIC_CMD_VEL, f"seed {cur.seed}: no command for steps {missing[:5]}")
        dt_ns = (cur.stamps[-1] - cur.stamps[0]) / steps if steps else math.nan
        dt = dt_ns / 1e9
        twists = np.array([cur.twists[t] for t in range(steps)], dtype=np.float64).reshape(steps, 3)
        labels = None
        if cur.labels:
            absent = [t for t in range(steps) if t not in cur.labels]
            if absent:
                raise self.fail(TOPIC_EXPERT_CMD_VEL, f"seed {cur.seed}: no label for steps {absent[:5]}")
            rows = np.array([cur.labels[t] for t in range(steps)], dtype=np.float64).reshape(steps, 3)
            labels = twists_to_actions(rows, self.kinematics, dt)
        first = cur.first
        n = len(first.humans)
        robot = np.array(cur.robot, dtype=np.float64)
        humans = np.array(cur.humans, dtype=np.float64).reshape(steps + 1, n, 4)
        if status is None:
            outcome, phase, time, ret, min_sep = Outcome.RUNNING, "", steps * dt if steps else 0.0, math.nan, math.nan
        else:
            outcome, phase = outcome_from_status(status.outcome, self.status_type), str(status.phase)
            time, ret, min_sep = float(status.time), float(status.discounted_return), float(status.min_separation)
        return EpisodeRecord(
            seed=cur.seed,
            outcome=outcome,
            time=time,
            ret=ret,
            robot_path=robot[:, 0:2].copy(),
            human_paths=humans[..., 0:2].copy(),
            human_goals=np.array([[h.goal.x, h.goal.y] for h in first.humans], dtype=np.float64).reshape(n, 2),
            robot_goal=np.array([first.robot.goal.x, first.robot.goal.y]),
            robot_radius=float(first.robot.radius),
            human_radius=np.array([h.radius for h in first.humans], dtype=np.float64),
            dt=dt,
            v_pref=float(first.robot.v_pref),
            robot_vel=robot[:, 2:4].copy(),
            robot_theta=robot[:, 4].copy(),
            human_vel=humans[..., 2:4].copy(),
            actions=twists_to_actions(twists, self.kinematics, dt),
            labels=labels,
            phase=phase,
            min_separation=min_sep,
            episode_id=cur.episode_id,
            start_time_ns=cur.stamps[0],
            extra={"human_v_pref": np.array([h.v_pref for h in first.humans], dtype=np.float64)},
        )


def read_bag(path: Path | str, allow_partial: bool = False) -> list[EpisodeRecord]:
    """Episodes of a crowd bag (directory or .mcap file), in recording order, as EpisodeRecords.

    A bag holds no per-step rewards or distances: ``rewards`` and ``d_min`` are None, ``ret`` and
    ``min_separation`` are the values the episode's status reported.

    A bag cut short (crash, copy in progress) or damaged raises BagReadError naming the file and the byte
    offset, unless `allow_partial`, which returns the episodes that ended in the readable part. Every CRC
    the MCAP file carries is checked (chunks, data section, summary; 0 means "not computed"), so damaged
    bytes are an error, never different values. A finished bag whose last episode has no final status
    returns it with outcome RUNNING (return and minimum separation NaN). Bags without a /crowd/state topic raise BagReadError.
    """
    path = Path(path)
    files, info = _bag_files(path)
    if info is not None:
        listed = [t["topic_metadata"]["name"] for t in info.get("topics_with_message_count", [])]
        if TOPIC_CROWD_STATE not in listed:
            raise BagReadError(f"{path}: not a snce_nav crowd bag: no {TOPIC_CROWD_STATE} topic (topics: {listed})")
    scan = _scan(files, summary=not allow_partial)
    if not scan.complete and not allow_partial:
        state = "truncated or damaged" if scan.truncated else "damaged"
        raise BagReadError(f"{path}: bag is {state} ({scan.problem}); allow_partial=True reads the rest")
    undeclared = sorted({cid for _, _, cid, _ in scan.messages} - set(scan.channels))
    if undeclared:
        raise BagReadError(f"{path}: messages on channel ids {undeclared[:5]} that no MCAP channel record declares")

    by_topic: dict[str, Channel] = {}
    for channel in scan.channels.values():
        if channel.topic not in _TOPIC_TYPES:
            continue
        schema = scan.schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else ""
        if msgtype not in _TOPIC_TYPES[channel.topic]:
            raise BagReadError(f"{path}: topic {channel.topic}: type {msgtype!r} is not one of {_TOPIC_TYPES[channel.topic]}")
        if channel.message_encoding != "cdr":
            raise BagReadError(f"{path}: topic {channel.topic}: encoding {channel.message_encoding!r} is not cdr")
        by_topic[channel.topic] = channel
    if TOPIC_CROWD_STATE not in by_topic:
        if not scan.complete:
            return []
        found = sorted({c.topic for c in scan.channels.values()})
        raise BagReadError(f"{path}: not a snce_nav crowd bag: no {TOPIC_CROWD_STATE} topic (topics: {found})")

    if info is not None and scan.complete:
        counted: dict[int, int] = {}
        for _, _, cid, _ in scan.messages:
            counted[cid] = counted.get(cid, 0) + 1
        for entry in info.get("topics_with_message_count", []):
            topic = entry["topic_metadata"]["name"]
            have = sum(n for cid, n in counted.items() if scan.channels[cid].topic == topic)
            if have != entry["message_count"]:
                raise BagReadError(
                    f"{path}: topic {topic}: metadata.yaml lists {entry['message_count']} messages, "
                    f"the storage holds {have}"
                )

    kinematics = Kinematics(read_metadata(path).get("bag", {}).get("kinematics", Kinematics.HOLONOMIC))
    store = _decoder(scan, by_topic, str(path))
    channel_topics = {c.id: (c.topic, scan.schemas[c.schema_id].name) for c in by_topic.values()}
    assembler = _Assembler(str(path), kinematics)
    for log_time, seq, cid, data in sorted(scan.messages, key=lambda x: (x[0], x[1])):
        if cid not in channel_topics:
            continue
        topic, msgtype = channel_topics[cid]
        try:
            msg = store.deserialize_cdr(data, msgtype)
        except Exception as err:
            raise BagReadError(f"{path}: topic {topic}: message at {log_time} ns does not decode: {err}") from err
        try:
            if topic == TOPIC_CROWD_STATE:
                assembler.on_state(msg)
            elif topic == TOPIC_EPISODE_STATUS:
                assembler.on_status(msg)
            else:
                assembler.on_twist(topic, msg)
        except AttributeError as err:
            raise BagReadError(f"{path}: topic {topic}: {msgtype} in this bag has no field {err.name!r}") from err
    if assembler.pending is not None and scan.complete:
        assembler.episodes.append(assembler.finish(assembler.pending, None))
    return assembler.episodes
