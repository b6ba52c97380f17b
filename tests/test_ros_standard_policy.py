"""policy_node with interface:=standard, as a robot's stack feeds it: odom, goal_pose and people from plain
geometry_msgs / nav_msgs publishers (a probe node of this process), body-frame commands back (REP-103)."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.ros import qos  # noqa: E402
from snce_nav.ros.standard import to_body  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402

LOCKSTEP = {"interface": "standard", "control_rate": 0.0, "stale_after": -1.0}


def _stamp(header, t: float, frame: str) -> None:
    header.stamp.sec, header.stamp.nanosec = int(t), int(round((t - int(t)) * 1e9))
    header.frame_id = frame


def odom_msg(t, x, y, yaw, vx=0.0, vy=0.0, frame="odom"):
    m = Odometry()
    _stamp(m.header, t, frame)
    m.child_frame_id = "base_link"
    m.pose.pose.position.x, m.pose.pose.position.y = float(x), float(y)
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    m.twist.twist.linear.x, m.twist.twist.linear.y = (float(v) for v in to_body(vx, vy, yaw))
    return m


def goal_msg(t, x, y, frame="odom"):
    m = PoseStamped()
    _stamp(m.header, t, frame)
    m.pose.position.x, m.pose.position.y = float(x), float(y)
    m.pose.orientation.w = 1.0
    return m


def people_msg(t, positions, frame="odom"):
    m = PoseArray()
    _stamp(m.header, t, frame)
    for x, y in positions:
        p = Pose()
        p.position.x, p.position.y = float(x), float(y)
        p.orientation.w = 1.0
        m.poses.append(p)
    return m


class Robot:
    """The probe's publishers of odom / goal_pose / people and its cmd_vel and diagnostics listeners."""

    def __init__(self, graph, probe, params, stamped=False):
        self.probe = probe
        self.proc = graph.start("policy_node", params)
        self.replies: list[np.ndarray] = []
        self.frames: list[str] = []
        self.diagnostics: list[DiagnosticArray] = []
        node = probe.node

        def on_cmd(m):
            t = m.twist if stamped else m
            self.frames.append(m.header.frame_id if stamped else "")
            self.replies.append(np.array([t.linear.x, t.linear.y, t.angular.z]))
        node.create_subscription(TwistStamped if stamped else Twist, "cmd_vel", on_cmd, qos.reliable(100))
        node.create_subscription(DiagnosticArray, "diagnostics", self.diagnostics.append, qos.reliable(10))
        self.odom = node.create_publisher(Odometry, "odom", qos.reliable(10))
        self.goal = node.create_publisher(PoseStamped, "goal_pose", qos.reliable(1))
        self.people = node.create_publisher(PoseArray, "people", qos.reliable(10))
        probe.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in (self.odom, self.goal, self.people)),
                         60, "policy_node's standard subscriptions")
        probe.spin_for(0.3)

    def step(self, t, odom, people, goal=None) -> np.ndarray:
        before = len(self.replies)
        if goal is not None:
            self.goal.publish(goal)
            self.probe.spin_for(0.05)
        self.people.publish(people)
        self.odom.publish(odom)
        self.probe.spin_until(lambda: len(self.replies) > before, 10, "a command")
        self.probe.spin_for(0.05)
        assert len(self.replies) == before + 1, "one command per odom + people of a stamp"
        return self.replies[-1]


def test_commands_are_body_frame_and_equal_the_in_process_decision(tmp_path):
    """Driving north (heading pi/2) to a goal straight ahead, bc-snce's command is forward (linear.x > 0),
    not the world-frame (0, v) it was before; with people, it equals the policy's own decision on the
    same state, turned into the body frame, to float precision."""
    config = SimConfig()
    sim = CrowdSim(config)
    obs = sim.reset([1000])
    policy = make_policy("bc-snce")
    policy.reset(config, 1)
    expected_world = policy.act(obs)[0]
    yaw = float(obs.robot_theta[0])
    with ros_graph(tmp_path) as (graph, probe):
        robot = Robot(graph, probe, {**LOCKSTEP, "policy": "bc-snce", "enable_stamped_cmd_vel": True},
                      stamped=True)
        x, y = obs.robot_pos[0]
        cmd = robot.step(0.0, odom_msg(0.0, x, y, yaw), people_msg(0.0, obs.human_pos[0]),
                         goal=goal_msg(0.0, *obs.robot_goal[0]))
        np.testing.assert_allclose(cmd[:2], to_body(*expected_world, yaw), atol=1e-9)
        assert robot.frames[-1] == "base_link" and cmd[2] == 0.0
        # nobody in view: straight ahead at v_pref, forward in the body frame
        cmd = robot.step(0.25, odom_msg(0.25, 0.0, -4.0, math.pi / 2), people_msg(0.25, []))
        np.testing.assert_allclose(cmd, [1.0, 0.0, 0.0], atol=1e-9)
        # the same with the robot turned to face east: the goal is to its left (+y in the body frame)
        cmd = robot.step(0.5, odom_msg(0.5, 0.0, -4.0, 0.0), people_msg(0.5, []))
        np.testing.assert_allclose(cmd, [0.0, 1.0, 0.0], atol=1e-9)


