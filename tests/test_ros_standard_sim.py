"""sim_node with interface:=standard, driven as a robot stack would drive it: odom, goal_pose and people
(PoseArray) in, body-frame (REP-103) cmd_vel out, through plain rclpy subscriptions and publishers of a probe
node with its own context (standard message types and literal topic names only; no snce_nav code drives it).
crowd/state is read alongside as the ground truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from snce_nav_msgs.msg import CrowdState  # noqa: E402
from snce_nav_msgs.srv import ResetEpisode  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402

STANDARD = {"interface": "standard", "reply_timeout": 5.0, "abort_after": 60.0}
DT_NS = 250_000_000  # the default dt
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def ns(stamp) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


def yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def xy(point) -> tuple[float, float]:
    return point.x, point.y


class Driver:
    """The robot stack's side: odom / people / goal_pose / crowd/state listeners (by stamp) and cmd_vel."""

    def __init__(self, probe, proc, stamped: bool = False) -> None:
        self.probe, self.proc, self.stamped = probe, proc, stamped
        self.odom: dict[int, Odometry] = {}
        self.people: dict[int, PoseArray] = {}
        self.states: dict[int, CrowdState] = {}
        self.goals: list[PoseStamped] = []
        node = probe.node
        node.create_subscription(Odometry, "odom", lambda m: self.odom.setdefault(ns(m.header.stamp), m), RELIABLE)
        node.create_subscription(PoseArray, "people", lambda m: self.people.setdefault(ns(m.header.stamp), m),
                                 RELIABLE)
        node.create_subscription(CrowdState, "crowd/state", lambda m: self.states.setdefault(ns(m.header.stamp), m),
                                 RELIABLE)
        node.create_subscription(PoseStamped, "goal_pose", self.goals.append, LATCHED)
        self.cmd = node.create_publisher(TwistStamped if stamped else Twist, "cmd_vel", RELIABLE)

    def complete(self, stamp: int) -> bool:
        return stamp in self.states and stamp in self.odom and stamp in self.people

    def wait(self, stamp: int, what: str) -> None:
        self.probe.spin_until(lambda: self.complete(stamp), 60, what, processes=[self.proc])

    def send(self, lx: float = 0.0, ly: float = 0.0, az: float = 0.0, stamp: int | None = None) -> None:
        msg = TwistStamped() if self.stamped else Twist()
        twist = msg.twist if self.stamped else msg
        if self.stamped:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
            msg.header.frame_id = "base_link"
        twist.linear.x, twist.linear.y, twist.angular.z = float(lx), float(ly), float(az)
        self.cmd.publish(msg)

    def step(self, lx: float = 0.0, ly: float = 0.0, az: float = 0.0) -> int:
        """Answer the newest state (lockstep) and wait for the next one; its stamp."""
        now = max(self.states)
        self.send(lx, ly, az, stamp=now)
        self.wait(now + DT_NS, f"the state after {now}")
        return now + DT_NS

    def log_has(self, text: str) -> None:
        self.probe.spin_until(lambda: text in self.proc.log_text(), 10, f"{text!r} in sim_node's log")


def body_twist(odom: Odometry) -> tuple[float, float, float]:
    t = odom.twist.twist
    return t.linear.x, t.linear.y, t.angular.z


def humans(state: CrowdState) -> list[tuple[float, float]]:
    return [xy(h.position) for h in state.humans]


