"""Make a crashed bag whole again: ``reindex_bag`` (``snce-nav bag reindex``), as ``ros2 bag reindex`` does.

A recording killed with SIGKILL (or a disk that filled up) leaves an MCAP file without its summary and footer
and no metadata.yaml: our reader reads it with ``allow_partial``, but rosbags' AnyReader refuses it and
mcap's reader stops at the cut-off record. ``reindex_bag`` rewrites the bag from every record whose CRCs
verify (schemas, channels, and each message with its log time, publish time and sequence, in file order)
into one new MCAP file with chunk indexes, summary and footer, plus a rosbag2 metadata.yaml (v9: topics,
counts, offered QoS, ``ros_distro``, and snce_nav's custom data from the old metadata.yaml or the sidecar,
its episode count and seeds brought up to date), so that every reader opens it.

Nothing is lost: the new files are written and verified in ``<bag>/.reindex`` first; only then is each
original file renamed to ``<name>.orig`` (metadata.yaml too, when there was one) and the new ones moved in.
A bag reindexed once keeps its ``.orig`` files, and is refused a second time until they are moved away. What
could not be read (the damaged or cut-off end) is reported, never silently dropped.
"""
from __future__ import annotations

import json
import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

from snce_nav.data import messages as m
from snce_nav.data.conventions import CUSTOM_DATA_KEY, SIDECAR_NAME
from snce_nav.data.errors import BagPartialWarning, BagReadError, BagWriteError
from snce_nav.data.mcap_file import Scan, scan_files
from snce_nav.data.reader import read_bag
from snce_nav.data.writer import ROSBAG2_VERSION, RosbagWriter

WORK_DIR = ".reindex"
BACKUP_SUFFIX = ".orig"
CHUNK_BYTES = 4 << 20  # a new chunk every 4 MiB of records


@dataclass
class ReindexResult:
    """What ``reindex_bag`` did: ``done`` False when the bag was whole already (nothing written)."""

    bag: Path
    done: bool
    messages: dict[str, int] = field(default_factory=dict)  # per topic, in the new file
    episodes: int | None = None  # crowd episodes in the new bag (None: not a crowd bag)
    left_out: str = ""  # what could not be read (empty: the whole file was readable)
    originals: list[Path] = field(default_factory=list)  # where the original files are now

    def summary(self) -> str:
        if not self.done:
            return f"{self.bag}: whole already (summary, footer and metadata.yaml agree); nothing rewritten"
        total = sum(self.messages.values())
        episodes = "" if self.episodes is None else f", {self.episodes} episode(s)"
        kept = ", ".join(p.name for p in self.originals)
        text = f"{self.bag}: rewritten with summary and metadata.yaml: {total} message(s){episodes}; originals kept " \
               f"as {kept}"
        return text + (f"; unreadable, left out: {self.left_out}" if self.left_out else "; every record was readable")


def _bag_files(bag: Path) -> list[Path]:
    if not bag.is_dir():
        raise BagReadError(f"{bag}: not a bag directory" if bag.exists() else f"{bag}: no such bag")
    files = sorted(bag.glob("*.mcap"))
    meta = bag / "metadata.yaml"
    if meta.exists():
        try:
            info = YAML(typ="safe").load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            listed = [bag / Path(name).name for name in info.get("relative_file_paths", [])]
        except Exception:  # an unreadable metadata.yaml is rewritten like a missing one
            listed = []
        if listed and all(f.exists() for f in listed):
            files = listed
    if not files:
        raise BagReadError(f"{bag}: no .mcap file to reindex")
    return files


def _custom_data(bag: Path) -> str | None:
    """snce_nav's JSON metadata: the old metadata.yaml's custom_data, else the sidecar; None if neither."""
    try:
        info = YAML(typ="safe").load((bag / "metadata.yaml").read_text(encoding="utf-8"))
        text = (info["rosbag2_bagfile_information"].get("custom_data") or {}).get(CUSTOM_DATA_KEY)
        if text:
            return str(text)
    except Exception:
        pass
    sidecar = bag / SIDECAR_NAME
    return sidecar.read_text(encoding="utf-8") if sidecar.exists() else None


def _rihs01(schema: Any) -> str:
    """The type hash of a schema's message type, computed from the definition the bag embeds."""
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(get_types_from_msg(schema.data.decode("utf-8"), schema.name))
        return store.hash_rihs01(schema.name)
    except Exception:  # a definition rosbags cannot parse: the project's own or ROS's definition of the name
        try:
            return m.typestore().hash_rihs01(schema.name)
        except Exception as err:
            raise BagReadError(f"schema {schema.name!r}: cannot compute its type hash: {err}") from None


