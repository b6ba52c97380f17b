"""Lockstep through real DDS with a plain Twist that arrives while the simulator is busy: a policy that sends an
extra stop right after each reply (as policy_node's watchdog does when a reset or step outlasts stale_after)
must not have that stop taken for the reply to the next state. The simulator compares each command's receive
time with the time the state went out; without that, the stop steps the next state and every later reply lags
one state behind."""
from __future__ import annotations

import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import Twist  # noqa: E402
from snce_nav_msgs.msg import CrowdState, EpisodeStatus  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402


def _speed(step: int) -> float:
    return 0.02 * (step % 40 + 1)  # a different, non-zero x velocity for each state of an episode


def test_a_stop_received_before_the_next_state_went_out_steps_nothing(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        cmd = probe.node.create_publisher(Twist, names.CMD_VEL, qos.reliable(100))
        states = []

        def answer(data: bytes) -> None:
            state = cdr.decode_crowd_state(data)
            states.append(state)
            cmd.publish(cdr.encode_twist(_speed(state.step), 0.0, 0.0))
            cmd.publish(cdr.encode_twist(0.0, 0.0, 0.0))  # the stray stop, received while the sim steps

        probe.node.create_subscription(CrowdState, names.CROWD_STATE, answer, qos.reliable(1000), raw=True)
        finals = []
        probe.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS,
                                       lambda m: m.outcome != m.RUNNING and finals.append(m), qos.status_history())
        # 60 humans in a 10 m square: each step takes long enough that the stop is received before the next state
        sim = graph.start("sim_node", {"episodes": 1, "human_num": 60, "scenario": "square_crossing",
                                       "time_limit": 8.0, "abort_after": 30.0, "markers_rate": 0.0})
        probe.spin_until(lambda: finals, 120, "the episode's end", [sim])
    steps = {s.step: s for s in states if s.episode_id == finals[0].episode_id}
    assert finals[0].outcome != EpisodeStatus.ABORTED and len(steps) > 10, (finals[0], len(steps))
    # each state's robot velocity is the reply to the state before it: no state was stepped by a stop
    lagging = [k for k in sorted(steps) if k > 0 and abs(steps[k].robot_vel[0] - _speed(k - 1)) > 1e-9]
    assert not lagging, [(k, float(steps[k].robot_vel[0]), _speed(k - 1)) for k in lagging[:5]]
    log = sim.log_text()
    assert "episode aborted" not in log, log[-2000:]
