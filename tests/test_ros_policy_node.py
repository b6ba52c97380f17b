"""policy_node's watchdog, across processes on a private DDS domain: one reply per state, zero velocity for
stale, NaN or undecodable states, a stop command when states cease, and it keeps running."""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import Twist  # noqa: E402
from snce_nav_msgs.msg import CrowdState  # noqa: E402

from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402
from snce_nav.ros.convert import state_from_sim  # noqa: E402
from snce_nav.ros.policy_guard import SPEED_TOLERANCE  # noqa: E402
from ros_support import ros_graph  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402


def test_watchdog_answers_every_bad_state_with_zero_and_stops_the_robot_when_states_cease(tmp_path):
    sim = CrowdSim(SimConfig())
    sim.reset([1000])
    good = state_from_sim(sim, 0, episode_id=0, stamp_ns=0)
    orca = make_policy("orca")
    orca.reset(SimConfig(), 1)
    expected = np.append(orca.act(sim.observe())[0], 0.0)  # the in-process decision, as (vx, vy, wz)
    with ros_graph(tmp_path) as (graph, probe):
        policy = graph.start("policy_node", {"stale_after": 0.5, "policy": "orca"})
        replies: list[np.ndarray] = []
        probe.node.create_subscription(Twist, names.CMD_VEL, lambda m: replies.append(
            np.array([m.linear.x, m.linear.y, m.angular.z])), qos.reliable(100))
        pub = probe.node.create_publisher(CrowdState, names.CROWD_STATE, qos.reliable(10))
        probe.spin_until(lambda: pub.get_subscription_count() >= 1 and probe.node.count_publishers(names.CMD_VEL) >= 1,
                         60, "policy_node")
        probe.spin_for(0.3)

        def send(data: bytes) -> np.ndarray:
            before = len(replies)
            pub.publish(data)
            probe.spin_until(lambda: len(replies) > before, 10, "a reply")
            probe.spin_for(0.05)
            assert len(replies) == before + 1, "exactly one command per state"
            return replies[-1]

        def stamped(state, age_s=0.0):
            state.stamp_ns = time.time_ns() - int(age_s * 1e9)  # the node runs on wall time (no use_sim_time)
            return cdr.encode_crowd_state(state)

        np.testing.assert_array_equal(send(stamped(good)), expected)
        assert not send(stamped(good, age_s=2.0)).any()  # stale
        nan_state = state_from_sim(sim, 0, episode_id=0, stamp_ns=0)
        nan_state.humans[2, 0] = np.nan
        assert not send(stamped(nan_state)).any()  # NaN
        assert not send(b"\x00\x01\x00\x00garbage").any()  # does not decode
        np.testing.assert_array_equal(send(stamped(good)), expected)  # recovered
        count = len(replies)
        # no state for stale_after: one stop command, not a stream (a wait, not a window: DDS can hold a
        # sample back for seconds on a loaded machine)
        probe.spin_until(lambda: len(replies) > count, 5.0, "the watchdog's stop command")
        probe.spin_for(1.5)
        assert len(replies) == count + 1 and not replies[-1].any()
        assert policy.alive()
        assert policy.stop() == 0, policy.log_text()[-3000:]  # SIGINT: a clean exit, close() ran
    log = policy.log_text()
    assert "stale" in log and "NaN" in log and "does not decode" in log and "no fresh" in log
    assert "decision latency p50=" in log


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_node_cleanly_every_time(tmp_path, sig):
    # SIGINT / SIGTERM while states arrive: exit code 0 and close()'s summary in the log, run after run
    # (with Python's KeyboardInterrupt the node crashed in destroy_node about one stop in four)
    sim = CrowdSim(SimConfig())
    sim.reset([1000])
    with ros_graph(tmp_path) as (graph, probe):
        pub = probe.node.create_publisher(CrowdState, names.CROWD_STATE, qos.reliable(10))
        replies = []
        probe.node.create_subscription(Twist, names.CMD_VEL, replies.append, qos.reliable(100))
        for run in range(3):
            policy = graph.start("policy_node", {"policy": "orca"}, name=f"policy{run}")
            probe.spin_until(lambda: probe.node.count_publishers(names.CMD_VEL) >= 1, 60, "policy_node")
            before, deadline = len(replies), time.monotonic() + 60
            while len(replies) < before + 3:  # states until three are answered (the node is active)
                assert time.monotonic() < deadline, "policy_node answered no state"
                pub.publish(cdr.encode_crowd_state(state_from_sim(sim, 0, episode_id=0, stamp_ns=time.time_ns())))
                probe.spin_for(0.05)
            assert policy.stop(sig=sig) == 0, policy.log_text()[-3000:]
            assert "decision latency p50=" in policy.log_text()
            probe.spin_until(lambda: probe.node.count_publishers(names.CMD_VEL) == 0, 10, "the node to leave")


