"""Read crowd bags back into per-episode arrays.

The MCAP files are read front to back (no index needed), so the same code reads a finished bag, a bag
directory without metadata.yaml, and, with `allow_partial=True`, a file cut short by a crash. Nothing is
decoded before its CRCs are checked (``mcap_file.scan_files``); messages are then decoded with the schemas
embedded in the bag and assembled into episodes in recording order (``episodes.BagAssembler``).
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path, PurePath
from typing import Any

from mcap.records import Channel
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
)
from snce_nav.data.episodes import BagAssembler
from snce_nav.data.errors import BagPartialWarning, BagReadError
from snce_nav.data.labels import apply_labels
from snce_nav.data.mcap_file import Scan, scan_files
from snce_nav.sim.episode import EpisodeRecord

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


def bag_files(path: Path) -> tuple[list[Path], dict[str, Any] | None]:
    """The bag's MCAP files in order and its metadata.yaml content (None when there is none)."""
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise BagReadError(f"{path}: no such bag")
    meta_path = path / "metadata.yaml"
    if not meta_path.exists():
        files = sorted(path.glob("*.mcap"))
        if not files:
            ros1 = sorted(path.glob("*.bag"))
            if ros1:
                raise BagReadError(f"{path}: holds ROS 1 bags ({ros1[0].name}), not a rosbag2 MCAP bag; convert "
                                   f"first: rosbags-convert --src {ros1[0]} --dst <new bag directory> --dst-storage mcap")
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


def bag_topics(path: Path | str) -> dict[str, int]:
    """Topic -> message count of a bag: metadata.yaml's, else counted from the storage's readable part."""
    path = Path(path)
    files, info = bag_files(path)
    if info is not None:
        return {t["topic_metadata"]["name"]: int(t["message_count"]) for t in info.get("topics_with_message_count", [])}
    scan = scan_files(files, summary=False)
    counts = {c.topic: 0 for c in scan.channels.values()}
    for _, _, cid, _ in scan.messages:
        if cid in scan.channels:
            counts[scan.channels[cid].topic] += 1
    return counts


def bag_has_topic(path: Path | str, topic: str) -> bool:
    """Whether the bag holds at least one message on ``topic``."""
    return bag_topics(path).get(topic, 0) > 0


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


# -- decoding --------------------------------------------------------------------------------------
def _decoder(scan: Scan, channels: dict[str, Channel], where: str) -> Typestore:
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


def read_bag(path: Path | str, allow_partial: bool = False) -> list[EpisodeRecord]:
    """Episodes of a crowd bag (directory or .mcap file), in recording order, as EpisodeRecords.

    A bag holds no per-step rewards or distances: ``rewards`` and ``d_min`` are None, ``ret`` and
    ``min_separation`` are the values the episode's status reported.

    A bag cut short (crash, copy in progress) or damaged raises BagReadError naming the file and the byte
    offset, unless `allow_partial`, which returns the episodes that ended in the readable part and warns
    (`BagPartialWarning`) what it left out; it never returns an empty list silently: when nothing before the
    damage is readable it raises too. A file of another format (a ROS 1 bag, rosbag2's SQLite3) raises,
    saying so, whatever `allow_partial`. ``snce-nav bag reindex`` rewrites a crashed bag whole. Every CRC
    the MCAP file carries is checked (chunks, data section, summary; 0 means "not computed"), so damaged
    bytes are an error, never different values. A finished bag whose last episode has no final status
    returns it with outcome RUNNING (return and minimum separation NaN). Bags without a /crowd/state topic raise BagReadError.

    ``labels``: the /expert/cmd_vel commands where the bag has them, else the executed /cmd_vel unless the
    bag's metadata says noise was injected (``snce_nav.data.labels``).
    """
    path = Path(path)
    files, info = bag_files(path)
    if info is not None:
        listed = [t["topic_metadata"]["name"] for t in info.get("topics_with_message_count", [])]
        if TOPIC_CROWD_STATE not in listed:
            raise BagReadError(f"{path}: not a snce_nav crowd bag: no {TOPIC_CROWD_STATE} topic (topics: {listed})")
    scan = scan_files(files, summary=not allow_partial)
    if scan.foreign:
        raise BagReadError(scan.foreign)
    state = "truncated or damaged" if scan.truncated else "damaged"
    readable = any(c.topic == TOPIC_CROWD_STATE for c in scan.channels.values())
    if not scan.complete and not readable:
        raise BagReadError(f"{path}: bag is {state} and nothing before the damage is readable ({scan.problem})")
    if not scan.complete and not allow_partial:
        raise BagReadError(f"{path}: bag is {state} ({scan.problem}); allow_partial=True reads what comes before "
                           "the damage, `snce-nav bag reindex` rewrites the bag from it")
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

    meta = read_metadata(path)
    kinematics = Kinematics(meta.get("bag", {}).get("kinematics", Kinematics.HOLONOMIC))
    store = _decoder(scan, by_topic, str(path))
    channel_topics = {c.id: (c.topic, scan.schemas[c.schema_id].name) for c in by_topic.values()}
    assembler = BagAssembler(str(path), kinematics)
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
        assembler.episodes.append(assembler.finish(assembler.pending))
    if not scan.complete:
        unfinished = " and one unfinished episode" if assembler.pending is not None else ""
        warnings.warn(f"{path}: read {len(assembler.episodes)} episode(s) before the damage; the rest{unfinished} "
                      f"is left out ({scan.problem})", BagPartialWarning, stacklevel=2)
    return apply_labels(assembler.episodes, meta)
