"""policy_node: a snce_nav policy on the ROS graph. Subscribes crowd/state, publishes cmd_vel.

A managed (lifecycle) node, as Nav2's servers are: ``configure`` loads the policy and its checkpoint and
creates the topics, ``activate`` starts answering states, ``deactivate`` sends one zero command (the
robot stops) and stops answering, ``cleanup`` frees the policy and the topics, ``shutdown`` stops the robot
if it was active. With ``autostart`` (default true) the node configures and activates itself at start-up,
so ``ros2 run snce_nav policy_node`` answers states right away; otherwise drive it through its
``~/change_state`` service (``ros2 lifecycle set /policy_node configure``).

While active, every state gets exactly one command in reply (the lockstep simulator counts on it). The
guards (``snce_nav.ros.policy_guard``): a state that does not decode, holds NaN/inf, impossible values
(radius or v_pref <= 0) or values outside the sane bounds (``max_speed``, ``max_v_pref``,
``max_position``, ``max_radius``), or lags the newest sim time seen by more than ``stale_after`` (default
2 dt; sim time from the states' own stamps, and from /clock under use_sim_time, so no YAML is needed) is
answered with zero velocity and a throttled warning; so is a policy that raises. The command's speed never
exceeds the robot's v_pref. When no fresh state has come for ``stale_after`` seconds of wall time, one
zero command is sent (the robot stops), whatever the time source. The node never dies of bad input.

Exploration noise (DART-style, as ``snce-nav collect --noise``): with ``action_noise`` > 0 (crowd_state
interface) the command on cmd_vel is the policy's plus U(-action_noise, action_noise) per axis, speed
limited to v_pref, drawn from the episode's own stream seeded with (``noise_seed``, case seed) and indexed
by the state's step (``snce_nav.sim.noise``), and the clean command goes on ``expert/cmd_vel``
(TwistStamped, stamped with the state it answers), published first; recorder_node records it as the label.
In lockstep this executes the commands ``snce-nav collect --noise X --noise-seed S --noise-stream episode``
executes for the same cases. A guarded zero reply gets no noise (its label is zero too).

Decision latency (state received -> command published, wall clock) is logged as p50/p99 every
``latency_log_period`` seconds when new decisions were made since the last line, and at shutdown, and written
to ``stats_file`` (JSON) when that is set.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock, ClockType
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from snce_nav_msgs.msg import CrowdState

from snce_nav.data.conventions import FRAME_ID, actions_to_twists
from snce_nav.sim.noise import episode_noise, noisy_action
from snce_nav.errors import SnceNavError
from snce_nav.policies.registry import make_policy
from snce_nav.ros import cdr, names, qos
from snce_nav.ros.convert import human_next_velocities, observation_from_state
from snce_nav.ros.errors import MalformedMessageError, ParameterError
from snce_nav.ros.latency import LatencyStats
from snce_nav.ros.params import POLICY_NODE_DEFAULTS, check_unknown, declare_parameters, declare_sim_config
from snce_nav.ros.policy_params import (EXPERT_CMD_VEL, RUNTIME, check_noise, check_policy_choice, load_error,
                                        runtime_change)
from snce_nav.ros.policy_guard import Bounds, SimTime, Watchdog, check_state, clamp_speed
from snce_nav.ros.spin import node_main

__all__ = ["PolicyNode", "check_state", "main"]


class PolicyNode(LifecycleNode):
    node_name = "policy_node"

    def __init__(self, **kwargs) -> None:
        super().__init__(self.node_name, **kwargs)
        self.config = declare_sim_config(self)
        p = declare_parameters(self, POLICY_NODE_DEFAULTS, mutable=RUNTIME)  # the others are read-only
        self.p = p
        check_unknown(self)  # before anything is loaded: a typo is one line and exit 2
        self.action_noise = check_noise(p)
        self.noise_rows: np.ndarray | None = None  # the current episode's noise, by step
        self.pub_expert = None
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.add_post_set_parameters_callback(self.on_parameters_set)
        self.bounds = Bounds(p["max_speed"], p["max_v_pref"], p["max_position"], p["max_radius"])
        self.stamped = p["enable_stamped_cmd_vel"]
        # stale_after > 0: seconds; 0: 2 dt; < 0: no staleness check (lockstep evaluation without /clock)
        self.stale_ns = round((p["stale_after"] or 2 * self.config.dt) * 1e9) if p["stale_after"] >= 0 else None
        self.sim_time = SimTime(self.stale_ns)
        self.watchdog_state = Watchdog(None if self.stale_ns is None else self.stale_ns / 1e9)
        self.use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self.policy = None
        self.pub_cmd = None
        self.state_sub = None
        self.standard = None  # policy_node.standard.StandardIO with interface standard
        self.active = False
        self.hot_subscriptions: list = []
        self.hot_services: list = []  # parameter and lifecycle services: served on the spinner's slow turn
        self.episode_id: int | None = None
        self.answered_ns: int | None = None  # crowd_state: stamp of the last state answered
        self.latency = LatencyStats()
        self.decisions = 0
        self._logged_decisions = 0  # timed decisions when the latency line was last logged
        self.zero_replies = 0
        self.clamped = 0
        self._warned: dict[str, float] = {}

        # Timers on the steady clock: the watchdog must run when sim time has stopped with the simulator.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.stale_ns is not None:
            self.create_timer(self.stale_ns / 2e9, self.watchdog, clock=steady)
        self.create_timer(p["latency_log_period"], self.log_latency, clock=steady)
        self._failure: str | None = None
        if p["autostart"]:  # a failure here is the process's one error line (run_node), exit 2
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ParameterError(self._failure or "configure failed")
            self.trigger_activate()

    # ------------------------------------------------------------------------ parameters set at runtime
    def on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """``policy`` and ``checkpoint``: checked now, applied at the next configure; refused while a policy
        is loaded (the others are read-only, refused by rclpy)."""
        loaded = self.p["policy"] if self.policy is not None else None
        for param in parameters:
            if param.name in RUNTIME:
                try:
                    runtime_change(param.name, param.value, self.p, loaded, self.get_name())
                except SnceNavError as err:
                    return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def on_parameters_set(self, parameters: list[Parameter]) -> None:
        for param in parameters:
            if param.name in RUNTIME:
                self.p[param.name] = param.value
                self.get_logger().info(f"parameter '{param.name}' set to {param.value!r}: used by the next "
                                       "configure")

    # ------------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.p
        stage = "loading"
        try:
            check_policy_choice(p["policy"], p["checkpoint"])
            try:
                self.policy = make_policy(p["policy"], p["checkpoint"] or None)
            except SnceNavError:
                raise
            except Exception as err:  # whatever the loader raised: one line naming the parameter and file
                raise ParameterError(load_error(err, p["policy"], p["checkpoint"])) from None
            stage = "warming up"
            self.warm_up()
        except Exception as err:  # a user's mistake (SnceNavError) or anything else: one line saying why
            self._failure = str(err) if isinstance(err, SnceNavError) else \
                f"configure failed while {stage} policy '{p['policy']}': {type(err).__name__}: {err}"
            if not self.p["autostart"]:
                self.get_logger().error(f"configure failed: {self._failure}")
            self.policy = None
            return TransitionCallbackReturn.FAILURE
        cmd_type = TwistStamped if self.stamped else Twist
        self.pub_cmd = self.create_publisher(cmd_type, names.CMD_VEL, qos.reliable(qos.COMMAND_DEPTH))
        if p["interface"] == "standard":
            from policy_node.standard import StandardIO

            try:
                self.standard = StandardIO(self)
            except SnceNavError as err:
                self._failure = str(err)
                if not self.p["autostart"]:
                    self.get_logger().error(f"configure failed: {err}")
                self._release()
                return TransitionCallbackReturn.FAILURE
            rate = f"{p['control_rate']:g} Hz" if p["control_rate"] > 0 else "one command per odom (lockstep)"
            self.get_logger().info(f"configured: policy '{p['policy']}', standard interface (odom, goal_pose, "
                                   f"plan, people in '{p['global_frame']}'; body-frame cmd_vel), {rate}")
            return TransitionCallbackReturn.SUCCESS
        if self.action_noise > 0:
            self.pub_expert = self.create_publisher(TwistStamped, EXPERT_CMD_VEL, qos.reliable(qos.COMMAND_DEPTH))
        self.state_sub = self.create_subscription(CrowdState, names.CROWD_STATE, self.on_state,
                                                  qos.reliable(qos.COMMAND_DEPTH), raw=True)
        # served by snce_nav.ros.spin.FastSpinner; with use_sim_time, so is rclpy's /clock subscription
        self.hot_subscriptions = [self.state_sub] + [s for s in self.subscriptions if s.topic_name == names.CLOCK]
        privileged = " (privileged: human next velocities recomputed from the state)" \
            if getattr(self.policy, "privileged", False) else ""
        stale = "never stale" if self.stale_ns is None else f"stale after {self.stale_ns / 1e9:g}s"
        noise = f", exploration noise {self.action_noise:g} (seed {p['noise_seed']}; clean command on " \
            f"{EXPERT_CMD_VEL})" if self.action_noise > 0 else ""
        self.get_logger().info(f"configured: policy '{p['policy']}'{privileged}, {stale}{noise}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.episode_id = None
        self.sim_time.reset()
        self.active = True
        self.get_logger().info("active: answering states")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.stop()  # the robot stops
        self.watchdog_state.fired = True
        self.get_logger().info("inactive: zero velocity sent, states are no longer answered")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("cleaned up: policy and topics freed")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self.active = False
            self.stop()
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def stop(self) -> None:
        """One zero command on cmd_vel. crowd_state: a TwistStamped one carries the stamp of the last state
        answered (now if none), so a lockstep simulator never takes it for the reply to a later state."""
        if self.standard is not None:
            self.publish_body(np.zeros(3), None)
        else:
            self.publish(np.zeros(2), self.answered_ns)

    def _release(self) -> None:
        if self.standard is not None:
            self.standard.close()
            self.standard = None
        self.hot_subscriptions = []
        if self.state_sub is not None:
            self.destroy_subscription(self.state_sub)
        if self.pub_cmd is not None:
            self.destroy_publisher(self.pub_cmd)
        if self.pub_expert is not None:
            self.destroy_publisher(self.pub_expert)
        self.state_sub = self.pub_cmd = self.pub_expert = self.policy = None

    def warm_up(self) -> None:
        """One decision on a real first state, so compiled kernels and lazy imports load before any timing."""
        from snce_nav.ros.convert import state_from_sim
        from snce_nav.sim.config import SEED_OFFSETS, Phase
        from snce_nav.sim.crowd_sim import CrowdSim

        sim = CrowdSim(self.config)
        sim.reset([SEED_OFFSETS[Phase.TEST]])
        self.policy.reset(self.config, 1)
        self.decide(state_from_sim(sim, 0, episode_id=-1, stamp_ns=0))
        self.episode_id = None

    # ------------------------------------------------------------------------ decisions
    def on_state(self, data: bytes) -> None:
        if not self.active:
            return
        t0 = time.perf_counter()
        stamp_ns = None
        stage = "undecodable"  # what went wrong, for the throttled warning
        try:
            state = cdr.decode_crowd_state(data)
            stamp_ns = state.stamp_ns
            stage = "invalid"
            check_state(state, self.bounds)
            clock_ns = self.get_clock().now().nanoseconds if self.use_sim_time else None
            if self.sim_time.stale(state.stamp_ns, clock_ns):
                stage = "stale"
                raise MalformedMessageError(
                    f"CrowdState seed={state.seed} step={state.step} is stale: "
                    f"{self.sim_time.age_ns(state.stamp_ns, clock_ns) / 1e9:.3f}s behind the newest sim time, "
                    f"limit {self.stale_ns / 1e9:g}s")
            self.sim_time.observe(state.stamp_ns)
            stage = "policy"
            action = self.decide(state)
            action, clamped = clamp_speed(action, state.robot_v_pref, self.config.kinematics)
        except Exception as err:  # the guards: any failure answers zero velocity, never a crash
            self.zero_replies += 1
            self.warn(stage, f"{err}; zero velocity")
            self.publish_expert(np.zeros(2), stamp_ns)
            self.publish(np.zeros(2), stamp_ns)
            return
        if self.pub_expert is not None:
            self.publish_expert(action, stamp_ns)
            action = self.explore(action, state)
        self.publish(action, stamp_ns)
        self.watchdog_state.fresh(time.monotonic())
        self.decisions += 1
        self.latency.add(time.perf_counter() - t0)
        if clamped:
            self.clamped += 1
            self.warn("clamped", f"policy '{self.p['policy']}' asked for more than v_pref "
                                 f"{state.robot_v_pref:g} m/s (seed={state.seed} step={state.step}); clamped")

    def warn(self, kind: str, text: str, period: float = 1.0) -> None:
        """A warning at most once per ``period`` seconds per kind (rclpy's own throttling is per call site
        and costs a stack inspection even when it stays silent)."""
        now = time.monotonic()
        if now - self._warned.get(kind, -math.inf) >= period:
            self._warned[kind] = now
            self.get_logger().warning(text)

    def decide(self, state: cdr.CrowdStateData) -> np.ndarray:
        if state.episode_id != self.episode_id or state.step == 0:
            self.policy.reset(self.config, 1)
            self.episode_id = state.episode_id
            if self.action_noise > 0:
                self.noise_rows = episode_noise(self.action_noise, self.p["noise_seed"], state.seed,
                                                self.config.max_steps)
        obs = observation_from_state(state, self.config.dt)
        if getattr(self.policy, "privileged", False):
            obs.human_next_vel = human_next_velocities(self.config, state)
        action = np.asarray(self.policy.act(obs), dtype=np.float64).reshape(-1)[:2]
        if not np.isfinite(action).all():
            raise MalformedMessageError(f"policy '{self.p['policy']}' returned {action.tolist()} "
                                        f"for seed={state.seed} step={state.step}")
        return action

    def explore(self, clean: np.ndarray, state: cdr.CrowdStateData) -> np.ndarray:
        """The executed command: the clean one plus the episode's noise of this step (snce_nav.sim.noise)."""
        rows = self.noise_rows
        if rows is None or not 0 <= state.step < len(rows):
            return clean
        return noisy_action(clean, rows[state.step], state.robot_v_pref, self.config.kinematics)

    def publish_expert(self, action: np.ndarray, stamp_ns: int | None) -> None:
        """The clean command on expert/cmd_vel (TwistStamped in FRAME_ID, stamped with the state it answers)."""
        if self.pub_expert is None or stamp_ns is None:
            return
        lx, ly, az = (float(v) for v in actions_to_twists(action[None], self.config.kinematics, self.config.dt)[0])
        self.pub_expert.publish(cdr.encode_twist_stamped(stamp_ns, FRAME_ID, lx, ly, az))

    def publish(self, action: np.ndarray, stamp_ns: int | None) -> None:
        """A simulator action as the crowd_state interface's world-frame command (frame FRAME_ID)."""
        if self.pub_cmd is None:
            return
        if stamp_ns is not None:
            self.answered_ns = stamp_ns
        self.publish_twist(actions_to_twists(action[None], self.config.kinematics, self.config.dt)[0], stamp_ns,
                           FRAME_ID)

    def publish_body(self, twist: np.ndarray, stamp_ns: int | None) -> None:
        """A body-frame command (REP-103): TwistStamped in ``base_frame``, or Twist."""
        self.publish_twist(twist, stamp_ns, self.p["base_frame"])

    def publish_twist(self, twist: np.ndarray, stamp_ns: int | None, frame_id: str) -> None:
        """(linear.x, linear.y, angular.z) on cmd_vel: TwistStamped in ``frame_id`` (stamped ``stamp_ns``, else
        now), or Twist."""
        if self.pub_cmd is None:
            return
        lx, ly, az = (float(v) for v in twist)
        if self.stamped:
            stamp = self.get_clock().now().nanoseconds if stamp_ns is None else stamp_ns
            self.pub_cmd.publish(cdr.encode_twist_stamped(stamp, frame_id, lx, ly, az))
        else:
            self.pub_cmd.publish(cdr.encode_twist(lx, ly, az))

    # ------------------------------------------------------------------------ watchdog and figures
    def watchdog(self) -> None:
        if self.standard is not None:  # the standard interface watches its own inputs
            return
        if self.active and self.watchdog_state.due(time.monotonic()):
            self.sim_time.reset()  # the simulator went away; a restarted one starts its clock again
            self.warn("no state", f"no fresh {names.CROWD_STATE} for {self.stale_ns / 1e9:g}s of wall time: "
                                  "zero velocity")
            self.stop()

    def figures(self) -> dict:
        return {"policy": self.p["policy"], "decisions": self.decisions, "zero_replies": self.zero_replies,
                "clamped": self.clamped, **self.latency.summary_ms()}

    def log_latency(self, final: bool = False) -> None:
        """The latency line: periodically only when decisions came since the last one (an idle node stays
        quiet), and at shutdown (``final``) whenever there were any."""
        if self.latency.count and (final or self.latency.count != self._logged_decisions):
            self._logged_decisions = self.latency.count
            f = self.figures()
            self.get_logger().info(f"decision latency p50={f['latency_p50_ms']:.3f} ms "
                                   f"p99={f['latency_p99_ms']:.3f} ms over {f['decisions']} decisions")

    def close(self) -> None:
        self.log_latency(final=True)
        if self.p["stats_file"]:
            Path(self.p["stats_file"]).write_text(json.dumps(self.figures(), indent=1) + "\n", encoding="utf-8")


main = node_main(PolicyNode)


if __name__ == "__main__":
    main()