def _metadata_agrees(bag: Path, scan: Scan) -> bool:
    """Whether metadata.yaml lists exactly the topics and message counts the (whole) storage holds."""
    try:
        info = YAML(typ="safe").load((bag / "metadata.yaml").read_text(encoding="utf-8"))
        listed = {t["topic_metadata"]["name"]: int(t["message_count"])
                  for t in info["rosbag2_bagfile_information"]["topics_with_message_count"]}
    except Exception:
        return False
    held = {c.topic: 0 for c in scan.channels.values()}
    for _, _, cid, _ in scan.messages:
        held[scan.channels[cid].topic] += 1
    return listed == held


def _episode_facts(bag: Path, custom: str | None) -> tuple[str | None, int | None]:
    """The custom data with the episode count and seeds of the bag's readable part; that count (None: not a
    crowd bag, its custom data kept as it was)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagPartialWarning)  # the caller reports what is left out
            episodes = read_bag(bag, allow_partial=True)
    except BagReadError:
        return custom, None
    if custom is None:
        return None, len(episodes)
    try:
        data = json.loads(custom)
    except ValueError:
        return custom, len(episodes)
    facts = dict(data.get("bag", {}))
    facts.update(episodes=len(episodes), episode_seeds=[int(e.seed) for e in episodes])
    data["bag"] = facts
    return json.dumps(data, sort_keys=True), len(episodes)


def _write(scan: Scan, dest: Path, custom: str | None) -> dict[str, int]:
    writer = RosbagWriter(dest, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connections, counts = {}, {}
    for cid in sorted(scan.channels):
        channel = scan.channels[cid]
        schema = scan.schemas.get(channel.schema_id)
        if schema is None:
            raise BagReadError(f"channel {channel.topic}: its schema (id {channel.schema_id}) is not in the bag")
        connections[cid] = writer.add_connection(
            channel.topic, schema.name, msgdef=schema.data.decode("utf-8"), rihs01=_rihs01(schema),
            serialization_format=channel.message_encoding,
            offered_qos_profiles=parse_qos(channel.metadata.get("offered_qos_profiles", "")))
        counts[channel.topic] = 0
    storage = writer.storage
    for (log_time, _, cid, data), (sequence, publish_time) in zip(scan.messages, scan.stamps):
        writer.write_message(connections[cid], log_time, publish_time, sequence, data)
        counts[scan.channels[cid].topic] += 1
        if storage.pending_bytes >= CHUNK_BYTES:
            storage.seal()
    if custom is not None:
        writer.set_custom_data(CUSTOM_DATA_KEY, custom)
    writer.close()
    return counts


def reindex_bag(path: Path | str) -> ReindexResult:
    """Rewrite the bag directory `path` whole from its readable records (module docstring); see ReindexResult."""
    bag = Path(path)
    files = _bag_files(bag)
    whole = scan_files(files, summary=True)
    if whole.foreign:
        raise BagReadError(whole.foreign)
    if whole.complete and _metadata_agrees(bag, whole):
        return ReindexResult(bag, done=False)
    scan = scan_files(files, summary=False)  # every verified record, up to the first damage
    undeclared = sorted({cid for _, _, cid, _ in scan.messages} - set(scan.channels))
    if undeclared:
        raise BagReadError(f"{bag}: messages on channel ids {undeclared[:5]} that no MCAP channel record declares")
    if not scan.channels:
        raise BagReadError(f"{bag}: nothing is readable ({scan.problem or 'no channel record'}); nothing rewritten")
    backups = [f.with_name(f.name + BACKUP_SUFFIX) for f in files]
    if (bag / "metadata.yaml").exists():
        backups.append(bag / ("metadata.yaml" + BACKUP_SUFFIX))
    taken = [str(b) for b in backups if b.exists()]
    if taken:
        raise BagWriteError(f"{taken[0]} exists (this bag was reindexed before); move the .orig files away first")
    work = bag / WORK_DIR
    if work.exists():
        shutil.rmtree(work)  # what an interrupted reindex left; the originals were not touched then
    work.mkdir()
    new_dir = work / bag.name
    custom, episodes = _episode_facts(bag, _custom_data(bag))
    counts = _write(scan, new_dir, custom)
    new_file, new_meta = new_dir / f"{bag.name}.mcap", new_dir / "metadata.yaml"
    check = scan_files([new_file], summary=True)
    if not check.complete or len(check.messages) != len(scan.messages):
        raise BagWriteError(f"{new_file}: the rewritten file does not verify ({check.problem}); originals untouched")
    for handle_path in (new_file, new_meta):
        with handle_path.open("rb") as handle:
            os.fsync(handle.fileno())
    originals = list(files) + ([bag / "metadata.yaml"] if (bag / "metadata.yaml").exists() else [])
    for original, backup in zip(originals, backups):
        os.replace(original, backup)
    os.replace(new_file, bag / new_file.name)
    os.replace(new_meta, bag / "metadata.yaml")
    shutil.rmtree(work)
    left_out = "" if scan.complete else scan.problem
    return ReindexResult(bag, done=True, messages=counts, episodes=episodes, left_out=left_out, originals=backups)