def test_bad_inputs_give_a_zero_command_and_a_warning_naming_topic_and_field(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        robot = Robot(graph, probe, {**LOCKSTEP, "policy": "bc-snce", "max_linear_speed": 0.5})
        good = robot.step(0.0, odom_msg(0.0, 0.0, -4.0, math.pi / 2), people_msg(0.0, [(3.0, 0.0)]),
                          goal=goal_msg(0.0, 0.0, 4.0))
        assert 0 < np.hypot(*good[:2]) <= 0.5 + 1e-9  # max_linear_speed bounds it
        nan = odom_msg(0.25, 0.0, -4.0, math.pi / 2)
        nan.pose.pose.position.x = float("nan")
        before = len(robot.replies)
        robot.people.publish(people_msg(0.25, [(3.0, 0.0)]))
        robot.odom.publish(nan)  # refused: no decision on it; the last good odom ages past input_timeout
        probe.spin_until(lambda: len(robot.replies) > before, 5, "the zero command of stale odom")
        assert robot.replies[-1].tolist() == [0.0, 0.0, 0.0] and len(robot.replies) == before + 1
        # people in another frame: refused, so no decision on this odom; the robot stays stopped
        before = len(robot.replies)
        robot.people.publish(people_msg(0.5, [(3.0, 0.0)], frame="map"))
        robot.odom.publish(odom_msg(0.5, 0.0, -4.0, math.pi / 2))
        probe.spin_for(0.7)
        assert all(r.tolist() == [0.0, 0.0, 0.0] for r in robot.replies[before:])
        # at the goal: zero
        cmd = robot.step(0.75, odom_msg(0.75, 0.0, 3.9, math.pi / 2), people_msg(0.75, []))
        assert cmd.tolist() == [0.0, 0.0, 0.0]
        probe.spin_until(lambda: robot.diagnostics, 5, "diagnostics")
        log = robot.proc.log_text()
        assert "odom: position is not finite" in log
        assert "people: frame_id 'map' is not global_frame 'odom'" in log
        assert robot.proc.alive()
        values = {kv.key: kv.value for kv in robot.diagnostics[-1].status[0].values}
        assert {"odom_age_s", "people_age_s", "goal_distance_m", "zero_reason", "people_in_view"} <= set(values)


def test_realtime_commands_flow_at_the_control_rate_and_stop_when_inputs_cease(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        robot = Robot(graph, probe, {"interface": "standard", "control_rate": 10.0, "policy": "orca",
                                     "stale_after": -1.0})
        robot.goal.publish(goal_msg(0.0, 0.0, 4.0))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:  # a 20 Hz odom / people stream for 1 s
            t = time.monotonic() - t0
            robot.odom.publish(odom_msg(t, 0.0, -4.0, math.pi / 2))
            robot.people.publish(people_msg(t, [(2.0, 2.0)]))
            probe.spin_for(0.05)
        moving = [r for r in robot.replies if np.hypot(*r[:2]) > 0.1]
        assert len(moving) >= 5  # about 10 Hz
        probe.spin_for(1.0)  # inputs stop: the commands drop to zero
        assert robot.replies[-1].tolist() == [0.0, 0.0, 0.0]


def test_a_privileged_policy_is_refused_with_one_line(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        proc = graph.start("policy_node", {**LOCKSTEP, "policy": "sarl"})
        deadline = time.monotonic() + 60
        while proc.alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not proc.alive() and proc.proc.returncode == 2
        assert "only the simulator knows; use a deployable policy" in proc.log_text()


@pytest.mark.parametrize("name", ["bc-snce", "orca"])
def test_closed_loop_through_standard_messages_equals_in_process(name):
    """sim_node and policy_node speaking only odom, goal_pose, people and body-frame cmd_vel (lockstep):
    every episode ends as in process, at the same step; the conversions lose nothing that matters."""
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.ros.backend import evaluate_ros
    from snce_nav.sim.config import phase_seeds

    config = SimConfig()
    seeds = phase_seeds("test", 6)
    records, stats = evaluate_ros(name, config, seeds, interface="standard")
    expected = run_episodes(make_policy(name), config, seeds, phase="test", progress=False)
    assert [(r.seed, r.outcome, r.steps) for r in records] == [(r.seed, r.outcome, r.steps) for r in expected]
    for got, want in zip(records, expected):
        np.testing.assert_allclose(got.robot_path, want.robot_path, atol=1e-5)
    assert stats.policy.get("decisions", 0) >= sum(r.steps for r in records)


def test_a_nav2_plan_steers_the_goal_along_it(tmp_path):
    """With a plan (nav_msgs/Path) the policy's goal is the plan's point plan_lookahead metres ahead: a plan
    that first goes east makes the robot (facing north, nobody around) drive east, i.e. to its right."""
    with ros_graph(tmp_path) as (graph, probe):
        robot = Robot(graph, probe, {**LOCKSTEP, "policy": "bc-snce", "plan_lookahead": 2.0})
        plan_pub = probe.node.create_publisher(Path, "plan", qos.reliable(1))
        probe.spin_until(lambda: plan_pub.get_subscription_count() >= 1, 30, "the plan subscription")
        robot.goal.publish(goal_msg(0.0, 0.0, 4.0))
        probe.spin_for(0.1)
        plan = Path()
        _stamp(plan.header, 0.0, "odom")
        for x, y in [(0.0, -4.0), (3.0, -4.0), (3.0, 4.0), (0.0, 4.0)]:
            pose = PoseStamped()
            _stamp(pose.header, 0.0, "odom")
            pose.pose.position.x, pose.pose.position.y = x, y
            plan.poses.append(pose)
        plan_pub.publish(plan)
        probe.spin_for(0.2)
        cmd = robot.step(0.0, odom_msg(0.0, 0.0, -4.0, math.pi / 2), people_msg(0.0, []))
        np.testing.assert_allclose(cmd, [0.0, -1.0, 0.0], atol=1e-9)  # east = the robot's right


FOREIGN = r"""
import math, sys, time
import rclpy
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
assert not any(m.startswith("snce_nav") for m in sys.modules)
rclpy.init()
node = rclpy.create_node("foreign_robot")
q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
odom, goal, people = (node.create_publisher(Odometry, "odom", q), node.create_publisher(PoseStamped, "goal_pose", q),
                      node.create_publisher(PoseArray, "people", q))
got = []
node.create_subscription(Twist, "cmd_vel", lambda m: got.append((m.linear.x, m.linear.y, m.angular.z)), q)
def spin(s):
    end = time.monotonic() + s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
while odom.get_subscription_count() < 1 or people.get_subscription_count() < 1 or goal.get_subscription_count() < 1:
    spin(0.05)
spin(0.3)
def send(t, x, pos, frame="odom", nan=False):
    g = PoseStamped(); g.header.frame_id = "odom"; g.pose.position.y = 4.0; g.pose.orientation.w = 1.0
    goal.publish(g)
    p = PoseArray(); p.header.frame_id = frame; p.header.stamp.sec = t
    for px, py in pos:
        pose = Pose(); pose.position.x, pose.position.y = px, py; pose.orientation.w = 1.0; p.poses.append(pose)
    people.publish(p)
    o = Odometry(); o.header.frame_id = "odom"; o.header.stamp.sec = t; o.child_frame_id = "base_link"
    o.pose.pose.position.x, o.pose.pose.position.y = (float("nan") if nan else x), -4.0
    o.pose.pose.orientation.z, o.pose.pose.orientation.w = math.sin(math.pi / 4), math.cos(math.pi / 4)
    odom.publish(o)
    spin(0.4)
send(1, 0.0, [(2.0, 0.0)])
send(2, 0.0, [(2.0, 0.0)], nan=True)
send(3, 0.0, [(float("inf"), 0.0)])
send(4, 0.0, [(2.0, 0.0)], frame="base_link")
spin(0.7)
print("COMMANDS", got)
"""


def test_a_foreign_robot_stack_gets_commands_and_its_bad_messages_zero(tmp_path):
    """A process that imports rclpy and the standard messages only (no snce_nav) plays the robot: a good
    state gets a forward command; NaN odom, an infinite person and people in the wrong frame give warnings
    naming topic and field/frame, the command drops to zero, the node lives."""
    import subprocess
    import sys

    with ros_graph(tmp_path) as (graph, probe):
        proc = graph.start("policy_node", {**LOCKSTEP, "policy": "bc-snce"})
        script = tmp_path / "foreign.py"
        script.write_text(FOREIGN)
        out = subprocess.run([sys.executable, str(script)], env=graph.env, capture_output=True, text=True, timeout=90)
        assert out.returncode == 0, out.stderr[-2000:]
        commands = eval(out.stdout.split("COMMANDS", 1)[1].strip())
        assert any(c[0] > 0.3 and c[2] == 0.0 for c in commands)  # forward: it faces the goal
        assert commands[-1] == (0.0, 0.0, 0.0)
        log = proc.log_text()
        assert "odom: position is not finite" in log and "people: position is not finite" in log
        assert "people: frame_id 'base_link' is not global_frame 'odom'" in log
        assert proc.alive()
