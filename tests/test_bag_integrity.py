"""Bag integrity: MCAP CRCs written and checked, damage reported with file and offset, QoS in metadata.yaml.

A damaged bag must never read back as different numbers: every read returns exactly the episodes that were
written, or raises BagReadError naming the file and the byte offset of the damage.
"""
from __future__ import annotations

import re
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Footer
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from ruamel.yaml import YAML

from snce_nav.data import BagReadError, BagWriter, read_bag, write_episodes
from snce_nav.sim.episode import EpisodeRecord, Outcome
from test_bags import META, make_record

MAGIC = b"\x89MCAP0\r\n"
FIELDS = ("seed", "outcome", "time", "ret", "robot_path", "human_paths", "human_goals", "robot_goal", "robot_radius",
          "human_radius", "dt", "v_pref", "rewards", "d_min", "robot_vel", "robot_theta", "human_vel", "actions",
          "labels", "phase", "min_separation", "episode_id", "start_time_ns")


def identical(a: EpisodeRecord, b: EpisodeRecord) -> bool:
    """Every field bit for bit (NaN equals NaN), extras included."""
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            if not (x is None and y is None):
                return False
        elif not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=np.asarray(x).dtype.kind == "f"):
            return False
    return a.extra.keys() == b.extra.keys() and all(
        np.array_equal(a.extra[k], b.extra[k], equal_nan=True) for k in a.extra)


@pytest.fixture()
def bag(tmp_path: Path) -> Path:
    records = [make_record(11, 12, 5), make_record(12, 7, 3, labels=False, outcome=Outcome.COLLISION),
               make_record(13, 20, 2, outcome=Outcome.TIMEOUT), make_record(14, 9, 4)]
    return write_episodes(tmp_path / "orig", records, META)


def chunks(mcap_file: Path) -> list[tuple[int, Chunk]]:
    """(byte offset of the record, chunk) for every chunk, found by walking the top-level records."""
    data = mcap_file.read_bytes()
    found, offset = [], len(MAGIC)
    records = StreamReader(str(mcap_file), emit_chunks=True).records
    for record in records:
        opcode, length = struct.unpack_from("<BQ", data, offset)
        if isinstance(record, Chunk):
            assert opcode == 0x06
            found.append((offset, record))
        offset += 9 + length
        if isinstance(record, DataEnd):
            break
    return found


def damaged_copy(bag: Path, name: str, offset: int, patch: bytes | None = None, bit: int | None = None) -> Path:
    copy = bag.parent / name
    shutil.copytree(bag, copy)
    mcap_file = copy / "orig.mcap"
    data = bytearray((bag / "orig.mcap").read_bytes())
    if patch is not None:
        data[offset:offset + len(patch)] = patch
    else:
        assert bit is not None
        data[offset] ^= 1 << bit
    mcap_file.write_bytes(bytes(data))
    return copy


def test_every_chunk_carries_the_crc_of_its_records(bag: Path) -> None:
    found = chunks(bag / "orig.mcap")
    assert len(found) == 4  # one chunk per episode
    for _, chunk in found:
        assert chunk.compression == ""
        assert chunk.uncompressed_crc != 0
        assert chunk.uncompressed_crc == zlib.crc32(chunk.data)


def test_data_end_and_summary_crcs_are_written(bag: Path) -> None:
    data = (bag / "orig.mcap").read_bytes()
    records = list(StreamReader(str(bag / "orig.mcap"), emit_chunks=True, validate_crcs=True).records)
    (data_end,) = [r for r in records if isinstance(r, DataEnd)]
    (footer,) = [r for r in records if isinstance(r, Footer)]
    assert data_end.data_section_crc != 0  # StreamReader(validate_crcs=True) checked it against the bytes
    assert footer.summary_crc != 0 and footer.summary_start > 0
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start:len(data) - len(MAGIC) - 4])


def test_a_crc_checking_reader_accepts_the_bag(bag: Path) -> None:
    with (bag / "orig.mcap").open("rb") as handle:
        reader = make_reader(handle, validate_crcs=True, decoder_factories=[DecoderFactory()])
        topics = [channel.topic for _, channel, _, _ in reader.iter_decoded_messages()]
    assert topics.count("/episode/status") == 4
    assert topics.count("/crowd/state") == 13 + 8 + 21 + 10


def test_ff_bytes_inside_a_chunk_raise_naming_file_and_chunk_offset(bag: Path) -> None:
    offset, chunk = chunks(bag / "orig.mcap")[1]
    clean = read_bag(bag)
    # 16 bytes of 0xFF in the middle of episode 1's records (before the fix: a silent NaN in human_vel)
    middle = offset + 9 + 8 + 8 + 8 + 4 + 4 + 8 + len(chunk.data) // 2
    copy = damaged_copy(bag, "ff", middle, patch=b"\xff" * 16)
    with pytest.raises(BagReadError, match=rf"orig\.mcap.*CRC.*byte offset {offset}\b") as err:
        read_bag(copy)
    assert str(copy) in str(err.value)
    assert "\n" not in str(err.value)
    partial = read_bag(copy, allow_partial=True)
    assert len(partial) == 1 and identical(partial[0], clean[0])


@pytest.mark.parametrize("offset", [0, 3, 8, 9, 17, 20])
def test_damaged_magic_or_header_says_the_file_is_damaged(bag: Path, offset: int) -> None:
    copy = damaged_copy(bag, f"head{offset}", offset, patch=b"\xff" * 16)
    with pytest.raises(BagReadError, match=r"damaged.*orig\.mcap.*byte offset \d+") as err:
        read_bag(copy)
    assert "no /crowd/state topic" not in str(err.value)
    assert str(copy) in str(err.value)
    with pytest.raises(BagReadError, match="nothing before the damage is readable"):  # never an empty list
        read_bag(copy, allow_partial=True)


