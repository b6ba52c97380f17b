"""The recorder never drops an episode silently: episodes are keyed by (simulator session, episode id), so a
restarted simulator (which counts its episodes from 0 again) is recorded in full, and every message that does
not reach the bag is counted in the closing figures (received = written + discarded, per topic)."""
from __future__ import annotations

import json
import re
import signal
import time

import pytest

from snce_nav.ros.episodes import EpisodeAssembler, publisher_session
from snce_nav.sim.config import SimConfig
from ros_support import prepare_episodes  # noqa: E402

CONFIG = SimConfig()


def feed(asm: EpisodeAssembler, episodes, session) -> list:
    out = []
    for states, status in episodes:
        for s in states:
            out += asm.add_state(s, session)
        out += asm.add_status(status, session)
    return out


def test_a_restarted_simulator_counting_from_zero_is_a_new_session_and_nothing_is_dropped():
    first, _ = prepare_episodes(400, phase="train")
    second, _ = prepare_episodes(400, phase="val")
    assert len(first) >= 6 and len(second) >= 6
    asm = EpisodeAssembler(CONFIG)
    got = feed(asm, first, b"sim-a")
    crashed_states, _ = first[0]  # a half episode of the first simulator, killed mid-episode ...
    for s in crashed_states[:5]:
        s = type(s)(**{**s.__dict__, "episode_id": len(first)})
        asm.add_state(s, b"sim-a")
    got += feed(asm, second, b"sim-b")  # ... then restarted: episode ids 0, 1, ... again
    asm.flush()
    assert [r.seed for r in got] == [st[0].seed for st, _ in first] + [st[0].seed for st, _ in second]
    assert asm.dropped == 1 and "simulator session 0" in asm.problems[0]
    assert asm.discarded_by_topic == {"state": 5, "status": 0}
    assert asm.sessions == {b"sim-a": 0, b"sim-b": 1}


def test_without_sessions_a_late_message_is_counted_not_silently_ignored():
    episodes, _ = prepare_episodes(400, phase="train")
    asm = EpisodeAssembler(CONFIG)
    feed(asm, episodes, None)
    states, status = episodes[0]
    asm.add_state(states[0])  # episode 0 again, long after it was written
    asm.add_status(status)
    assert asm.discarded["late"] + asm.discarded["after_written"] == 2
    assert asm.discarded_by_topic == {"state": 1, "status": 1}


def test_the_session_is_the_publishing_participant():
    gid = bytes(range(16))
    assert publisher_session({"publisher_gid": {"implementation_identifier": "rmw_fastrtps_cpp", "data": gid}}) \
        == gid[:12]
    assert publisher_session({"publisher_gid": {"implementation_identifier": "rmw_zenoh_cpp", "data": gid}}) == gid
    assert publisher_session(None) is None


# ------------------------------------------------------------------------------------------ across processes
def closing_figures(log: str) -> dict:
    line = next(x for x in reversed(log.splitlines()) if "closed {" in x)
    return json.loads(line.split("closed ", 1)[1])


def publish_states(node, states, topic="crowd/state"):
    from rclpy.duration import Duration
    from snce_nav_msgs.msg import CrowdState

    from snce_nav.ros import qos
    from snce_nav.ros.cdr import encode_crowd_state

    pub = node.create_publisher(CrowdState, topic, qos.reliable(1000))
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    for s in states:
        pub.publish(encode_crowd_state(s))
        time.sleep(0.001)
    pub.wait_for_all_acked(Duration(seconds=30))


def test_a_simulator_restart_is_recorded_in_full_and_every_discarded_message_is_counted(tmp_path):
    pytest.importorskip("snce_nav_msgs")
    from ros_support import replay, ros_graph

    from snce_nav.data import read_bag
    from snce_nav.ros.client import GraphClient

    first, _ = prepare_episodes(500, phase="train")  # ids 0 .. n-1, more than the assembler's window
    second, _ = prepare_episodes(500, phase="val")  # ids from 0 again: a restarted simulator
    assert len(first) > 8 and len(second) > 8
    partial = [type(s)(**{**s.__dict__, "episode_id": len(first)}) for s in first[0][0][:6]]
    with ros_graph(tmp_path) as (graph, probe):
        recorder = graph.start("recorder_node", {"bag": str(tmp_path / "bag")})
        sim_a = GraphClient("sim_a", graph.domain_id)  # its own Context: its own DDS participant
        try:
            replay(sim_a.node, first, 2000.0)
            publish_states(sim_a.node, partial)  # then it dies mid-episode
        finally:
            sim_a.close()
        sim_b = GraphClient("sim_b", graph.domain_id)
        try:
            replay(sim_b.node, second, 2000.0)
        finally:
            sim_b.close()
        time.sleep(1.0)
        assert recorder.stop(sig=signal.SIGINT) == 0
    episodes = read_bag(tmp_path / "bag")
    assert [e.seed for e in episodes] == [st[0].seed for st, _ in first] + [st[0].seed for st, _ in second]
    assert [e.episode_id for e in episodes] == list(range(len(first))) + list(range(len(second)))
    log = recorder.log_text()
    figures = closing_figures(log)
    assert figures["sessions"] == 2 and figures["incomplete"] == 1
    assert figures["discarded"] == {"state": len(partial), "status": 0, "clock": 0, "expert": 0}
    for topic in ("state", "status"):
        assert figures["received"][topic] == figures["written"][topic] + figures["discarded"][topic], figures
    assert re.search(rf"not written: episode {len(first)} \(seed {first[0][0][0].seed}\) of simulator session 0", log)
    assert "message(s) not in the bag" in log


def test_sim_node_killed_and_restarted_with_another_phase_is_recorded_in_full(tmp_path):
    pytest.importorskip("snce_nav_msgs")
    from snce_nav_msgs.msg import EpisodeStatus

    from ros_support import ros_graph

    from snce_nav.data import read_bag
    from snce_nav.ros import names, qos

    ended = set()
    with ros_graph(tmp_path) as (graph, probe):  # transient local: a status sent before the match still comes
        probe.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS,
                                       lambda m: ended.add((m.phase, m.episode_id)) if m.outcome else None,
                                       qos.status_history())
        recorder = graph.start("recorder_node", {"bag": str(tmp_path / "bag"), "policy": "orca"})
        graph.start("policy_node", {"use_sim_time": True, "policy": "orca"})
        sim = graph.start("sim_node", {"episodes": 3, "min_subscribers": 2}, name="sim_test")
        probe.spin_until(lambda: len(ended) == 3, 90, "three test episodes")
        # the probe may have the last status before the recorder: reliable DDS gets it there unless the sim dies
        # first (then the recorder reports that episode as incomplete), so the sim idles a moment, as after N
        probe.spin_for(2.0)
        sim.send(signal.SIGKILL)
        sim.stop(grace=5)
        graph.start("sim_node", {"episodes": 3, "min_subscribers": 2, "phase": "val"}, name="sim_val")
        probe.spin_until(lambda: len(ended) == 6, 90, "three val episodes after the restart")
        probe.spin_for(2.0)
        assert recorder.stop(sig=signal.SIGTERM) == 0
    episodes = read_bag(tmp_path / "bag")
    assert [(e.phase, e.episode_id, e.seed) for e in episodes] == \
        [("test", i, 1000 + i) for i in range(3)] + [("val", i, i) for i in range(3)]
    figures = closing_figures(recorder.log_text())
    assert figures["sessions"] == 2 and figures["episodes_written"] == 6
    for topic in ("state", "status", "clock"):
        assert figures["received"][topic] == figures["written"][topic] + figures["discarded"][topic], figures