def test_holonomic_lockstep_frames_body_commands_people_and_bad_commands(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        proc = graph.start("sim_node", STANDARD)
        d = Driver(probe, proc)
        d.wait(0, "state 0 with its odom and people")
        probe.spin_until(lambda: d.goals, 10, "goal_pose")
        odom, state = d.odom[0], d.states[0]
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
        assert d.people[0].header.frame_id == "odom" and d.goals[-1].header.frame_id == "odom"
        assert state.header.frame_id == "map"  # the ground truth keeps the simulator's frame
        assert xy(odom.pose.pose.position) == xy(state.robot.position) == (0.0, -4.0)
        assert xy(d.goals[-1].pose.position) == xy(state.robot.goal) == (0.0, 4.0)
        assert math.isclose(yaw(odom.pose.pose.orientation), math.pi / 2)  # facing the goal

        forward = d.step(lx=1.0)  # body x = the heading: north at pi/2
        np.testing.assert_allclose(xy(d.states[forward].robot.velocity), (0.0, 1.0), atol=1e-12)
        np.testing.assert_allclose(body_twist(d.odom[forward]), (1.0, 0.0, 0.0), atol=1e-12)
        left = d.step(ly=0.5)  # body y = left of north: west
        np.testing.assert_allclose(xy(d.states[left].robot.velocity), (-0.5, 0.0), atol=1e-12)
        np.testing.assert_allclose(body_twist(d.odom[left]), (0.0, 0.5, 0.0), atol=1e-12)
        assert math.isclose(yaw(d.odom[left].pose.pose.orientation), math.pi / 2)  # a holonomic robot never turns

        fast = d.step(lx=3.0)  # v_pref is 1 m/s
        np.testing.assert_allclose(body_twist(d.odom[fast]), (1.0, 0.0, 0.0), atol=1e-12)
        d.log_has("faster than the robot's v_pref")

        d.send(ly=float("nan"), stamp=fast)  # ignored: the state stays unanswered
        d.log_has("non-finite linear.y")
        probe.spin_for(0.5)
        assert max(d.states) == fast and proc.alive()
        moved = d.step(lx=0.5)
        np.testing.assert_allclose(body_twist(d.odom[moved]), (0.5, 0.0, 0.0), atol=1e-12)

        # people: exactly crowd/state's humans (no sensor effects by default), oriented along their velocity
        for stamp in range(0, moved + 1, DT_NS):
            people, state = d.people[stamp], d.states[stamp]
            assert [xy(p.position) for p in people.poses] == humans(state)
            for pose, h in zip(people.poses, state.humans):
                if h.velocity.x or h.velocity.y:
                    assert math.isclose(yaw(pose.orientation), math.atan2(h.velocity.y, h.velocity.x),
                                        abs_tol=1e-12)
                else:
                    assert (pose.orientation.z, pose.orientation.w) == (0.0, 1.0)
        assert any(h.velocity.x or h.velocity.y for h in d.states[moved].humans)
        assert graph.exited() == []


def test_unicycle_stamped_commands_turn_and_a_huge_turn_rate_is_clipped(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        proc = graph.start("sim_node", {**STANDARD, "kinematics": "unicycle", "enable_stamped_cmd_vel": True})
        d = Driver(probe, proc, stamped=True)
        d.wait(0, "state 0")
        d.send(lx=0.5, stamp=123)  # not this state's stamp: no reply to it
        probe.spin_for(0.5)
        assert max(d.states) == 0

        turned = d.step(lx=0.5, az=1e6)  # clipped to rotation_limit / dt = (pi/4) / 0.25 s
        d.log_has("clipped to it")
        odom, state = d.odom[turned], d.states[turned]
        heading = math.pi / 2 + math.pi / 4
        assert math.isclose(state.robot.theta, heading) and math.isclose(yaw(odom.pose.pose.orientation), heading)
        np.testing.assert_allclose(body_twist(odom), (0.5, 0.0, math.pi), atol=1e-12)
        np.testing.assert_allclose(xy(state.robot.velocity), (0.5 * math.cos(heading), 0.5 * math.sin(heading)),
                                   atol=1e-12)

        straight = d.step(lx=0.25, ly=3.0)  # a unicycle ignores linear.y
        np.testing.assert_allclose(body_twist(d.odom[straight]), (0.25, 0.0, 0.0), atol=1e-12)
        assert math.isclose(d.states[straight].robot.theta, heading)
        assert graph.exited() == []


def test_dropout_and_noise_change_only_people_and_repeat_with_the_seed(tmp_path):
    steps, noise = 8, 0.05
    with ros_graph(tmp_path) as (graph, probe):
        proc = graph.start("sim_node", {**STANDARD, "people_dropout": 0.5, "people_noise": noise, "people_seed": 7})
        d = Driver(probe, proc)
        reset = probe.node.create_client(ResetEpisode, "crowd/reset")
        d.wait(0, "state 0")
        first = [0] + [d.step() for _ in range(steps)]
        assert probe.call(reset, ResetEpisode.Request(phase="test", seed=1000), 30, "a reset").success
        d.send()  # the reply to the last state lets the reset go ahead (it steps nothing)
        start = first[-1] + DT_NS
        d.wait(start, "the second episode's state 0")
        second = [start] + [d.step() for _ in range(steps)]

    sim = CrowdSim(SimConfig())  # the simulation is the one without any sensor effects
    sim.reset([1000])
    published = 0
    for k, stamp in enumerate(first):
        if k:
            sim.step(np.zeros((1, 2)))
        state, people = d.states[stamp], d.people[stamp]
        assert humans(state) == [tuple(p) for p in sim.human_pos[0].tolist()]
        truth = np.array(humans(state))
        for pose in people.poses:
            err = np.hypot(*(truth - xy(pose.position)).T).min()
            assert 0 < err < 6 * noise  # noisy, near a true human
        published += len(people.poses)
        again = d.people[second[k]]  # the same episode seed: the same draws
        assert [xy(p.position) for p in again.poses] == [xy(p.position) for p in people.poses]
        assert humans(d.states[second[k]]) == humans(state)
    assert 0 < published < 0.8 * len(first) * len(truth)  # dropout 0.5: some left out


def test_realtime_body_commands_and_people_range(tmp_path):
    radius = 4.0
    with ros_graph(tmp_path) as (graph, probe):
        proc = graph.start("sim_node", {"interface": "standard", "mode": "realtime", "dt": 0.1,
                                        "wait_for_policy": False, "people_range": radius})
        d = Driver(probe, proc)
        probe.spin_until(lambda: sum(map(d.complete, d.states)) >= 10, 60, "10 realtime states",
                         processes=[proc])
        for _ in range(200):  # until the command shows (DDS may hold the first samples back)
            d.send(lx=1.0)
            probe.spin_for(0.02)
            newest = max(s for s in d.states if d.complete(s))
            if np.allclose(xy(d.states[newest].robot.velocity), (0.0, 1.0), atol=1e-12):
                break
        np.testing.assert_allclose(xy(d.states[newest].robot.velocity), (0.0, 1.0), atol=1e-12)
        np.testing.assert_allclose(body_twist(d.odom[newest]), (1.0, 0.0, 0.0), atol=1e-12)
        seen = beyond = 0
        for stamp in (s for s in d.states if d.complete(s)):
            state, people = d.states[stamp], d.people[stamp]
            robot = np.array(xy(state.robot.position))
            near = [h for h in humans(state) if math.hypot(*(np.array(h) - robot)) <= radius]
            assert [xy(p.position) for p in people.poses] == near  # nobody beyond the range, everyone within
            seen += len(near)
            beyond += len(state.humans) - len(near)
        assert seen and beyond  # the range did cut
        assert graph.exited() == []


def test_standard_interface_needs_odom(tmp_path):
    with ros_graph(tmp_path) as (graph, _):
        proc = graph.start("sim_node", {"interface": "standard", "publish_odom": False})
        assert proc.proc.wait(timeout=60) == 2
        assert "'publish_odom': must be true with interface standard" in proc.log_text()