def test_damage_at_random_offsets_never_reads_as_different_values(bag: Path) -> None:
    clean = read_bag(bag)
    size = (bag / "orig.mcap").stat().st_size
    rng = np.random.default_rng(20261216)
    raised = 0
    for k in range(50):
        offset = int(rng.integers(0, size - 16))
        if k % 2:
            copy = damaged_copy(bag, f"c{k}", offset, patch=b"\xff" * 16)
        else:
            copy = damaged_copy(bag, f"c{k}", offset, bit=int(rng.integers(8)))
        what = f"damage {k} at byte {offset}"
        try:
            episodes = read_bag(copy)
        except BagReadError as err:
            raised += 1
            text = str(err)
            assert str(copy) in text and re.search(r"byte offset \d+", text) and "\n" not in text, (what, text)
        else:
            assert len(episodes) == len(clean) and all(map(identical, episodes, clean)), what
        try:
            prefix = read_bag(copy, allow_partial=True)
        except BagReadError as err:  # damage before the first episode's chunk: said, never an empty list
            assert "nothing before the damage is readable" in str(err), (what, str(err))
            prefix = []
        assert len(prefix) <= len(clean) and all(map(identical, prefix, clean)), what
        shutil.rmtree(copy)
    assert raised >= 40  # nearly every byte of the file is covered by a CRC or checked structure


def test_metadata_yaml_lists_the_offered_qos_of_each_topic(bag: Path) -> None:
    from snce_nav.data.conventions import TOPIC_QOS

    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    profiles = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
                for t in info["topics_with_message_count"]}
    assert set(profiles) == {"/crowd/state", "/cmd_vel", "/expert/cmd_vel", "/episode/status"}
    infinite = {"sec": 9223372036, "nsec": 854775807}
    for topic, listed in profiles.items():
        assert isinstance(listed, list) and len(listed) == 1, topic
        (profile,) = listed
        assert profile == {**TOPIC_QOS[topic], "deadline": infinite, "lifespan": infinite, "liveliness": "automatic",
                           "liveliness_lease_duration": infinite, "avoid_ros_namespace_conventions": False}
    assert profiles["/episode/status"][0]["durability"] == "transient_local"
    assert profiles["/episode/status"][0]["reliability"] == "reliable"
    assert profiles["/crowd/state"][0]["durability"] == "volatile"


def test_the_channel_metadata_in_the_mcap_carries_the_same_qos(bag: Path) -> None:
    from snce_nav.data.conventions import TOPIC_QOS

    with (bag / "orig.mcap").open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None
    by_topic = {c.topic: YAML(typ="safe").load(c.metadata["offered_qos_profiles"]) for c in summary.channels.values()}
    assert by_topic["/episode/status"][0]["durability"] == "transient_local"
    assert by_topic["/crowd/state"][0]["depth"] == TOPIC_QOS["/crowd/state"]["depth"]


def test_bag_qos_matches_the_profiles_the_graph_publishes_with() -> None:
    rclpy_qos = pytest.importorskip("rclpy.qos")
    from snce_nav.data.conventions import TOPIC_QOS
    from snce_nav.ros import qos
    from snce_nav.ros.params import SIM_NODE_DEFAULTS

    def plain(profile) -> dict:
        return {"history": profile.history.name.lower(), "depth": profile.depth,
                "reliability": profile.reliability.name.lower(), "durability": profile.durability.name.lower()}

    assert isinstance(qos.status_history(), rclpy_qos.QoSProfile)
    assert TOPIC_QOS["/episode/status"] == plain(qos.status_history())
    assert TOPIC_QOS["/crowd/state"] == plain(qos.reliable(SIM_NODE_DEFAULTS["state_qos_depth"]))
    assert TOPIC_QOS["/cmd_vel"] == plain(qos.reliable(qos.COMMAND_DEPTH))


def test_a_killed_writer_leaves_crc_checked_chunks(tmp_path: Path) -> None:
    records = [make_record(31, 6, 2), make_record(32, 5, 1)]
    with BagWriter(tmp_path / "live", META) as writer:
        writer.write_record(records[0])
        writer.write_record(records[1])
        snapshot = shutil.copytree(tmp_path / "live", tmp_path / "snapshot")  # as if SIGKILLed here
    episodes = read_bag(snapshot, allow_partial=True)
    assert [e.seed for e in episodes] == [31, 32]
    assert all(map(identical, episodes, read_bag(tmp_path / "live")))
    data = (snapshot / "live.mcap").read_bytes()
    last = chunks_in_prefix(data)[-1]
    damaged = bytearray(data)
    damaged[last + 60] ^= 0x10  # one bit inside episode 32's records
    (snapshot / "live.mcap").write_bytes(bytes(damaged))
    episodes = read_bag(snapshot, allow_partial=True)
    assert [e.seed for e in episodes] == [31]


def chunks_in_prefix(data: bytes) -> list[int]:
    """Offsets of the chunk records of an MCAP file that may end without a summary."""
    offsets, offset = [], len(MAGIC)
    while offset + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, offset)
        if opcode == 0x06:
            offsets.append(offset)
        if opcode == 0x0F:
            break
        offset += 9 + length
    return offsets
