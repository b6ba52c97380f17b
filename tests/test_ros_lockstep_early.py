"""Lockstep through real DDS with a plain Twist that arrives while the simulator is busy: a policy that sends a
stray stop while sim_node resets to the next episode (as policy_node's watchdog does when a reset outlasts
stale_after) must not have that stop taken for the reply to the new episode's first state. The simulator
compares each command's receive time with the time the state went out; without that, the stop steps the first
state and every later reply of the episode lags one state behind."""
from __future__ import annotations

import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import Twist  # noqa: E402
from snce_nav_msgs.msg import CrowdState, EpisodeStatus  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402

EPISODES = 3


def _speed(step: int) -> float:
    return 0.01 * (step + 1)  # a different, non-zero x velocity for each state of an episode


def test_a_stop_received_before_the_next_state_went_out_steps_nothing(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        cmd = probe.node.create_publisher(Twist, names.CMD_VEL, qos.reliable(100))
        states, finals = [], []

        def answer(data: bytes) -> None:
            state = cdr.decode_crowd_state(data)
            states.append(state)
            cmd.publish(cdr.encode_twist(_speed(state.step), 0.0, 0.0))

        def ended(msg) -> None:
            if msg.outcome != msg.RUNNING:
                finals.append(msg)
                cmd.publish(cdr.encode_twist(0.0, 0.0, 0.0))  # the stray stop, while the next episode is placed

        probe.node.create_subscription(CrowdState, names.CROWD_STATE, answer, qos.reliable(1000), raw=True)
        probe.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS, ended, qos.status_history())
        # placing 1000 humans in a 60 m square takes over 0.1 s: the stop is received before the next first state
        sim = graph.start("sim_node", {"episodes": EPISODES, "human_num": 1000, "scenario": "square_crossing",
                                       "square_width": 60.0, "time_limit": 2.0, "abort_after": 30.0,
                                       "markers_rate": 0.0})
        probe.spin_until(lambda: len(finals) >= EPISODES, 180, "the episodes' ends", [sim])
    later = [s for s in states if s.episode_id > finals[0].episode_id and s.step > 0]
    assert len({s.episode_id for s in later}) == EPISODES - 1 and all(f.outcome != EpisodeStatus.ABORTED
                                                                        for f in finals), finals
    # each state's robot velocity is the reply to the state before it: no first state was stepped by a stop
    lagging = [(s.episode_id, s.step, float(s.robot_vel[0]), _speed(s.step - 1)) for s in later
               if abs(s.robot_vel[0] - _speed(s.step - 1)) > 1e-9]
    assert not lagging, lagging[:5]
