"""The fast CDR codecs of the lockstep path agree with rmw's own serialization (rclpy.serialization)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import Twist, TwistStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from snce_nav_msgs.msg import AgentState, CrowdState  # noqa: E402

from snce_nav.ros import cdr  # noqa: E402
from snce_nav.ros.errors import MalformedMessageError  # noqa: E402

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _fill(agent: AgentState, ident: int, v: list[float]) -> None:
    agent.id = ident
    agent.position.x, agent.position.y, agent.position.z = v[0:3]
    agent.velocity.x, agent.velocity.y, agent.velocity.z = v[3:6]
    agent.radius, agent.v_pref, agent.theta = v[6:9]
    agent.goal.x, agent.goal.y, agent.goal.z = v[9:12]


def _message(frame: str, n: int, values: np.ndarray, seed: int, stamp_ns: int) -> CrowdState:
    msg = CrowdState()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.episode_id, msg.step, msg.seed = 7, 12, seed
    _fill(msg.robot, 0, values[0].tolist())
    msg.humans = [AgentState() for _ in range(n)]
    for i, h in enumerate(msg.humans):
        _fill(h, i + 1, values[i + 1].tolist())
    return msg


@settings(max_examples=40, deadline=None)
@given(frame=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/", max_size=11), n=st.integers(0, 9),
       seed=st.integers(-(2**63), 2**63 - 1), stamp=st.integers(0, 2**31 * 10**9 - 1),
       values=st.lists(finite, min_size=120, max_size=120))
def test_crowd_state_codec_matches_rmw_both_ways(frame, n, seed, stamp, values):
    table = np.array(values).reshape(10, 12)
    msg = _message(frame, n, table, seed, stamp)
    rmw_bytes = serialize_message(msg)
    decoded = cdr.decode_crowd_state(rmw_bytes)
    assert (decoded.frame_id, decoded.seed, decoded.step, decoded.episode_id, decoded.stamp_ns) == (frame, seed, 12, 7, stamp)
    np.testing.assert_array_equal(decoded.robot, table[0])
    np.testing.assert_array_equal(decoded.humans, table[1:n + 1].reshape(n, 12))
    np.testing.assert_array_equal(decoded.human_ids, np.arange(1, n + 1))
    ours = cdr.encode_crowd_state(decoded)
    assert len(ours) == len(rmw_bytes)  # same layout; padding bytes may differ (rmw leaves them unset)
    assert deserialize_message(ours, CrowdState) == msg


@settings(max_examples=30, deadline=None)
@given(lx=finite, ly=finite, az=finite, stamp=st.integers(0, 2**31 * 10**9 - 1), frame=st.sampled_from(["", "map", "odom"]))
def test_twist_codecs_match_rmw(lx, ly, az, stamp, frame):
    t = Twist()
    t.linear.x, t.linear.y, t.angular.z = lx, ly, az
    assert deserialize_message(cdr.encode_twist(lx, ly, az), Twist) == t
    np.testing.assert_array_equal(cdr.decode_twist(serialize_message(t)), [lx, ly, 0, 0, 0, az])
    ts = TwistStamped(twist=t)
    ts.header.frame_id = frame
    ts.header.stamp.sec, ts.header.stamp.nanosec = divmod(stamp, 10**9)
    assert deserialize_message(cdr.encode_twist_stamped(stamp, frame, lx, ly, az), TwistStamped) == ts
    got_stamp, got_frame, got = cdr.decode_twist_stamped(serialize_message(ts))
    assert (got_stamp, got_frame) == (stamp, frame)
    np.testing.assert_array_equal(got, [lx, ly, 0, 0, 0, az])


@pytest.mark.parametrize("bad", [b"", b"\x00\x01", b"\x00\x00\x00\x00" + bytes(200), b"\x00\x01\x00\x00" + bytes(20),
                                 b"\x00\x01\x00\x00" + bytes(8) + (10**6).to_bytes(4, "little") + bytes(100)])
def test_malformed_crowd_state_raises_a_clear_error(bad):
    with pytest.raises(MalformedMessageError, match="CrowdState"):
        cdr.decode_crowd_state(bad)


def test_truncated_crowd_state_raises():
    msg = _message("map", 5, np.ones((10, 12)), 3, 0)
    data = serialize_message(msg)
    with pytest.raises(MalformedMessageError, match="bytes"):
        cdr.decode_crowd_state(data[:-10])
    with pytest.raises(MalformedMessageError, match="Twist"):
        cdr.decode_twist(b"\x00\x01\x00\x00" + bytes(7))


def test_odometry_and_clock_codecs_match_rmw():
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock

    odom = deserialize_message(cdr.encode_odometry(12_250_000_000, "map", "base_link", (1.0, -2.0, 0.0),
                                                   (0.0, 0.0, 0.6, 0.8), (0.5, -0.25, 0.0), (0.0, 0.0, 0.1)), Odometry)
    assert (odom.header.stamp.sec, odom.header.stamp.nanosec, odom.header.frame_id, odom.child_frame_id) == \
           (12, 250_000_000, "map", "base_link")
    p, q, v = odom.pose.pose.position, odom.pose.pose.orientation, odom.twist.twist
    assert (p.x, p.y, q.z, q.w, v.linear.x, v.linear.y, v.angular.z) == (1.0, -2.0, 0.6, 0.8, 0.5, -0.25, 0.1)
    assert not odom.pose.covariance.any() and not odom.twist.covariance.any()
    clock = deserialize_message(cdr.encode_clock(3_000_000_007), Clock)
    assert (clock.clock.sec, clock.clock.nanosec) == (3, 7)
