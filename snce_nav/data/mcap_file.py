"""The MCAP file of a bag, written and read with every CRC the format has; no message types here.

Writing: `McapStorage` is rosbags' storage interface for one MCAP file (one chunk per `seal()`, so a
writer killed mid-run leaves every finished chunk readable). Reading: `scan_files` walks the records front
to back (no index needed, not mcap's StreamReader) so that every CRC the file carries (chunks, data
section, summary) is verified before anything is decoded, and any damage is reported with the file and the
byte offset of the damaged record; a scan stopped by damage keeps only the verified chunks.
"""
from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from importlib.metadata import version
from io import BytesIO
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import MCAP0_MAGIC

from snce_nav.data.distro import set_ros_distro


# -- writing ---------------------------------------------------------------------------------------
_MESSAGE_PREFIX = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_MESSAGE_OPCODE = int(Opcode.MESSAGE)


def _records(*records: Any) -> bytes:
    """The bytes of mcap records (serialized by the mcap package's record classes)."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


class McapStorage:
    """rosbags' storage interface for one MCAP file, with every CRC the format has.

    rosbags' own MCAP storage leaves the CRC fields 0 ("not computed"). This one writes the same records
    a rosbag2 MCAP file holds (profile "ros2", one schema per message type, one channel per topic with
    its `offered_qos_profiles`, the "rosbag2" metadata record with metadata.yaml's text, message indexes,
    chunk indexes, statistics, summary offsets) and fills in the CRC of each chunk's records, of the data
    section and of the summary. Message records, the hot path, are packed here; every other record is
    serialized by the `mcap` package. One chunk per `seal()`, uncompressed.
    """

    def __init__(self, path: Path, compression: object) -> None:
        _ = compression  # the bag is written uncompressed
        self.path = path / f"{path.name}.mcap"
        self._file = self.path.open("xb")
        self._offset = 0  # bytes written so far
        self._data_crc = 0  # CRC of the data section so far
        self._schemas: list[Schema] = []
        self._schema_ids: dict[str, int] = {}
        self._channels: list[Channel] = []
        self._counts: dict[int, int] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._start, self._end = 2**64 - 1, 0
        self._new_chunk()
        self._put(MCAP0_MAGIC + _records(Header(profile="ros2", library=f"snce_nav (mcap {version('mcap')})")))

    def _new_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_start, self._chunk_end = 2**64 - 1, 0

    def _put(self, data: bytes, data_section: bool = True) -> None:
        self._file.write(data)
        self._offset += len(data)
        if data_section:
            self._data_crc = zlib.crc32(data, self._data_crc)

    def add_msgtype(self, connection: Any) -> None:
        encoding = "ros2idl" if connection.msgdef.format.name == "IDL" else "ros2msg"
        schema = Schema(id=len(self._schemas) + 1, name=connection.msgtype, encoding=encoding,
                        data=connection.msgdef.data.encode())
        self._schemas.append(schema)
        self._schema_ids[connection.msgtype] = schema.id
        self._chunk += _records(schema)

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        channel = Channel(id=connection.id, schema_id=self._schema_ids[connection.msgtype], topic=connection.topic,
                          message_encoding=connection.ext.serialization_format,
                          metadata={"offered_qos_profiles": offered_qos_profiles})
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._chunk += _records(channel)

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        cid = connection.id
        self._chunk_index.setdefault(cid, []).append((timestamp, len(self._chunk)))
        self._chunk += _MESSAGE_PREFIX.pack(_MESSAGE_OPCODE, 22 + len(data), cid, 0, timestamp, timestamp)
        self._chunk += data
        self._counts[cid] += 1
        self._chunk_start, self._chunk_end = min(self._chunk_start, timestamp), max(self._chunk_end, timestamp)

    def write_message(self, cid: int, log_time: int, publish_time: int, sequence: int, data: bytes) -> None:
        """One message record with all its fields (a rewrite keeps a message's publish time and sequence)."""
        self._chunk_index.setdefault(cid, []).append((log_time, len(self._chunk)))
        self._chunk += _MESSAGE_PREFIX.pack(_MESSAGE_OPCODE, 22 + len(data), cid, sequence, log_time, publish_time)
        self._chunk += data
        self._counts[cid] += 1
        self._chunk_start, self._chunk_end = min(self._chunk_start, log_time), max(self._chunk_end, log_time)

    @property
    def pending_bytes(self) -> int:
        """Bytes in the chunk not yet sealed."""
        return len(self._chunk)

    def seal(self) -> None:
        """Write the pending chunk (with its CRC) and its message indexes, and flush the file."""
        if self._chunk:  # messages, or the first schemas and channels of a bag without messages
            records = bytes(self._chunk)
            start, end = (self._chunk_start, self._chunk_end) if self._chunk_index else (0, 0)
            chunk = Chunk(compression="", data=records, message_start_time=start,
                          message_end_time=end, uncompressed_crc=zlib.crc32(records),
                          uncompressed_size=len(records))
            chunk_bytes = _records(chunk)
            chunk_offset = self._offset
            self._put(chunk_bytes)
            index_offsets, indexes = {}, bytearray()
            for cid, entries in self._chunk_index.items():
                index_offsets[cid] = self._offset + len(indexes)
                indexes += _records(MessageIndex(channel_id=cid, records=entries))
            self._put(bytes(indexes))
            self._chunk_indexes.append(ChunkIndex(
                message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                chunk_start_offset=chunk_offset, chunk_length=len(chunk_bytes), message_index_offsets=index_offsets,
                message_index_length=len(indexes), compression="", compressed_size=len(records),
                uncompressed_size=len(records)))
            if self._chunk_index:
                self._start, self._end = min(self._start, start), max(self._end, end)
            self._new_chunk()
        self._file.flush()

    def close(self, version: int, metadata: str) -> None:
        _ = version
        self.seal()
        meta = _records(Metadata(name="rosbag2", metadata={"serialized_metadata": set_ros_distro(metadata)}))
        self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(meta), name="rosbag2"))
        self._put(meta)
        self._put(_records(DataEnd(data_section_crc=self._data_crc)), data_section=False)

        summary_start = self._offset
        groups: list[tuple[int, bytes]] = [
            (Opcode.SCHEMA, _records(*self._schemas)),
            (Opcode.CHANNEL, _records(*self._channels)),
            (Opcode.STATISTICS, _records(Statistics(
                message_count=sum(self._counts.values()), schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=0, metadata_count=len(self._metadata_indexes),
                chunk_count=len(self._chunk_indexes),
                message_start_time=self._start if self._start < 2**64 - 1 else 0,
                message_end_time=self._end, channel_message_counts=dict(self._counts)))),
            (Opcode.CHUNK_INDEX, _records(*self._chunk_indexes)),
            (Opcode.METADATA_INDEX, _records(*self._metadata_indexes)),
        ]
        summary, offsets = bytearray(), []
        for opcode, group in groups:
            if group:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                             group_length=len(group)))
                summary += group
        summary_offset_start = summary_start + len(summary)
        summary += _records(*offsets)
        footer = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(footer, zlib.crc32(summary))
        self._put(bytes(summary) + footer + struct.pack("<I", summary_crc) + MCAP0_MAGIC, data_section=False)
        self._file.close()

    def abort(self) -> None:
        self._file.close()