def _policy_probe(graph, probe, params):
    """policy_node started with ``params``, a cmd_vel listener and a crowd/state publisher, all matched."""
    policy = graph.start("policy_node", params)
    replies: list[tuple[float, np.ndarray]] = []
    probe.node.create_subscription(Twist, names.CMD_VEL, lambda m: replies.append(
        (time.monotonic(), np.array([m.linear.x, m.linear.y, m.angular.z]))), qos.reliable(100))
    pub = probe.node.create_publisher(CrowdState, names.CROWD_STATE, qos.reliable(10))
    probe.spin_until(lambda: pub.get_subscription_count() >= 1 and probe.node.count_publishers(names.CMD_VEL) >= 1,
                     60, "policy_node")
    probe.spin_for(0.3)

    def send(state) -> np.ndarray:
        before = len(replies)
        pub.publish(cdr.encode_crowd_state(state))
        probe.spin_until(lambda: len(replies) > before, 10, "a reply")
        probe.spin_for(0.05)
        assert len(replies) == before + 1, "exactly one command per state"
        return replies[-1][1]

    return policy, replies, send


def test_without_the_yaml_sim_stamped_states_are_answered_and_insane_ones_refused(tmp_path):
    # no use_sim_time: every state stamped in sim time (0, 0.25 s, ...) used to be "stale" -> zero velocity
    sim = CrowdSim(SimConfig())
    sim.reset([1000])
    orca = make_policy("orca")
    orca.reset(SimConfig(), 1)
    expected = np.append(orca.act(sim.observe())[0], 0.0)
    with ros_graph(tmp_path) as (graph, probe):
        policy, replies, send = _policy_probe(graph, probe, {"policy": "orca"})
        np.testing.assert_array_equal(send(state_from_sim(sim, 0, episode_id=0, stamp_ns=0)), expected)
        huge = state_from_sim(sim, 0, episode_id=0, stamp_ns=0)
        huge.robot[7] = 1e6  # v_pref 1e6 made the policy publish 158 km/s
        assert not send(huge).any()
        fast = state_from_sim(sim, 0, episode_id=0, stamp_ns=0)
        fast.humans[1, 3] = 1e6
        assert not send(fast).any()
        quick = state_from_sim(sim, 0, episode_id=1, stamp_ns=0)
        quick.robot[7] = 3.0  # within the bounds: answered, and never faster than v_pref
        assert 0 < np.hypot(*send(quick)[:2]) <= 3.0 * (1 + SPEED_TOLERANCE)
        assert policy.stop() == 0
    log = policy.log_text()
    assert "robot v_pref 1e+06 exceeds max_v_pref=10" in log and "is stale" not in log  # (one warning a second)


def test_the_watchdog_stops_the_robot_on_wall_time_when_sim_time_stops_with_the_simulator(tmp_path):
    # use_sim_time: the watchdog measured on sim time, which stops with /clock, so it never fired
    from rosgraph_msgs.msg import Clock as ClockMsg

    sim = CrowdSim(SimConfig())
    sim.reset([1000])
    with ros_graph(tmp_path) as (graph, probe):
        policy, replies, send = _policy_probe(graph, probe, {"policy": "orca", "use_sim_time": True,
                                                             "stale_after": 0.5})
        clock = probe.node.create_publisher(ClockMsg, names.CLOCK, qos.reliable(10))
        probe.spin_until(lambda: clock.get_subscription_count() >= 1, 30, "policy_node's /clock subscription")
        for step in range(4):
            stamp = 10 * 10**9 + step * 250_000_000
            clock.publish(cdr.encode_clock(stamp))
            probe.spin_for(0.05)
            assert send(state_from_sim(sim, 0, episode_id=0, stamp_ns=stamp)).any()
        # the simulator is gone: no /clock, no states
        count = len(replies)
        # it fires on wall time (on sim time it never would); 3 s leaves a loaded machine room past stale_after
        probe.spin_until(lambda: len(replies) > count, 3.0, "the watchdog's zero command")
        probe.spin_for(1.0)
        assert len(replies) == count + 1 and not replies[-1][1].any()  # one stop command, not a stream
        assert policy.stop() == 0
    assert "no fresh crowd/state for 0.5s of wall time" in policy.log_text()


def test_an_idle_node_does_not_repeat_its_latency_line(tmp_path):
    sim = CrowdSim(SimConfig())
    sim.reset([1000])
    with ros_graph(tmp_path) as (graph, probe):
        policy, replies, send = _policy_probe(graph, probe, {"policy": "orca", "latency_log_period": 0.2,
                                                             "stale_after": -1.0})
        send(state_from_sim(sim, 0, episode_id=0, stamp_ns=0))
        probe.spin_for(2.0)  # about ten periods, no new decision
        lines = [line for line in policy.log_text().splitlines() if "decision latency" in line]
        assert len(lines) == 1 and "over 1 decisions" in lines[0], lines
        send(state_from_sim(sim, 0, episode_id=0, stamp_ns=0))
        probe.spin_until(lambda: "over 2 decisions" in policy.log_text(), 10, "the line for the new decision")
        assert policy.stop() == 0
    lines = [line for line in policy.log_text().splitlines() if "decision latency" in line]
    assert len(lines) == 3 and "over 2 decisions" in lines[-1], lines  # and once at shutdown
