"""policy_node's standard robot interface (``interface:=standard``): the rclpy side of
``snce_nav.ros.standard.StandardController``.

Subscribes ``odom`` (nav_msgs/Odometry), ``goal_pose`` (geometry_msgs/PoseStamped), ``plan`` (nav_msgs/Path,
optional) and ``people`` (geometry_msgs/PoseArray, or people_msgs/People with ``people_type:=people`` where
that package is installed); publishes ``cmd_vel`` (TwistStamped in ``base_frame``, or Twist) at
``control_rate`` Hz, or once per odom message with ``control_rate:=0`` (lockstep against sim_node: the
command answers the odom and people of one stamp, and carries that stamp), and ``diagnostics``
(diagnostic_msgs/DiagnosticArray, 1 Hz: input ages, goal distance, people in view, decision latency, the
reason for a zero command). Odom and people are subscribed best effort (so both reliable and best-effort
publishers match), goal_pose and plan reliable.
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from snce_nav.ros import names, qos
from snce_nav.ros.errors import ParameterError
from snce_nav.ros.policy_guard import SPEED_TOLERANCE
from snce_nav.ros.standard import CommandLimiter, StandardController, StandardSettings, action_to_body, yaw_of
from snce_nav.sim.config import Kinematics

PLAN = "plan"
PEOPLE = "people"
DIAGNOSTICS = "diagnostics"


def _stamp_s(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _stamp_ns(header) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


class StandardIO:
    """The topics, timers and decisions of the standard interface for one PolicyNode (``node``)."""

    def __init__(self, node) -> None:
        self.node = node
        p, config = node.p, node.config
        if getattr(node.policy, "privileged", False):
            raise ParameterError(f"parameter 'policy': '{p['policy']}' reads the humans' next velocities, which "
                                 "only the simulator knows; use a deployable policy (e.g. sarl-cv) with "
                                 "interface standard")
        self.controller = StandardController(config, StandardSettings.from_parameters(p))
        unicycle = config.kinematics is Kinematics.UNICYCLE
        # the default bound is the robot's v_pref with the tolerance the crowd_state path allows (a policy's
        # float rounding past v_pref is not a command to cut); a bound given is exact
        self.limiter = CommandLimiter(
            max_linear=p["max_linear_speed"] or config.robot_v_pref * (1 + SPEED_TOLERANCE),
            max_angular=p["max_angular_speed"] or (config.rotation_limit / config.dt if unicycle else 0.0),
            max_linear_accel=p["max_linear_accel"], max_angular_accel=p["max_angular_accel"])
        self.period = 1.0 / p["control_rate"] if p["control_rate"] > 0 else 0.0
        sensor = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.COMMAND_DEPTH,
                            reliability=ReliabilityPolicy.BEST_EFFORT)
        people_type = PoseArray
        if p["people_type"] == "people":
            try:
                from people_msgs.msg import People
            except ImportError:
                raise ParameterError("parameter 'people_type': people needs the people_msgs package, which is "
                                     "not installed here; use pose_array") from None
            people_type = People
        self.subs = [
            node.create_subscription(Odometry, names.ODOM, self.on_odom, sensor),
            node.create_subscription(PoseStamped, names.GOAL_POSE, self.on_goal, qos.reliable(1)),
            node.create_subscription(Path, PLAN, self.on_plan, qos.reliable(1)),
            node.create_subscription(people_type, PEOPLE, self.on_people, sensor),
        ]
        self.pub_diag = node.create_publisher(DiagnosticArray, DIAGNOSTICS, qos.reliable(qos.COMMAND_DEPTH))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timers = [node.create_timer(1.0, self.publish_diagnostics, clock=steady)]
        if self.period:
            self.timers.append(node.create_timer(self.period, self.on_control, clock=steady))
        else:  # lockstep: commands answer the inputs, and stale inputs still stop the robot once
            self.timers.append(node.create_timer(p["input_timeout"] / 2, self.on_watch, clock=steady))
        self.odom_ns: int | None = None  # stamps of the last accepted odom and people (lockstep pairs them)
        self.people_ns: int | None = None
        self.answered: int | None = None  # lockstep: the stamp last answered
        # lockstep: once goal_pose has come more than once with the same stamp, its sender (sim_node) repeats
        # it with every state, and a decision waits for the goal of its state as well
        self.goal_fresh = False
        self.goal_every_step = False
        self._goal_stamp: float | None = None
        self.stopped = False
        self.commands = 0
        self.zero_commands = 0
        self.clamped = 0

    def close(self) -> None:
        for s in self.subs:
            self.node.destroy_subscription(s)
        for t in self.timers:
            self.node.destroy_timer(t)
        self.node.destroy_publisher(self.pub_diag)
        self.subs, self.timers = [], []

    # ------------------------------------------------------------------------ inputs
    def refused(self, topic: str, why: str | None) -> None:
        if why is not None:  # throttled per topic and kind of problem (its first words: "odom: position is")
            self.node.warn(" ".join(why.split()[:3]), f"{why}; input ignored (zero command until a valid one comes)")

    def on_odom(self, msg: Odometry) -> None:
        q, t = msg.pose.pose.orientation, msg.twist.twist.linear
        why = self.controller.on_odom(
            _stamp_s(msg.header), msg.header.frame_id, msg.pose.pose.position.x, msg.pose.pose.position.y,
            yaw_of(q.x, q.y, q.z, q.w), t.x, t.y, time.monotonic())
        self.refused("odom", why)
        if why is None:
            self.odom_ns = _stamp_ns(msg.header)
            self.try_lockstep()

    def on_goal(self, msg: PoseStamped) -> None:
        why = self.controller.on_goal(_stamp_s(msg.header), msg.header.frame_id, msg.pose.position.x,
                                      msg.pose.position.y, time.monotonic())
        self.refused("goal_pose", why)
        if why is None:
            stamp = _stamp_s(msg.header)
            self.goal_every_step = self.goal_every_step or stamp == self._goal_stamp
            self._goal_stamp = stamp
            self.goal_fresh = True
            self.try_lockstep()

    def on_plan(self, msg: Path) -> None:
        points = np.array([[ps.pose.position.x, ps.pose.position.y] for ps in msg.poses]).reshape(-1, 2)
        self.refused("plan", self.controller.on_plan(msg.header.frame_id, points, time.monotonic()))

    def on_people(self, msg) -> None:
        if isinstance(msg, PoseArray):
            pos = np.array([[q.position.x, q.position.y] for q in msg.poses]).reshape(-1, 2)
            vel = None
        else:  # people_msgs/People
            pos = np.array([[q.position.x, q.position.y] for q in msg.people]).reshape(-1, 2)
            vel = np.array([[q.velocity.x, q.velocity.y] for q in msg.people]).reshape(-1, 2)
        why = self.controller.on_people(_stamp_s(msg.header), msg.header.frame_id, pos, vel, time.monotonic())
        self.refused("people", why)
        if why is None:
            self.people_ns = _stamp_ns(msg.header)
            self.try_lockstep()

    # ------------------------------------------------------------------------ commands
    def try_lockstep(self) -> None:
        """control_rate 0: answer once the odom and the people of one stamp are both in."""
        c = self.controller
        if self.period or not self.node.active or c.odom is None or c.people_in is None:
            return
        stamp = self.odom_ns
        if stamp is None or stamp != self.people_ns or stamp == self.answered:
            return
        if c.goal is None or (self.goal_every_step and not self.goal_fresh):
            return  # no goal yet, or (sim_node sends the goal with every state) not this state's yet
        self.answered = stamp
        self.goal_fresh = False
        self.command(stamp)

    def on_control(self) -> None:
        if self.node.active:
            self.command(None)

    def on_watch(self) -> None:
        if self.node.active and not self.stopped and self.controller.zero_reason(time.monotonic()):
            self.command(None)

    def command(self, stamp_ns: int | None) -> None:
        """One decision on the latest inputs, published; zero (with the reason logged) when they do not allow
        one, or when the policy fails."""
        node, c = self.node, self.controller
        t0 = time.perf_counter()
        now = time.monotonic()
        c.reason = c.zero_reason(now)
        twist = np.zeros(3)
        if c.reason is None:
            try:
                if c.new_episode:
                    node.policy.reset(node.config, 1)
                    self.limiter.reset()
                    c.new_episode = False
                action = np.asarray(node.policy.act(c.observation()), dtype=np.float64).reshape(-1)[:2]
                if not np.isfinite(action).all():
                    raise ValueError(f"policy '{node.p['policy']}' returned {action.tolist()}")
                twist = np.array(action_to_body(action, node.config.kinematics, c.robot[2], node.config.dt))
                twist, cut = self.limiter.limit(twist, self.period or node.config.dt)
                if cut:
                    self.clamped += 1
                    node.warn("clamped", f"command {action.tolist()} bounded to max speeds/accelerations")
            except Exception as err:  # the guards: a failing policy answers zero, never a crash
                c.reason = f"policy failed: {err}"
                twist = np.zeros(3)
        if c.reason is not None:
            self.zero_commands += 1
            if c.reason not in ("goal reached",):
                node.warn("zero", f"zero command: {c.reason}")
        self.stopped = c.reason is not None
        node.publish_body(twist, stamp_ns)
        self.commands += 1
        if c.reason is None:
            node.latency.add(time.perf_counter() - t0)
            node.decisions += 1

    def publish_diagnostics(self) -> None:
        now = time.monotonic()
        status = DiagnosticStatus()
        status.name = f"{self.node.get_name()}: {self.node.p['policy']}"
        status.hardware_id = self.node.p["base_frame"]
        reason = self.controller.zero_reason(now) if self.node.active else "inactive"
        status.level = DiagnosticStatus.OK if reason is None else DiagnosticStatus.WARN
        status.message = "driving" if reason is None else f"zero command: {reason}"
        values = self.controller.status(now)
        for key, value in self.node.latency.summary_ms().items():  # decision latency p50 / p99 (ms)
            if isinstance(value, (int, float)) and math.isfinite(value):
                values[key] = f"{value:.3f}"
        values.update(commands=str(self.commands), zero_commands=str(self.zero_commands), clamped=str(self.clamped))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.status = [status]
        self.pub_diag.publish(msg)
