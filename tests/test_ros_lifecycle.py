"""policy_node as a managed (lifecycle) node, driven through its lifecycle services from another process:
configure loads the policy, activate answers states, deactivate stops the robot, cleanup frees it."""
from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import Twist  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from snce_nav_msgs.msg import CrowdState  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402
from snce_nav.ros.convert import state_from_sim  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402


def test_transitions_through_the_lifecycle_services(tmp_path):
    sim = CrowdSim(SimConfig())
    sim.reset([1000])
    state = cdr.encode_crowd_state(state_from_sim(sim, 0, episode_id=0, stamp_ns=0))
    with ros_graph(tmp_path) as (graph, probe):
        policy = graph.start("policy_node", {"policy": "orca", "autostart": False})
        node = probe.node
        replies: list[np.ndarray] = []
        node.create_subscription(Twist, names.CMD_VEL, lambda m: replies.append(
            np.array([m.linear.x, m.linear.y, m.angular.z])), qos.reliable(100))
        pub = node.create_publisher(CrowdState, names.CROWD_STATE, qos.reliable(10))
        get = node.create_client(GetState, "/policy_node/get_state")
        change = node.create_client(ChangeState, "/policy_node/change_state")
        probe.spin_until(lambda: get.service_is_ready() and change.service_is_ready(), 60, "lifecycle services")

        def current() -> int:
            return probe.call(get, GetState.Request(), 60, "get_state").current_state.id

        def transition(tid: int) -> None:
            assert probe.call(change, ChangeState.Request(transition=Transition(id=tid)), 60, "change_state").success

        def answers() -> int:
            """How many commands one state gets (after the listener matched): up to 3 s for the first (DDS can
            hold a sample back for seconds on a loaded machine), then 0.5 s for any further one."""
            before, end = len(replies), time.monotonic() + 3.0
            pub.publish(state)
            while len(replies) == before and time.monotonic() < end:
                probe.spin_once(0.05)
            probe.spin_for(0.5)
            return len(replies) - before

        assert current() == State.PRIMARY_STATE_UNCONFIGURED
        assert node.count_publishers(names.CMD_VEL) == 0  # nothing loaded, no topics
        transition(Transition.TRANSITION_CONFIGURE)
        assert current() == State.PRIMARY_STATE_INACTIVE
        probe.spin_until(lambda: pub.get_subscription_count() >= 1 and node.count_publishers(names.CMD_VEL) >= 1,
                         30, "policy_node's topics")
        probe.spin_for(0.3)
        assert answers() == 0  # configured, not active: silent
        transition(Transition.TRANSITION_ACTIVATE)
        assert current() == State.PRIMARY_STATE_ACTIVE
        assert answers() == 1 and replies[-1].any()
        transition(Transition.TRANSITION_DEACTIVATE)
        probe.spin_until(lambda: not replies[-1].any(), 5, "the stop command")
        assert current() == State.PRIMARY_STATE_INACTIVE
        assert answers() == 0
        transition(Transition.TRANSITION_CLEANUP)
        assert current() == State.PRIMARY_STATE_UNCONFIGURED
        probe.spin_until(lambda: node.count_publishers(names.CMD_VEL) == 0, 10, "cmd_vel to be freed")
        transition(Transition.TRANSITION_CONFIGURE)  # and again, from scratch
        transition(Transition.TRANSITION_ACTIVATE)
        probe.spin_until(lambda: pub.get_subscription_count() >= 1, 30, "the new subscription")
        probe.spin_for(0.3)
        assert answers() == 1 and replies[-1].any()
        assert policy.stop() == 0, policy.log_text()[-3000:]
    log = policy.log_text()
    assert "configured: policy 'orca'" in log and "cleaned up" in log and "zero velocity sent" in log


def test_autostart_is_the_default_and_answers_at_once(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        policy = graph.start("policy_node", {"policy": "orca"})
        get = probe.node.create_client(GetState, "/policy_node/get_state")
        probe.spin_until(get.service_is_ready, 60, "get_state")
        assert probe.call(get, GetState.Request(), 60, "get_state").current_state.id == State.PRIMARY_STATE_ACTIVE
        assert policy.stop() == 0
