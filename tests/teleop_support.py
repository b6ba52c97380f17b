"""A teleoperated sim_node run for the demonstration tests: sim_node in realtime mode with the standard interface,
driven by a scripted "person" (a probe timer that publishes body-frame Twist on cmd_vel at 20 Hz, steering
straight at goal_pose from the latest odom, as someone with teleop_twist_keyboard would), recorder_node on,
and a generic recorder (``TopicRecorder``: raw rclpy subscriptions written to an MCAP file with the mcap
package, knowing nothing of snce_nav's messages) holding what ``ros2 bag record odom people goal_pose cmd_vel``
on a robot would hold.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from ros_support import ros_graph

SIM = {"dt": 0.125, "circle_radius": 1.5, "human_num": 2, "time_limit": 12.0, "robot_visible": True}
SPEED = 0.9  # m/s, the "person's" forward speed (below v_pref)
TOPICS = {"/odom": "nav_msgs/msg/Odometry", "/people": "geometry_msgs/msg/PoseArray",
          "/goal_pose": "geometry_msgs/msg/PoseStamped", "/cmd_vel": "geometry_msgs/msg/Twist"}


class TopicRecorder:
    """``ros2 bag record`` in miniature: the listed topics' serialized messages into one MCAP file (schemas from the
    standard message definitions), logged when received."""

    def __init__(self, node, path: Path) -> None:
        from mcap.writer import Writer
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_KILTED)
        self.handle = path.open("wb")
        self.writer = Writer(self.handle)
        self.writer.start(profile="ros2", library="test TopicRecorder")
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.subs = []
        import importlib
        for topic, typename in TOPICS.items():
            schema = self.writer.register_schema(typename, "ros2msg", store.generate_msgdef(typename)[0].encode())
            self.channels[topic] = self.writer.register_channel(topic, "cdr", schema)
            self.counts[topic] = 0
            pkg, _, name = typename.split("/")
            msg_type = getattr(importlib.import_module(f"{pkg}.msg"), name)
            latched = topic == "/goal_pose"
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            self.subs.append(node.create_subscription(msg_type, topic, self._callback(topic), qos, raw=True))

    def _callback(self, topic: str):
        def write(data: bytes) -> None:
            now = time.time_ns()
            self.writer.add_message(self.channels[topic], log_time=now, data=bytes(data), publish_time=now,
                                    sequence=self.counts[topic])
            self.counts[topic] += 1
        return write

    def close(self) -> None:
        self.writer.finish()
        self.handle.close()


@dataclass
class Person:
    """Steers the robot at its goal: body-frame Twist from the latest odom and goal_pose (holonomic: linear.x and
    linear.y toward the goal; unicycle: linear.x and a turn toward it)."""

    unicycle: bool = False
    odom: object = None
    goal: object = None
    driving: bool = False
    sent: int = 0
    pause_until: float = 0.0  # wall time until which the person lets go (once, halfway through episode 0)
    paused: bool = False
    statuses: list = field(default_factory=list)

    def twist(self):
        from geometry_msgs.msg import Twist

        from snce_nav.ros.standard import to_body, yaw_of

        msg = Twist()
        if not (self.driving and self.odom is not None and self.goal is not None):
            return None
        p, q = self.odom.pose.pose.position, self.odom.pose.pose.orientation
        gx, gy = self.goal.pose.position.x - p.x, self.goal.pose.position.y - p.y
        dist = math.hypot(gx, gy)
        if dist < 1e-6:
            return msg
        yaw = yaw_of(q.x, q.y, q.z, q.w)
        if self.unicycle:
            err = (math.atan2(gy, gx) - yaw + math.pi) % (2 * math.pi) - math.pi
            msg.linear.x, msg.angular.z = SPEED * max(math.cos(err), 0.0), 2.0 * err
        else:
            msg.linear.x, msg.linear.y = to_body(SPEED * gx / dist, SPEED * gy / dist, yaw)
        return msg


@dataclass
class TeleopRun:
    statuses: list  # the final EpisodeStatus messages sim_node published
    still: list  # odom positions received before the person began (no command yet)
    sent: int  # Twist messages the person published
    robot_bag: Path | None
    recorder_bag: Path | None
    sim_log: str


def run_teleop(tmp_path: Path, *, episodes: int = 2, record: bool = True, robot_topics: bool = True,
               unicycle: bool = False, timeout: float = 60.0) -> TeleopRun:
    """Run ``episodes`` teleoperated episodes; returns what was recorded (the graph is closed: the bags are whole)."""
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from snce_nav_msgs.msg import EpisodeStatus

    sim = dict(SIM, kinematics="unicycle" if unicycle else "holonomic")
    person = Person(unicycle=unicycle)
    still: list = []
    robot_bag = tmp_path / "robot.mcap" if robot_topics else None
    recorder_bag = tmp_path / "demos" if record else None
    reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with ros_graph(tmp_path) as (graph, probe):
        node = probe.node
        recorder = TopicRecorder(node, robot_bag) if robot_topics else None

        def on_odom(msg) -> None:
            person.odom = msg
            if person.sent == 0:
                still.append((msg.pose.pose.position.x, msg.pose.pose.position.y))
            elif not person.paused and msg.pose.pose.position.y > 0:
                person.paused, person.pause_until = True, time.monotonic() + 1.0

        node.create_subscription(Odometry, "odom", on_odom, reliable)
        node.create_subscription(PoseStamped, "goal_pose", lambda m: setattr(person, "goal", m), latched)
        node.create_subscription(EpisodeStatus, "episode/status",
                                 lambda m: m.outcome != EpisodeStatus.RUNNING and person.statuses.append(m), latched)
        cmd = node.create_publisher(Twist, "cmd_vel", reliable)

        def tick() -> None:
            msg = person.twist()
            if msg is not None and time.monotonic() >= person.pause_until:
                cmd.publish(msg)
                person.sent += 1

        node.create_timer(0.05, tick)
        procs = []
        if record:
            procs.append(graph.start("recorder_node", {**sim, "bag": str(recorder_bag), "policy": "teleop"}))
        sim_proc = graph.start("sim_node", {**sim, "mode": "realtime", "interface": "standard", "markers_rate": 0.0,
                                            "episodes": episodes, "phase": "train",
                                            # its listeners: the recorder's crowd/state, the probe's odom
                                            "min_subscribers": 1 + int(record) + int(robot_topics)})
        procs.append(sim_proc)
        probe.spin_until(lambda: len(still) >= 8, 30, "odom of a robot nobody drives yet", processes=procs)
        person.driving = True
        probe.spin_until(lambda: len(person.statuses) >= episodes, timeout, f"{episodes} teleoperated episodes",
                         processes=procs)
        person.driving = False
        probe.spin_for(1.0)  # the recorder writes the last episode; the generic recorder gets the last messages
        if recorder is not None:
            recorder.close()
        log = sim_proc.log_text()
    return TeleopRun(list(person.statuses), still, person.sent, robot_bag, recorder_bag, log)
