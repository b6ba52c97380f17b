"""Lockstep through real DDS when the policy walks away or answers with the wrong stamps: a policy deactivated
mid-episode ends that episode ABORTED (its stop command is no step of it) and the next waits until it is active
again; stamped replies that answer no state are counted, warned about, and named by the abort."""
from __future__ import annotations

import time

import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import TwistStamped  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from snce_nav_msgs.msg import CrowdState, EpisodeStatus  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402

# episodes of some 12,000 steps (the robot crosses a 150 m circle at 0.1 m/s), so a deactivation lands
# mid-episode however slowly the change_state call goes through on a loaded machine
LONG = {"human_num": 1, "circle_radius": 150.0, "time_limit": 4000.0, "robot_v_pref": 0.1}


def _listen(probe) -> dict:
    got = {"states": [], "final": []}
    probe.node.create_subscription(
        CrowdState, names.CROWD_STATE,
        lambda d: got["states"].append((lambda s: (s.episode_id, s.step, s.stamp_ns))(cdr.decode_crowd_state(d))),
        qos.reliable(1000), raw=True)
    probe.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS,
                                   lambda m: m.outcome != m.RUNNING and got["final"].append(m), qos.status_history())
    return got


@pytest.mark.parametrize("stamped", [False, True])
def test_a_policy_deactivated_mid_episode_gets_it_aborted_and_the_next_waits_for_it(tmp_path, stamped):
    with ros_graph(tmp_path) as (graph, probe):
        got = _listen(probe)
        sim = graph.start("sim_node", {**LONG, "min_subscribers": 2, "episodes": 3, "abort_after": 60.0,
                                       "markers_rate": 0.0,
                                       "enable_stamped_cmd_vel": stamped})
        policy = graph.start("policy_node", {**LONG, "policy": "orca", "enable_stamped_cmd_vel": stamped})
        change = probe.node.create_client(ChangeState, "/policy_node/change_state")
        probe.spin_until(change.service_is_ready, 60, "policy_node's change_state", [sim, policy])
        probe.spin_until(lambda: any(s[1] >= 20 for s in got["states"]), 60, "20 steps", [sim, policy])

        def transition(tid: int) -> None:
            assert probe.call(change, ChangeState.Request(transition=Transition(id=tid)), 30, "change_state").success

        transition(Transition.TRANSITION_DEACTIVATE)
        # the old sim took the stop command for a step, waited, and after re-activation finished the episode
        probe.spin_until(lambda: got["final"], 30, "the episode's end", [sim, policy])
        final = got["final"][0]
        assert final.episode_id == 0 and final.outcome == EpisodeStatus.ABORTED, final
        assert final.steps < 12_000  # ended by the deactivation, long before the robot arrives
        probe.spin_for(1.5)
        assert not [s for s in got["states"] if s[0] > 0]  # the next episode waits for the policy
        transition(Transition.TRANSITION_ACTIVATE)
        probe.spin_until(lambda: any(s[0] == 1 and s[1] >= 5 for s in got["states"]), 60, "episode 1 running",
                         [sim, policy])
        assert len(got["final"]) == 1
    log = sim.log_text()
    assert "interrupted: /policy_node left the active state (deactivating)" in log, log[-3000:]
    assert "/policy_node is active again" in log


def test_replies_with_stamps_of_no_state_are_counted_and_named_by_the_abort(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        cmd = probe.node.create_publisher(TwistStamped, names.CMD_VEL, qos.reliable(10))
        answered = []

        def answer(data: bytes) -> None:  # a policy that stamps its replies with its own clock
            state = cdr.decode_crowd_state(data)
            cmd.publish(cdr.encode_twist_stamped(state.stamp_ns + 1, "map", 0.1, 0.0, 0.0))
            answered.append(state.step)

        probe.node.create_subscription(CrowdState, names.CROWD_STATE, answer, qos.reliable(100), raw=True)
        finals = []
        probe.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS,
                                       lambda m: m.outcome != m.RUNNING and finals.append(m), qos.status_history())
        sim = graph.start("sim_node", {"enable_stamped_cmd_vel": True, "abort_after": 1.5, "reply_timeout": 0.3,
                                       "episodes": 1})
        start = time.monotonic()
        probe.spin_until(lambda: finals, 60, "the aborted episode", [sim])
        assert finals[0].outcome == EpisodeStatus.ABORTED and finals[0].steps == 0 and len(answered) >= 2
        assert time.monotonic() - start < 60
    log = sim.log_text()
    assert "a TwistStamped stamped 1 ns answers no state (the current state is stamped 0 ns); ignored" in log, log
    assert "aborted after 0 steps: no reply with the state's stamp (replies with a stamp of no state: " in log, log
