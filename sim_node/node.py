"""sim_node: one CrowdSim episode at a time on the ROS graph.

Publishes (names relative, see snce_nav.ros.names):

- crowd/state (snce_nav_msgs/CrowdState, every step, in both interfaces: the recorder and the evaluation read
  it as the ground truth; frame ``map``, the simulator's world frame);
- odom (nav_msgs/Odometry, every step, with ``publish_odom``): REP-105/103, ``header.frame_id`` =
  ``global_frame`` (default ``odom``), ``child_frame_id`` = ``base_frame``; pose = the robot's position and
  heading quaternion, twist in the body frame (linear.x forward, linear.y left, angular.z the turn rate);
- goal_pose (geometry_msgs/PoseStamped in ``global_frame``, latched, stamped with the episode's first state: once per
  episode, and with ``interface:=standard`` again with every state);
- people (geometry_msgs/PoseArray in ``global_frame``, every step, only with ``interface:=standard``): each
  human's position, oriented along its velocity (identity at rest);
- episode/status (EpisodeStatus: RUNNING at reset, the outcome at the end), /clock (sim time),
  crowd/markers (visualization_msgs/MarkerArray of the scene, at most ``markers_rate`` per second of wall
  time; ``snce_nav.ros.markers``).

A state's messages (/clock, people, odom, crowd/state) carry the same sim-time stamp. The simulator
localizes perfectly, so its world frame and ``global_frame`` coincide (pose and goal are the simulator's
coordinates; the frame name is only a label). The robot's heading is CrowdSim's ``robot_theta``: a unicycle
turns with its commands; a holonomic robot keeps its start heading, facing the goal (pi/2: it starts at
(0, -R) with the goal at (0, R)), and its body frame is that fixed frame.

Subscribes cmd_vel (Twist, or TwistStamped with ``enable_stamped_cmd_vel``); ``interface``:

- ``crowd_state`` (default): the command is the simulator's world-frame action, (linear.x, linear.y) =
  (vx, vy) for a holonomic robot, (linear.x, angular.z) = (v, rotation / dt) for a unicycle;
- ``standard``: a REP-103 body-frame command (``snce_nav.ros.standard.body_to_action``): holonomic
  linear.x forward and linear.y left of the current heading; unicycle linear.x and angular.z (linear.y,
  which it cannot execute, is ignored). An angular.z beyond ``rotation_limit / dt`` is clipped to it
  (throttled warning). The people topic then models a sensor (all off by default; only the published
  people change, never the simulation): ``people_range`` (m from the robot, true distance; 0: no limit),
  ``people_dropout`` (the probability that a person is left out of one message) and ``people_noise``
  (std in m of Gaussian noise on x and y), drawn from a numpy Generator seeded with (``people_seed``,
  episode seed), once per state (a re-published state goes out with the same people), so a run repeats
  exactly. ``publish_odom`` must be true.

In both interfaces a command with a non-finite field is ignored (throttled warning naming the field), and
one faster than the robot's v_pref is scaled down to v_pref (throttled warning).

Serves crowd/reset (snce_nav_msgs/srv/ResetEpisode).

Modes:
- lockstep: each state waits for its command; the command advances the simulation by exactly one dt.
  The protocol (start-up, reset handshake, re-publish, abort) is ``snce_nav.ros.lockstep.LockstepProtocol``;
  this node only feeds it ROS events. The first state goes out once the policy (the node publishing
  cmd_vel) has a subscription this node's publisher matched: on crowd/state, or on odom with
  ``interface:=standard``. A TwistStamped reply stamped with a state's stamp answers that state; any other
  stamp steps nothing and is counted (warned about when it is no state's stamp; the abort names both counts).
  A state without reply for ``reply_timeout`` is published again; after ``abort_after`` s without a step the
  episode ends ABORTED. Deterministic, and as fast as the round trip.

In both modes a cmd_vel publisher that leaves the lifecycle state ``active`` (``snce_nav.ros.policy_watch``)
ends the running episode ABORTED at once (its stop command is no step of it), and no episode starts until it
is active again.
- realtime: a 1/dt wall-clock timer steps with the latest command; a command older than ``cmd_timeout``
  is stale and the robot gets zero velocity (one info line per silence), as does a robot that got no command
  yet: a person driving with teleop_twist_keyboard or a joystick (``interface:=standard``: body-frame
  Twist) stops the robot by letting go. A holonomic robot ignores angular.z (throttled warning).

``min_subscribers`` counts the subscriptions of crowd/state, plus those of odom with ``interface:=standard``
(where the policy listens), in both modes.

Sim time starts at 0 and never jumps back: episode k+1 starts one dt after the final state of episode k
(the same clock the bag writer uses).
"""
from __future__ import annotations

