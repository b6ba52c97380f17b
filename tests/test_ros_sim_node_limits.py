"""sim_node as a process: commands beyond the robot's v_pref are clamped, non-finite ones step nothing, and
the scene goes out as markers."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import Twist  # noqa: E402
from snce_nav_msgs.msg import CrowdState  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402


def twist(x: float, y: float = 0.0) -> Twist:
    msg = Twist()
    msg.linear.x, msg.linear.y = x, y
    return msg


def test_sim_node_clamps_fast_commands_ignores_non_finite_ones_and_publishes_markers(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        states, markers = [], []
        probe.node.create_subscription(CrowdState, names.CROWD_STATE,
                                       lambda d: states.append(cdr.decode_crowd_state(d)), qos.reliable(1000), raw=True)
        probe.node.create_subscription(MarkerArray, names.MARKERS, markers.append, qos.reliable(10))
        cmd = probe.node.create_publisher(Twist, names.CMD_VEL, qos.reliable(10))
        # the probe is the policy: it subscribes crowd/state and publishes cmd_vel
        graph.start("sim_node", {"reply_timeout": 5.0, "abort_after": 60.0, "markers_rate": 50.0})
        probe.spin_until(lambda: len(states) >= 1, 60, "state 0")
        start = states[0]
        v_pref, dt = start.robot_v_pref, 0.25

        cmd.publish(twist(1e6, 1e6))  # 1.4e6 m/s: scaled down to v_pref, same direction
        probe.spin_until(lambda: any(s.step == 1 for s in states), 30, "state 1")
        first = next(s for s in states if s.step == 1)
        assert math.isclose(float(np.hypot(*first.robot_vel)), v_pref, rel_tol=1e-12)
        np.testing.assert_allclose(first.robot_vel, [v_pref / math.sqrt(2)] * 2, rtol=1e-12)
        assert float(np.hypot(*(first.robot_pos - start.robot_pos))) <= v_pref * dt * (1 + 1e-12)

        cmd.publish(twist(float("nan"), 0.0))  # ignored: state 1 stays pending
        cmd.publish(twist(float("inf"), 0.0))
        probe.spin_for(1.0)
        assert max(s.step for s in states) == 1
        cmd.publish(twist(0.5, 0.0))  # a good reply steps it
        probe.spin_until(lambda: any(s.step == 2 for s in states), 30, "state 2")
        second = next(s for s in states if s.step == 2)
        np.testing.assert_array_equal(second.robot_vel, [0.5, 0.0])

        probe.spin_until(lambda: len(markers) >= 1, 30, "a MarkerArray on crowd/markers")
        robots = [m for array in markers for m in array.markers if m.ns == "robot"]
        assert robots and robots[0].header.frame_id == "map"
        shown = {(m.pose.position.x, m.pose.position.y) for m in robots}
        assert shown <= {tuple(s.robot_pos) for s in states}  # each shows a state that was published
        assert graph.exited() == []
