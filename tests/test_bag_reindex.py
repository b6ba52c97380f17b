"""`snce-nav bag reindex`: a recording killed with SIGKILL (no MCAP summary, no metadata.yaml) is rewritten whole
from its readable records and then opens in every reader (rosbags' AnyReader, mcap + mcap_ros2, read_bag);
the originals are kept; a whole bag is left alone."""
from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from snce_nav.data import BagPartialWarning, BagReadError, BagWriter, read_bag, read_metadata
from snce_nav.data import messages as m
from snce_nav.data.repair import reindex_bag
from ros_support import prepare_episodes  # noqa: E402

BIN = Path(sys.executable).parent


def every_reader(bag: Path) -> dict[str, int]:
    """Messages per topic, through rosbags' AnyReader and mcap_ros2 (each decoding every message); equal."""
    by_rosbags: dict[str, int] = {}
    with AnyReader([bag], default_typestore=m.typestore()) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            by_rosbags[connection.topic] = by_rosbags.get(connection.topic, 0) + 1
    by_mcap: dict[str, int] = {}
    with open(next(bag.glob("*.mcap")), "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None
        for _, channel, _, _ in reader.iter_decoded_messages():
            by_mcap[channel.topic] = by_mcap.get(channel.topic, 0) + 1
    assert by_rosbags == by_mcap
    return by_mcap


def test_a_snapshot_of_a_live_writer_is_rewritten_whole(tmp_path):
    _, records = prepare_episodes(120)
    with BagWriter(tmp_path / "live", {"generator": "test"}) as writer:
        for record in records[:2]:
            writer.write_record(record)
        snapshot = Path(shutil.copytree(tmp_path / "live", tmp_path / "snap"))  # as if SIGKILLed here
        writer.write_record(records[2])
    with pytest.raises(Exception):  # no summary, no metadata.yaml: rosbags refuses it
        with AnyReader([snapshot], default_typestore=m.typestore()):
            pass
    with pytest.warns(BagPartialWarning):
        before = read_bag(snapshot, allow_partial=True)
    result = reindex_bag(snapshot)
    assert result.done and result.episodes == 2 and "file ends" in result.left_out
    assert (snapshot / "live.mcap.orig").exists() and not (snapshot / "live.mcap").exists() and (snapshot / "metadata.yaml").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # whole now: no partial read
        after = read_bag(snapshot)
    assert [(e.seed, e.steps, e.start_time_ns) for e in after] == [(e.seed, e.steps, e.start_time_ns) for e in before]
    counts = every_reader(snapshot)
    assert counts["/crowd/state"] == sum(r.steps + 1 for r in records[:2])
    assert read_metadata(snapshot)["bag"]["episode_seeds"] == [r.seed for r in records[:2]]
    again = reindex_bag(snapshot)
    assert not again.done and "whole already" in again.summary()


def test_reindex_refuses_what_it_cannot_read_in_one_line(tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"\x00" * 100)
    with pytest.raises(BagReadError, match="nothing is readable"):
        reindex_bag(tmp_path / "junk")
    assert (tmp_path / "junk" / "junk.mcap").read_bytes() == b"\x00" * 100  # untouched
    done = subprocess.run([BIN / "snce-nav", "bag", "reindex", str(tmp_path / "nope")], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0 and "no such bag" in done.stderr


def test_a_recorder_killed_mid_run_is_reindexed_and_opens_in_every_reader(tmp_path):
    pytest.importorskip("snce_nav_msgs")
    from ros_support import replay, ros_graph


    episodes, records = prepare_episodes(600)
    bag = tmp_path / "killed"
    with ros_graph(tmp_path) as (graph, probe):
        recorder = graph.start("recorder_node", {"bag": str(bag)})
        replay(probe.node, episodes, 1000.0, stop_after_episodes=len(episodes) - 1)
        time.sleep(0.5)
        recorder.send(signal.SIGKILL)  # mid-run: the last episode never came, the bag was never closed
        recorder.stop(grace=5)
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(Exception):
        with open(next(bag.glob("*.mcap")), "rb") as f:
            list(make_reader(f).iter_messages())  # mcap's reader stops at the missing summary
    with pytest.warns(BagPartialWarning):
        survived = read_bag(bag, allow_partial=True)
    assert [e.seed for e in survived] == [r.seed for r in records[:-1]]
    done = subprocess.run([BIN / "snce-nav", "bag", "reindex", str(bag)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "originals kept as killed.mcap.orig" in done.stdout and done.stdout.count("\n") == 1
    whole = read_bag(bag)
    assert [(e.seed, e.steps, e.start_time_ns) for e in whole] == [(e.seed, e.steps, e.start_time_ns) for e in survived]
    counts = every_reader(bag)
    assert counts["/crowd/state"] == sum(r.steps + 1 for r in records[:-1])
    assert counts["/cmd_vel"] == sum(r.steps for r in records[:-1])