import math
import time

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped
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
from snce_nav.ros.errors import MalformedMessageError, ParameterError
from snce_nav.ros.lockstep import LockstepProtocol
from snce_nav.ros.markers import MarkerThrottle, scene_markers
from snce_nav.ros.params import SIM_NODE_DEFAULTS, check_unknown, declare_parameters, declare_sim_config
from snce_nav.ros.policy_guard import clamp_speed
from snce_nav.ros.policy_watch import PolicyWatch
from sim_node.people import PeopleSensor
from snce_nav.ros.spin import node_main
from snce_nav.ros.standard import body_to_action, quaternion_of, to_body
from snce_nav.sim.config import SEED_OFFSETS, Kinematics, Phase
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome
from snce_nav.sim.errors import SimError
from snce_nav.sim.rules import discounted_return

LOCKSTEP = "lockstep"  # the other mode is "realtime"
STANDARD = "standard"  # the other interface is "crowd_state"
TWIST_FIELDS = ("linear.x", "linear.y", "linear.z", "angular.x", "angular.y", "angular.z")
ROTATION_TOLERANCE = 1e-9  # relative: a turn this close to rotation_limit (float rounding of /dt, *dt) passes
# how long the policy's crowd/state subscription must be in the graph before this node's publisher is taken
# to have matched it when the matched count says nothing (another subscriber may be incompatible)
MATCH_GRACE_S = 1.0


