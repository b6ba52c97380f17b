"""sim_node: one CrowdSim episode at a time on the ROS graph.

Publishes (names relative, see snce_nav.ros.names): crowd/state (CrowdState, every step), episode/status
(EpisodeStatus: RUNNING at reset, the outcome at the end), odom (nav_msgs/Odometry), goal_pose
(PoseStamped, latched), /clock (sim time), crowd/markers (visualization_msgs/MarkerArray of the scene, at
most ``markers_rate`` per second of wall time; ``snce_nav.ros.markers``). Subscribes cmd_vel (Twist, or TwistStamped with
``enable_stamped_cmd_vel``). Serves crowd/reset (snce_nav_msgs/srv/ResetEpisode).

Modes:
- lockstep: each state waits for its command; the command advances the simulation by exactly one dt.
  The protocol (start-up, reset handshake, re-publish, abort) is ``snce_nav.ros.lockstep.LockstepProtocol``;
  this node only feeds it ROS events. The first state goes out once the policy (the node publishing
  cmd_vel) has a crowd/state subscription this node's publisher matched; a state without reply for
  ``reply_timeout`` is published again; after ``abort_after`` s without a step the episode ends ABORTED.
  Deterministic, and as fast as the round trip.
- realtime: a 1/dt wall-clock timer steps with the latest command; a command older than ``cmd_timeout``
  is stale and the robot gets zero velocity.

Commands: a non-finite one is ignored; one faster than the robot's v_pref is scaled down to v_pref
(throttled warning), in both modes.

Sim time starts at 0 and never jumps back: episode k+1 starts one dt after the final state of episode k
(the same clock the bag writer uses).
"""
from __future__ import annotations

import math
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from visualization_msgs.msg import MarkerArray
from snce_nav_msgs.msg import CrowdState, EpisodeStatus
from snce_nav_msgs.srv import ResetEpisode

from snce_nav.data.conventions import FRAME_ID, outcome_to_status, twists_to_actions
from snce_nav.ros import cdr, names, qos
from snce_nav.ros.convert import state_from_sim
from snce_nav.ros.errors import MalformedMessageError
from snce_nav.ros.lockstep import LockstepProtocol
from snce_nav.ros.markers import MarkerThrottle, scene_markers
from snce_nav.ros.params import SIM_NODE_DEFAULTS, check_unknown, declare_parameters, declare_sim_config
from snce_nav.ros.policy_guard import clamp_speed
from snce_nav.ros.spin import node_main
from snce_nav.sim.config import SEED_OFFSETS, Phase
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome
from snce_nav.sim.errors import SimError
from snce_nav.sim.rules import discounted_return

LOCKSTEP = "lockstep"  # the other mode is "realtime"
# how long the policy's crowd/state subscription must be in the graph before this node's publisher is taken
# to have matched it when the matched count says nothing (another subscriber may be incompatible)
MATCH_GRACE_S = 1.0


class SimNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("sim_node", **kwargs)
        self.config = declare_sim_config(self)
        p = declare_parameters(self, SIM_NODE_DEFAULTS)  # ranges and choices checked there
        check_unknown(self)  # a typo is one line and exit 2
        self.p = p
        self.lockstep = p["mode"] == LOCKSTEP
        self.phase = Phase(p["phase"]).value
        self.stamped = p["enable_stamped_cmd_vel"]
        self.sim = CrowdSim(self.config)
        self.sim.reset([SEED_OFFSETS[Phase(self.phase)]])  # loads the compiled ORCA kernels before any timing
        self.sim.step(np.zeros((1, 2)))
        self.dt_ns = round(self.config.dt * 1e9)
        self.clock_ns = 0  # sim time of the current state
        self.episode_id = -1
        self.running = False  # realtime: an episode is in progress
        self.pending_reset: tuple[str, int] | None = None  # realtime: the next episode
        self.policy_seen_at: float | None = None  # lockstep: when the policy's subscription appeared
        self.next_case = {ph.value: 0 for ph in Phase}
        self.episodes_started = 0
        self.rewards: list[float] = []
        self.min_separation = math.inf
        self.latest_cmd: np.ndarray | None = None  # (2,) action
        self.latest_cmd_time = -math.inf
        self.clamped_commands = 0
        self.steps_total = 0
        self.yaw_rate = 0.0  # rad/s of the last step (unicycle), for odom

        self.pub_state = self.create_publisher(CrowdState, names.CROWD_STATE, qos.reliable(p["state_qos_depth"]))
        self.pub_status = self.create_publisher(EpisodeStatus, names.EPISODE_STATUS, qos.status_history())
        self.pub_clock = self.create_publisher(ClockMsg, names.CLOCK, qos.reliable(qos.COMMAND_DEPTH)) \
            if p["publish_clock"] else None
        self.pub_odom = self.create_publisher(Odometry, names.ODOM, qos.reliable(qos.COMMAND_DEPTH)) \
            if p["publish_odom"] else None
        self.pub_goal = self.create_publisher(PoseStamped, names.GOAL_POSE, qos.latched()) \
            if p["publish_odom"] else None
        self.pub_markers = self.create_publisher(MarkerArray, names.MARKERS, qos.reliable(qos.COMMAND_DEPTH)) \
            if p["markers_rate"] > 0 else None
        self.markers_due = MarkerThrottle(p["markers_rate"])
        cmd_type = TwistStamped if self.stamped else Twist
        cmd_sub = self.create_subscription(cmd_type, names.CMD_VEL, self.on_cmd, qos.reliable(qos.COMMAND_DEPTH),
                                           raw=True)
        self.hot_subscriptions = [cmd_sub]  # served by snce_nav.ros.spin.FastSpinner
        self.protocol = LockstepProtocol(
            clock=time.monotonic, start=self.start_episode, publish=self.publish_state, advance=self.step,
            end=self.end_episode, ready=self.policy_ready, warn=self.warn_lockstep,
            reply_timeout=p["reply_timeout"], abort_after=p["abort_after"], stamped=self.stamped) \
            if self.lockstep else None
        self.create_service(ResetEpisode, names.RESET_SERVICE, self.on_reset)
        # The node is the graph's clock, so its own timers always run on the steady clock.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.02, self.housekeeping, clock=steady)
        if not self.lockstep:
            self.create_timer(self.config.dt, self.on_tick, clock=steady)
        if p["auto_reset"]:
            self.request_reset(self.phase, -1)
        self.get_logger().info(
            f"{p['mode']} simulation, {self.config.human_num} humans ({self.config.scenario.value}), "
            f"dt={self.config.dt}s, phase {self.phase}, auto_reset={p['auto_reset']}")

    # ------------------------------------------------------------------------ episodes
    def _resolve_seed(self, phase: str, seed: int) -> int:
        if seed >= 0:
            return seed
        offset = self.p["seed_offset"] if self.p["seed_offset"] >= 0 else SEED_OFFSETS[Phase(phase)]
        seed = offset + self.next_case[phase]
        self.next_case[phase] += 1
        return seed

    def on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        phase = request.phase or self.phase
        try:
            phase = Phase(phase).value
        except ValueError:
            response.success, response.message = False, f"unknown phase {request.phase!r}; use train, val or test"
            return response
        seed = self._resolve_seed(phase, int(request.seed))
        response.success, response.seed = True, seed
        response.episode_id = self.episode_id + 1
        self.request_reset(phase, seed)  # starts now unless a reply is still due
        return response

    def request_reset(self, phase: str, seed: int) -> None:
        if self.protocol is not None:
            self.protocol.request_reset(phase, seed)
        else:
            self.pending_reset = (phase, seed)
            self.housekeeping()

    def housekeeping(self) -> None:
        """Lockstep: let the protocol start, re-publish or abort. Realtime: start a pending reset."""
        if self.protocol is not None:
            self.protocol.poll()
            return
        if self.pending_reset is None or self.pub_state.get_subscription_count() < self.p["min_subscribers"]:
            return
        phase, seed = self.pending_reset
        self.pending_reset = None
        self.start_episode(phase, seed)
        self.running = True
        self.publish_state()

    def policy_ready(self) -> bool:
        """Lockstep start-up: crowd/state has ``min_subscribers`` and, with ``wait_for_policy``, the policy
        (a node publishing cmd_vel) has a crowd/state subscription that this node's publisher matched.

        The graph (discovery) may list a subscription before this publisher has matched it; then a state
        sent would not reach it. So every listed subscription must be matched, or the policy's must have
        been listed for MATCH_GRACE_S (a listed subscription with incompatible QoS never matches); a state
        that got lost anyway is published again after ``reply_timeout``.
        """
        matched = self.pub_state.get_subscription_count()
        if matched < self.p["min_subscribers"]:
            return False
        if not self.p["wait_for_policy"]:
            return True
        policy = {(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(
            self.resolve_topic_name(names.CMD_VEL))}
        subs = self.get_subscriptions_info_by_topic(self.resolve_topic_name(names.CROWD_STATE))
        if not any((i.node_namespace, i.node_name) in policy for i in subs):
            self.policy_seen_at = None
            return False
        now = time.monotonic()
        if self.policy_seen_at is None:
            self.policy_seen_at = now
        return matched >= len(subs) or now - self.policy_seen_at >= MATCH_GRACE_S

    def warn_lockstep(self, text: str) -> None:
        where = f"episode {self.episode_id} (seed {int(self.sim.seeds[0])}) step {int(self.sim.steps[0])}"
        self.get_logger().warn(f"{where}: {text}", throttle_duration_sec=1.0)

    def start_episode(self, phase: str, seed: int) -> None:
        """Reset the simulator to a new episode and announce it (the caller publishes its first state)."""
        seed = self._resolve_seed(phase, seed)
        if self.episode_id < 0:
            self.sim.reset([seed])
        else:
            self.sim.reset_episodes([0], [seed])
            self.clock_ns += self.dt_ns
        self.episode_id += 1
        self.episodes_started += 1
        self.phase_of_episode = phase
        self.rewards, self.min_separation = [], math.inf
        self.latest_cmd, self.latest_cmd_time = None, -math.inf
        self.publish_status(Outcome.RUNNING)
        if self.pub_goal is not None:
            self.pub_goal.publish(self.goal_message())

    def end_episode(self, outcome: Outcome) -> None:
        """The episode ended (its final state is out; ABORTED: the policy stopped answering)."""
        self.publish_status(outcome)
        if outcome is Outcome.ABORTED:
            self.get_logger().error(f"episode {self.episode_id} (seed {int(self.sim.seeds[0])}) aborted after "
                                    f"{int(self.sim.steps[0])} steps: no reply on {names.CMD_VEL} for "
                                    f"{self.p['abort_after']:g}s")
        if self.p["auto_reset"]:
            limit = self.p["episodes"]
            if limit > 0 and self.episodes_started >= limit:
                self.get_logger().info(f"{limit} episodes done; waiting for reset requests")
            else:
                self.request_reset(self.phase, -1)

    # ------------------------------------------------------------------------ commands and steps
    def on_cmd(self, data: bytes) -> None:
        try:
            if self.stamped:
                stamp_ns, _, twist = cdr.decode_twist_stamped(data)
            else:
                stamp_ns, twist = None, cdr.decode_twist(data)
        except MalformedMessageError as err:
            self.get_logger().warn(f"{names.CMD_VEL}: {err}; ignored", throttle_duration_sec=1.0)
            return
        action = twists_to_actions(twist[[0, 1, 5]][None], self.config.kinematics, self.config.dt)[0]
        if not (np.isfinite(twist).all() and np.isfinite(action).all()):  # any field, and what it becomes
            self.get_logger().warn(f"{names.CMD_VEL}: non-finite command {twist.tolist()}; ignored",
                                   throttle_duration_sec=1.0)
            return
        action, clamped = clamp_speed(action, float(self.sim.robot_v_pref[0]), self.config.kinematics)
        if clamped:
            self.clamped_commands += 1
            self.get_logger().warn(f"{names.CMD_VEL}: command {twist.tolist()} is faster than the robot's v_pref "
                                   f"{float(self.sim.robot_v_pref[0]):g} m/s; scaled down to it",
                                   throttle_duration_sec=1.0)
        if not self.lockstep:
            self.latest_cmd, self.latest_cmd_time = action, time.monotonic()
            return
        self.protocol.on_reply(action, stamp_ns == self.clock_ns if self.stamped else None)

    def on_tick(self) -> None:
        if not self.running:
            return
        fresh = self.latest_cmd is not None and time.monotonic() - self.latest_cmd_time <= self.p["cmd_timeout"]
        if not fresh and self.latest_cmd is not None:
            self.get_logger().warn("cmd_vel is stale: zero velocity", throttle_duration_sec=1.0)
        outcome = self.step(self.latest_cmd if fresh else np.zeros(2))
        if outcome is None:
            self.running = False
            return
        self.publish_state()
        if outcome.final:
            self.running = False
            self.end_episode(outcome)

    def step(self, action: np.ndarray) -> Outcome | None:
        """Advance the simulator by one dt; the step's outcome (RUNNING while the episode goes on), or None
        when the simulator refused the step (logged; the episode ends without a status)."""
        try:
            _, info = self.sim.step(np.asarray(action, dtype=np.float64)[None])
        except SimError as err:  # an invalid command or state: end the node's episode loudly, keep running
            self.get_logger().error(f"episode {self.episode_id} (seed {self.sim.seeds[0]}): {err}")
            return None
        self.yaw_rate = 0.0 if self.sim.holonomic else float(action[1]) / self.config.dt
        self.rewards.append(float(info.reward[0]))
        self.min_separation = min(self.min_separation, float(info.d_min[0]))
        self.clock_ns += self.dt_ns
        self.steps_total += 1
        return Outcome(int(info.outcome[0]))

    # ------------------------------------------------------------------------ publishing
    def publish_state(self) -> None:
        if self.pub_clock is not None:
            self.pub_clock.publish(cdr.encode_clock(self.clock_ns))
        state = state_from_sim(self.sim, 0, episode_id=self.episode_id, stamp_ns=self.clock_ns)
        self.pub_state.publish(cdr.encode_crowd_state(state))
        if self.pub_odom is not None:
            self.pub_odom.publish(self.odom_message())
        if self.pub_markers is not None and self.markers_due.due(time.monotonic(), state.step):
            self.pub_markers.publish(scene_markers(state))

    def _stamp(self, header) -> None:
        header.stamp.sec, header.stamp.nanosec = divmod(self.clock_ns, 10**9)
        header.frame_id = FRAME_ID

    def publish_status(self, outcome: Outcome) -> None:
        msg = EpisodeStatus()
        self._stamp(msg.header)
        msg.episode_id = self.episode_id
        msg.seed = int(self.sim.seeds[0])
        msg.phase = self.phase_of_episode
        msg.outcome = outcome_to_status(outcome, EpisodeStatus)
        msg.time = float(self.sim.time[0])
        msg.discounted_return = discounted_return(np.array(self.rewards), self.config.gamma, self.config.dt,
                                                  float(self.sim.robot_v_pref[0]))
        msg.min_separation = self.min_separation
        msg.steps = int(self.sim.steps[0])
        self.pub_status.publish(msg)

    def goal_message(self) -> PoseStamped:
        msg = PoseStamped()
        self._stamp(msg.header)
        msg.pose.position.x, msg.pose.position.y = (float(v) for v in self.sim.robot_goal[0])
        msg.pose.orientation.w = 1.0
        return msg

    def odom_message(self) -> bytes:
        """REP-105 odometry: pose in `map` (the simulator localizes perfectly), twist in the body frame."""
        theta = float(self.sim.robot_theta[0])
        x, y = (float(v) for v in self.sim.robot_pos[0])
        vx, vy = (float(v) for v in self.sim.robot_vel[0])
        c, s = math.cos(theta), math.sin(theta)
        return cdr.encode_odometry(self.clock_ns, FRAME_ID, self.p["base_frame"], (x, y, 0.0),
                                   (0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)),
                                   (c * vx + s * vy, -s * vx + c * vy, 0.0), (0.0, 0.0, self.yaw_rate))


main = node_main(SimNode)


if __name__ == "__main__":
    main()
