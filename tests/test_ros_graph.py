"""sim_node and policy_node as processes on a private DDS domain: lockstep evaluation equals the in-process
one seed for seed, the reset service, and the realtime mode's timer and stale-command handling."""
from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from snce_nav_msgs.msg import CrowdState, EpisodeStatus  # noqa: E402
from snce_nav_msgs.srv import ResetEpisode  # noqa: E402

from snce_nav.eval.metrics import summarize  # noqa: E402
from snce_nav.eval.rollout import run_episodes  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402
from snce_nav.ros.backend import evaluate_ros  # noqa: E402
from ros_support import ros_graph  # noqa: E402
from snce_nav.sim.config import SimConfig, phase_seeds  # noqa: E402

ARRAYS = ("rewards", "d_min", "robot_path", "human_paths", "human_goals", "robot_vel", "human_vel", "actions")


@pytest.mark.parametrize("stamped, episodes", [(False, 12), (True, 3)])
def test_lockstep_episodes_through_ros_equal_the_in_process_ones(stamped, episodes):
    config = SimConfig()
    seeds = phase_seeds("test", episodes, 1020)
    records, stats = evaluate_ros("orca", config, seeds, stamped=stamped)
    reference = run_episodes(make_policy("orca"), config, seeds)
    assert [r.seed for r in records] == seeds
    for got, ref in zip(records, reference):
        assert (got.outcome, got.time, got.ret) == (ref.outcome, ref.time, ref.ret), got.seed
        for name in ARRAYS:
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=f"seed {got.seed} {name}")
    assert summarize(records) == summarize(reference)
    assert stats.env_steps == sum(r.steps for r in reference) and stats.env_steps_per_s > 0
    assert stats.policy["zero_replies"] == 0 and stats.policy["latency_p99_ms"] is not None


def _listen(probe):
    got = {"states": [], "status": [], "odom": [], "goal": [], "clock": []}
    node = probe.node
    node.create_subscription(CrowdState, names.CROWD_STATE, lambda d: got["states"].append(cdr.decode_crowd_state(d)),
                             qos.reliable(1000), raw=True)
    node.create_subscription(EpisodeStatus, names.EPISODE_STATUS, got["status"].append, qos.status_history())
    node.create_subscription(Odometry, names.ODOM, got["odom"].append, qos.reliable(100))
    node.create_subscription(PoseStamped, names.GOAL_POSE, got["goal"].append, qos.latched())
    node.create_subscription(Clock, names.CLOCK, got["clock"].append, qos.reliable(100))
    return got


def test_reset_service_and_a_reset_that_waits_for_the_reply_to_the_last_state(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        graph.start("sim_node", {"auto_reset": False, "wait_for_policy": False, "reply_timeout": 30.0})
        got = _listen(probe)
        client = probe.node.create_client(ResetEpisode, names.RESET_SERVICE)
        cmd = probe.node.create_publisher(Twist, names.CMD_VEL, qos.reliable(10))
        probe.spin_until(client.service_is_ready, 60, "the reset service")
        probe.spin_until(lambda: probe.node.count_subscribers(names.CMD_VEL) >= 1, 30, "sim_node's cmd_vel subscription")

        def reset(phase, seed):
            future = client.call_async(ResetEpisode.Request(phase=phase, seed=seed))
            probe.spin_until(future.done, 30, "a reset response")
            return future.result()

        bad = reset("bogus", 1)
        assert not bad.success and "bogus" in bad.message
        first = reset("test", -1)
        assert first.success and (first.seed, first.episode_id) == (1000, 0)
        probe.spin_until(lambda: len(got["states"]) == 1, 30, "state 0")
        cmd.publish(Twist())  # the reply to state 0: one step
        probe.spin_until(lambda: len(got["states"]) == 2, 30, "state 1")
        assert (got["states"][1].step, got["states"][1].seed) == (1, 1000)
        second = reset("val", 5)  # state 1 has no reply yet: the new episode must wait for it
        assert second.success and (second.seed, second.episode_id) == (5, 1)
        probe.spin_for(0.5)
        assert len(got["states"]) == 2
        cmd.publish(Twist())  # the late reply to state 1 is consumed, it does not step either episode
        probe.spin_until(lambda: len(got["states"]) == 3, 30, "the new episode's first state")
        new = got["states"][2]
        assert (new.episode_id, new.step, new.seed) == (1, 0, 5)
        assert new.stamp_ns == got["states"][1].stamp_ns + 250_000_000  # sim time never goes back
        third = reset("test", -1)
        assert third.seed == 1001  # "next case of the phase" continues after 1000
        def running():
            return [(s.episode_id, s.seed, s.phase) for s in got["status"] if s.outcome == EpisodeStatus.RUNNING]

        probe.spin_until(lambda: len(running()) >= 2, 10, "two episodes' RUNNING status")
        assert running()[:2] == [(0, 1000, "test"), (1, 5, "val")]
        assert got["goal"] and got["clock"] and got["odom"]
        odom = got["odom"][-1]
        assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
        assert got["goal"][-1].header.frame_id == "odom"  # REP-105: global_frame, default odom


def test_realtime_mode_steps_on_a_timer_and_zeroes_stale_commands(tmp_path):
    dt = 0.05
    with ros_graph(tmp_path) as (graph, probe):
        graph.start("sim_node", {"mode": "realtime", "dt": dt, "time_limit": 60.0, "cmd_timeout": 0.15,
                                 "wait_for_policy": False})
        got = _listen(probe)
        cmd = probe.node.create_publisher(Twist, names.CMD_VEL, qos.reliable(10))
        probe.spin_until(lambda: len(got["states"]) > 5, 60, "realtime states")
        t0, n0 = time.monotonic(), len(got["states"])
        probe.spin_for(1.0)
        rate = (len(got["states"]) - n0) / (time.monotonic() - t0)
        assert 0.5 / dt < rate < 1.5 / dt  # a 1/dt timer
        assert not got["states"][-1].robot_vel.any()  # no command at all: zero velocity
        twist = Twist()
        twist.linear.x, twist.linear.y = 0.25, -0.125
        end = time.monotonic() + 10.0  # waits, not windows: DDS can hold samples back for seconds
        while not np.array_equal(got["states"][-1].robot_vel, [0.25, -0.125]) and time.monotonic() < end:
            cmd.publish(twist)
            probe.spin_for(0.02)
        np.testing.assert_array_equal(got["states"][-1].robot_vel, [0.25, -0.125])
        # commands stopped: stale after cmd_timeout, the robot stops
        probe.spin_until(lambda: not got["states"][-1].robot_vel.any(), 10.0, "zero velocity once stale")