class SimNode(PeopleSensor, Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("sim_node", **kwargs)
        self.config = declare_sim_config(self)
        p = declare_parameters(self, SIM_NODE_DEFAULTS)  # ranges and choices checked there
        check_unknown(self)  # a typo is one line and exit 2
        self.p = p
        self.lockstep = p["mode"] == LOCKSTEP
        self.phase = Phase(p["phase"]).value
        self.stamped = p["enable_stamped_cmd_vel"]
        self.standard = p["interface"] == STANDARD
        if self.standard and not p["publish_odom"]:
            raise ParameterError("parameter 'publish_odom': must be true with interface standard (the policy "
                                 f"reads {names.ODOM})")
        self.global_frame = p["global_frame"]
        self.sim = CrowdSim(self.config)
        self.sim.reset([SEED_OFFSETS[Phase(self.phase)]])  # loads the compiled ORCA kernels before any timing
        self.sim.step(np.zeros((1, 2)))
        self.dt_ns = round(self.config.dt * 1e9)
        self.clock_ns = 0  # sim time of the current state
        self.episode_start_ns = 0  # sim time of the current episode's first state (goal_pose's stamp)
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
        self.people_rng: np.random.Generator | None = None  # standard: noise and dropout of the episode
        self.people_cache: tuple[int, PoseArray] | None = None  # (stamp, message) of the current state

        self.pub_state = self.create_publisher(CrowdState, names.CROWD_STATE, qos.reliable(p["state_qos_depth"]))
        self.pub_status = self.create_publisher(EpisodeStatus, names.EPISODE_STATUS, qos.status_history())
        self.pub_clock = self.create_publisher(ClockMsg, names.CLOCK, qos.reliable(qos.COMMAND_DEPTH)) \
            if p["publish_clock"] else None
        self.pub_odom = self.create_publisher(Odometry, names.ODOM, qos.reliable(qos.COMMAND_DEPTH)) \
            if p["publish_odom"] else None
        self.pub_goal = self.create_publisher(PoseStamped, names.GOAL_POSE, qos.latched()) \
            if p["publish_odom"] else None
        self.pub_people = self.create_publisher(PoseArray, names.PEOPLE, qos.reliable(qos.COMMAND_DEPTH)) \
            if self.standard else None
        self.pub_markers = self.create_publisher(MarkerArray, names.MARKERS, qos.reliable(qos.COMMAND_DEPTH)) \
            if p["markers_rate"] > 0 else None
        self.markers_due = MarkerThrottle(p["markers_rate"])
        cmd_type = TwistStamped if self.stamped else Twist
        cmd_sub = self.create_subscription(cmd_type, names.CMD_VEL, self.on_cmd, qos.reliable(qos.COMMAND_DEPTH),
                                           raw=True)
        self.hot_subscriptions = [cmd_sub]  # served by snce_nav.ros.spin.FastSpinner
        # the policy's lifecycle: an episode it walks away from ends ABORTED, the next waits until it is back
        self.policy_watch = PolicyWatch(  # its subscriptions served before cmd_vel: a deactivation before its stop
            self, names.CMD_VEL, self.on_policy_left, lambda name: self.get_logger().info(f"{name} is active again"),
            lambda subs: setattr(self, "hot_subscriptions", [*subs, cmd_sub]))
        self.next_watch = 0.0
        self.abort_reason: str | None = None  # why the current episode is being ended ABORTED, when not silence
        self.wrong_stamps = self.late_replies = 0  # stamped replies of the current episode that stepped nothing
        self.protocol = LockstepProtocol(
            clock=time.monotonic, start=self.start_episode, publish=self.publish_state, advance=self.step,
            end=self.end_episode, ready=self.policy_ready, warn=self.warn_lockstep,
            reply_timeout=p["reply_timeout"], abort_after=p["abort_after"], stamped=self.stamped,
            wall_clock=time.time_ns) \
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
            f"{p['mode']} simulation, interface {p['interface']}, {self.config.human_num} humans "
            f"({self.config.scenario.value}), kinematics {self.config.kinematics.value}, "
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
        """Lockstep: let the protocol start, re-publish or abort. Realtime: start a pending reset. Both: watch
        the lifecycle of new cmd_vel publishers (twice a second)."""
        now = time.monotonic()
        if now >= self.next_watch:
            self.next_watch = now + 0.5
            self.policy_watch.poll()
        if self.protocol is not None:
            self.protocol.poll()
            return
        if self.pending_reset is None or self.state_subscribers() < self.p["min_subscribers"] \
                or not self.policy_watch.ready():
            return
        phase, seed = self.pending_reset
        self.pending_reset = None
        self.start_episode(phase, seed)
        self.running = True
        self.publish_state()

    def state_subscribers(self) -> int:
        """The subscriptions ``min_subscribers`` counts: crowd/state's, and odom's with interface standard."""
        count = self.pub_state.get_subscription_count()
        if self.standard:
            count += self.pub_odom.get_subscription_count()
        return count

    def policy_ready(self) -> bool:
        """Lockstep start-up: ``min_subscribers`` (``state_subscribers``) and, with ``wait_for_policy``, the
        policy (a node publishing cmd_vel) has a subscription to the topic it reads (crowd/state; odom with
        interface standard) that this node's publisher matched.

        The graph (discovery) may list a subscription before this publisher has matched it; then a state
        sent would not reach it. So every listed subscription must be matched, or the policy's must have
        been listed for MATCH_GRACE_S (a listed subscription with incompatible QoS never matches); a state
        that got lost anyway is published again after ``reply_timeout``.
        """
        if self.state_subscribers() < self.p["min_subscribers"] or not self.policy_watch.ready():
            return False
        if not self.p["wait_for_policy"]:
            return True
        publisher, topic = (self.pub_odom, names.ODOM) if self.standard else (self.pub_state, names.CROWD_STATE)
        matched = publisher.get_subscription_count()
        policy = {(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(
            self.resolve_topic_name(names.CMD_VEL))}
        subs = self.get_subscriptions_info_by_topic(self.resolve_topic_name(topic))
        if not any((i.node_namespace, i.node_name) in policy for i in subs):
            self.policy_seen_at = None
            return False
        now = time.monotonic()
        if self.policy_seen_at is None:
            self.policy_seen_at = now
        if self.standard and min(self.pub_people.get_subscription_count(), self.pub_goal.get_subscription_count()) < 1:
            return now - self.policy_seen_at >= MATCH_GRACE_S  # its people / goal_pose subscriptions too
        return matched >= len(subs) or now - self.policy_seen_at >= MATCH_GRACE_S

    def on_policy_left(self, name: str, state: str) -> None:
        """A cmd_vel publisher left the active state: the episode it drove ends ABORTED (interrupted), so that
        its stop command, or whatever drives the robot next, never becomes part of it."""
        running = self.protocol.running if self.protocol is not None else self.running
        if not running:
            self.get_logger().info(f"{name} is {state}: the next episode waits until it is active again")
            return
        self.abort_reason = f"interrupted: {name} left the active state ({state})"
        if self.protocol is not None:
            self.protocol.interrupt(self.abort_reason)
        else:
            self.running = False
            self.end_episode(Outcome.ABORTED)

    def warn_lockstep(self, text: str) -> None:
        where = f"episode {self.episode_id} (seed {int(self.sim.seeds[0])}) step {int(self.sim.steps[0])}"
        self.get_logger().warning(f"{where}: {text}", throttle_duration_sec=1.0)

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
        self.wrong_stamps = self.late_replies = 0
        if self.standard and (self.p["people_noise"] > 0 or self.p["people_dropout"] > 0):
            self.people_rng = np.random.default_rng([int(self.p["people_seed"]) % 2**64, int(seed) % 2**64])
        self.publish_status(Outcome.RUNNING)
        self.episode_start_ns = self.clock_ns
        if self.pub_goal is not None and not self.standard:
            self.pub_goal.publish(self.goal_message())

    def end_episode(self, outcome: Outcome) -> None:
        """The episode ended (its final state is out; ABORTED: the policy stopped answering)."""
        self.publish_status(outcome)
        if outcome is Outcome.ABORTED:
            why, self.abort_reason = self.abort_reason, None
            stamps = f" with the state's stamp (replies with a stamp of no state: {self.wrong_stamps}, of an " \
                f"earlier state: {self.late_replies})" if self.wrong_stamps or self.late_replies else ""
            why = why or f"no reply{stamps} on {names.CMD_VEL} for {self.p['abort_after']:g}s"
            self.get_logger().error(f"episode {self.episode_id} (seed {int(self.sim.seeds[0])}) aborted after "
                                    f"{int(self.sim.steps[0])} steps: {why}")
        if self.p["auto_reset"]:
            limit = self.p["episodes"]
            if limit > 0 and self.episodes_started >= limit:
                self.get_logger().info(f"{limit} episodes done; waiting for reset requests")
            else:
                self.request_reset(self.phase, -1)

    # ------------------------------------------------------------------------ commands and steps
    def on_cmd(self, data: bytes, info: dict) -> None:
        try:
            if self.stamped:
                stamp_ns, _, twist = cdr.decode_twist_stamped(data)
            else:
                stamp_ns, twist = None, cdr.decode_twist(data)
        except MalformedMessageError as err:
            self.get_logger().warning(f"{names.CMD_VEL}: {err}; ignored", throttle_duration_sec=1.0)
            return
        action = self.command_action(twist)
        if action is None:
            return
        if not self.lockstep:
            self.latest_cmd, self.latest_cmd_time = action, time.monotonic()
            return
        if self.stamped and stamp_ns != self.clock_ns:
            self.unmatched_stamp(stamp_ns)
        # when the middleware received it (system clock): a plain reply received before its state went out
        # answers none (e.g. policy_node's watchdog stop during a long reset)
        received_ns = info.get("received_timestamp") if info else None
        self.protocol.on_reply(action, stamp_ns == self.clock_ns if self.stamped else None, received_ns)

    def unmatched_stamp(self, stamp_ns: int) -> None:
        """A stamped reply not for the current state: an earlier state's (a late answer, or a stop command stamped
        with the last state answered) is counted; a stamp of no state is counted and warned about (throttled)."""
        if self.episode_start_ns <= stamp_ns < self.clock_ns and (stamp_ns - self.episode_start_ns) % self.dt_ns == 0:
            self.late_replies += 1
            return
        self.wrong_stamps += 1
        self.get_logger().warning(
            f"{names.CMD_VEL}: a TwistStamped stamped {stamp_ns} ns answers no state (the current state is "
            f"stamped {self.clock_ns} ns); ignored ({self.wrong_stamps} so far this episode). A lockstep reply "
            "carries the stamp of the state it answers", throttle_duration_sec=1.0)

    def command_action(self, twist: np.ndarray) -> np.ndarray | None:
        """The simulator action of a command (Twist fields (6,)), or None when it is ignored (logged).

        crowd_state: the world-frame action as it stands; standard: a REP-103 body-frame twist at the robot's
        current heading, its turn clipped to rotation_limit per step (unicycle). Both: scaled down to v_pref.
        """
        log = self.get_logger()
        if not np.isfinite(twist).all():
            bad = ", ".join(TWIST_FIELDS[i] for i in np.flatnonzero(~np.isfinite(twist)))
            log.warning(f"{names.CMD_VEL}: non-finite {bad} in command {twist.tolist()}; ignored",
                        throttle_duration_sec=1.0)
            return None
        kinematics, dt = self.config.kinematics, self.config.dt
        if self.standard:
            action = body_to_action(float(twist[0]), float(twist[1]), float(twist[5]), kinematics,
                                    yaw=float(self.sim.robot_theta[0]), dt=dt)
            if kinematics is Kinematics.HOLONOMIC and twist[5] != 0:
                log.warning(f"{names.CMD_VEL}: angular.z {float(twist[5]):g} rad/s ignored: a holonomic robot keeps "
                            "its heading; move sideways with linear.y (teleop_twist_keyboard: the shifted keys, "
                            "holonomic mode)", throttle_duration_sec=10.0)
        else:
            action = twists_to_actions(twist[[0, 1, 5]][None], kinematics, dt)[0]
        if not np.isfinite(action).all():  # finite fields, an action that overflows (angular.z * dt)
            log.warning(f"{names.CMD_VEL}: command {twist.tolist()} gives the non-finite action "
                        f"{action.tolist()}; ignored", throttle_duration_sec=1.0)
            return None
        v_pref = float(self.sim.robot_v_pref[0])
        action, clamped = clamp_speed(action, v_pref, kinematics)
        if clamped:
            self.clamped_commands += 1
            log.warning(f"{names.CMD_VEL}: command {twist.tolist()} is faster than the robot's v_pref "
                        f"{v_pref:g} m/s; scaled down to it", throttle_duration_sec=1.0)
        limit = self.config.rotation_limit
        if self.standard and kinematics is Kinematics.UNICYCLE and abs(action[1]) > limit * (1 + ROTATION_TOLERANCE):
            action = np.array([action[0], math.copysign(limit, action[1])])
            self.clamped_commands += 1
            log.warning(f"{names.CMD_VEL}: angular.z {float(twist[5]):g} rad/s is beyond rotation_limit / dt = "
                        f"{limit / dt:g} rad/s; clipped to it", throttle_duration_sec=1.0)
        return action

    def on_tick(self) -> None:
        if not self.running:
            return
        fresh = self.latest_cmd is not None and time.monotonic() - self.latest_cmd_time <= self.p["cmd_timeout"]
        if not fresh and self.latest_cmd is not None:  # once per silence: a teleoperator letting go is no fault
            self.get_logger().info(f"{names.CMD_VEL}: no command for {self.p['cmd_timeout']:g} s (cmd_timeout): "
                                   "the robot holds still until the next one")
            self.latest_cmd = None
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
        """The current state's messages, one sim-time stamp: /clock, then (standard) goal_pose (stamped with
        the episode's start), people and odom before crowd/state, so a standard policy has the goal and the
        people when odom comes; crowd_state: crowd/state first."""
        if self.pub_clock is not None:
            self.pub_clock.publish(cdr.encode_clock(self.clock_ns))
        state = state_from_sim(self.sim, 0, episode_id=self.episode_id, stamp_ns=self.clock_ns)
        if self.standard:  # the goal again with every state, so that a lockstep policy has all three at once
            self.pub_goal.publish(self.goal_message())
            self.pub_people.publish(self.people_message(state))
            self.pub_odom.publish(self.odom_message())
        self.pub_state.publish(cdr.encode_crowd_state(state))
        if self.pub_odom is not None and not self.standard:
            self.pub_odom.publish(self.odom_message())
        if self.pub_markers is not None and self.markers_due.due(time.monotonic(), state.step):
            self.pub_markers.publish(scene_markers(state))

    def _stamp(self, header, frame_id: str = FRAME_ID) -> None:
        header.stamp.sec, header.stamp.nanosec = divmod(self.clock_ns, 10**9)
        header.frame_id = frame_id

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
        """The episode's goal, stamped with the episode's first state (the time the goal was given)."""
        msg = PoseStamped()
        self._stamp(msg.header, self.global_frame)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.episode_start_ns, 10**9)
        msg.pose.position.x, msg.pose.position.y = (float(v) for v in self.sim.robot_goal[0])
        msg.pose.orientation.w = 1.0
        return msg

    def odom_message(self) -> bytes:
        """REP-105 odometry: pose in ``global_frame`` (the simulator localizes perfectly), twist in the body
        frame (REP-103)."""
        theta = float(self.sim.robot_theta[0])
        x, y = (float(v) for v in self.sim.robot_pos[0])
        vx, vy = (float(v) for v in self.sim.robot_vel[0])
        return cdr.encode_odometry(self.clock_ns, self.global_frame, self.p["base_frame"], (x, y, 0.0),
                                   quaternion_of(theta), (*to_body(vx, vy, theta), 0.0), (0.0, 0.0, self.yaw_rate))


main = node_main(SimNode)


if __name__ == "__main__":
    main()
