"""recorder_node across processes on a private DDS domain: a live lockstep graph is recorded completely in the
collector's layout (checked with our reader and with mcap's), nothing is lost at 1 kHz, SIGTERM closes the bag,
and after SIGKILL every finished episode can still be read."""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from ruamel.yaml import YAML  # noqa: E402
from snce_nav_msgs.msg import EpisodeStatus  # noqa: E402

from snce_nav.data import BagReadError, read_bag, write_episodes  # noqa: E402
from snce_nav.data.distro import ros_distro  # noqa: E402
from snce_nav.eval.rollout import run_episodes  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.ros import names, qos  # noqa: E402
from snce_nav.sim.config import SimConfig, phase_seeds  # noqa: E402
from ros_support import count_bag_messages, prepare_episodes, replay, ros_graph  # noqa: E402

BAG_ARRAYS = ("robot_path", "robot_vel", "robot_theta", "robot_goal", "human_paths", "human_vel", "human_radius",
              "human_goals", "actions")


def assert_same_episodes(got, ref):
    assert [(e.seed, e.outcome, e.steps) for e in got] == [(e.seed, e.outcome, e.steps) for e in ref]
    for a, b in zip(got, ref):
        assert (a.ret, a.time, a.min_separation, a.phase) == (b.ret, b.time, b.min_separation, b.phase)
        for name in BAG_ARRAYS:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"seed {a.seed} {name}")


def test_a_live_lockstep_graph_is_recorded_like_the_fast_collector_records_it(tmp_path):
    bag = tmp_path / "live"
    started_ns = time.time_ns()
    with ros_graph(tmp_path) as (graph, probe):
        ended = set()
        probe.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS,
                                       lambda m: ended.add(m.episode_id) if m.outcome else None, qos.status_history())
        recorder = graph.start("recorder_node", {"bag": str(bag), "policy": "orca"})
        graph.start("policy_node", {"use_sim_time": True, "policy": "orca"})
        graph.start("sim_node", {"episodes": 3, "min_subscribers": 2})  # policy + recorder see every state
        probe.spin_until(lambda: len(ended) == 3, 90, "three episodes")
        # the recorder says nothing before it closes; reliable DDS can hold a sample back for seconds under
        # load, so its last messages get a few seconds to arrive
        probe.spin_for(3.0)
        assert recorder.stop(sig=signal.SIGTERM) == 0
    assert (bag / "metadata.yaml").exists()  # closed cleanly
    reference = run_episodes(make_policy("orca"), SimConfig(), phase_seeds("test", 3))
    collected = write_episodes(tmp_path / "collected", reference)  # what `snce-nav collect` writes
    assert_same_episodes(read_bag(bag), read_bag(collected))
    # an independent reader: mcap + mcap_ros2 decode every message with the schemas embedded in the bag
    counts, statuses, clocks, state_stamps = {}, [], [], []
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/crowd/state":
                state_stamps.append(decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec)
                assert message.log_time > started_ns  # logged when received (system clock), not rebuilt from 0
                if decoded.step == 0:
                    assert decoded.seed in (1000, 1001, 1002) and len(decoded.humans) == 5
            elif channel.topic == "/episode/status":
                statuses.append((decoded.episode_id, decoded.outcome))
            elif channel.topic == "/clock":
                clocks.append(decoded.clock.sec * 10**9 + decoded.clock.nanosec)
    steps = sum(r.steps for r in reference)
    # every state, command and status (RUNNING at each start, the outcome at each end) and every /clock tick
    # (a state published again after reply_timeout under load comes with its /clock tick again)
    assert counts.pop("/clock") >= steps + 3
    assert counts == {"/crowd/state": steps + 3, "/cmd_vel": steps, "/episode/status": 6}
    assert sorted(statuses) == sorted([(i, EpisodeStatus.RUNNING) for i in range(3)]
                                      + [(i, e.outcome.value) for i, e in enumerate(reference)])
    assert set(state_stamps) == set(clocks)  # the simulator's own stamps: each state at its /clock time
    dt_ns = round(SimConfig().dt * 1e9)
    starts = [e.start_time_ns for e in read_bag(bag)]
    assert starts == [0, (reference[0].steps + 1) * dt_ns, (reference[0].steps + reference[1].steps + 2) * dt_ns]
    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == ros_distro() != "rosbags"


def test_nothing_is_lost_at_1khz_and_sigkill_leaves_every_finished_episode_readable(tmp_path):
    episodes, records = prepare_episodes(2000)
    with ros_graph(tmp_path) as (graph, probe):
        full = graph.start("recorder_node", {"bag": str(tmp_path / "full")}, name="full")
        killed = graph.start("recorder_node", {"bag": str(tmp_path / "killed")}, name="killed")
        # all episodes at 1 kHz; both recorders listen
        result = replay(probe.node, episodes, 1000.0, subscribers=2)
        assert result.rate_hz > 900
        time.sleep(1.0)
        assert full.stop() == 0
        killed.send(signal.SIGKILL)
        killed.stop(grace=5)
    counts = count_bag_messages(tmp_path / "full")
    assert counts["/crowd/state"] == result.states and counts["/episode/status"] == result.statuses  # 0 lost
    with pytest.raises(BagReadError, match="allow_partial"):
        read_bag(tmp_path / "killed")
    survived = read_bag(tmp_path / "killed", allow_partial=True)
    assert len(survived) == len(records)  # every episode finished before the kill is complete
    assert [e.seed for e in survived] == [r.seed for r in records]
    np.testing.assert_array_equal(survived[-1].actions, records[-1].actions)