# -- reading ---------------------------------------------------------------------------------------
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


class _Foreign(Exception):
    """A file that is no MCAP file at all but another format (the text says which, and what to do)."""


# the first bytes of formats a bag file is mistaken for -> what it is and what to do about it
FOREIGN_MAGIC = {
    b"#ROSBAG V2.0": "a ROS 1 bag (rosbag v2.0), not a rosbag2 MCAP file; convert it first: rosbags-convert "
                     "--src {file} --dst <new bag directory> --dst-storage mcap",
    b"SQLite format 3\x00": "a rosbag2 SQLite3 storage file, not MCAP; convert it first: rosbags-convert --src "
                            "<its bag directory> --dst <new bag directory> --dst-storage mcap",
}


def foreign_format(file: Path) -> str | None:
    """What `file` is when it starts like another known format (ROS 1 bag, SQLite3); None otherwise."""
    try:
        with file.open("rb") as handle:
            head = handle.read(32)
    except OSError:
        return None
    for magic, text in FOREIGN_MAGIC.items():
        if head.startswith(magic):
            return text.format(file=file)
    return None


@dataclass
class Scan:
    """The verified records of a bag's files; `complete` False (with `problem`) when damage stopped it."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[tuple[int, int, int, bytes]] = field(default_factory=list)  # (log_time, seq, channel, data)
    stamps: list[tuple[int, int]] = field(default_factory=list)  # each message's (sequence field, publish time)
    complete: bool = True
    problem: str = ""
    truncated: bool = False
    foreign: str = ""  # set when a file is another format altogether (then nothing was read from it)

    def add(self, records: list[Any]) -> None:
        for record in records:
            if isinstance(record, tuple):  # (log_time, channel_id, data, sequence, publish_time) of a message
                self.messages.append((record[0], len(self.messages), record[1], record[2]))
                self.stamps.append((record[3], record[4]))
            elif isinstance(record, Message):
                self.messages.append((record.log_time, len(self.messages), record.channel_id, record.data))
                self.stamps.append((record.sequence, record.publish_time))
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
            channel_id, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(data, at + 9)
            records.append((log_time, channel_id, data[at + 31:at + 9 + length], sequence, publish_time))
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


def _scan_file(file: Path, scan: Scan, summary: bool) -> None:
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
            foreign = foreign_format(file)
            if foreign:
                raise _Foreign(foreign)
            raise _Damage(0, "no MCAP magic at the start of the file (damaged, or not an MCAP file)")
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


def scan_files(files: list[Path], summary: bool) -> Scan:
    """Every verified record of `files`, front to back; stops at the first damaged file."""
    scan = Scan()
    for file in files:
        try:
            _scan_file(file, scan, summary)
        except _Foreign as foreign:
            scan.complete, scan.foreign = False, f"{file}: {foreign}"
            scan.problem = scan.foreign
            return scan
        except _Damage as damage:
            scan.complete, scan.truncated = False, damage.truncated
            scan.problem = f"{file}: {damage.text} at byte offset {damage.offset}"
            return scan
        except OSError as err:
            scan.complete, scan.problem = False, f"{file}: cannot read: {err}"
            return scan
    return scan

