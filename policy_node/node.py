"""policy_node: a snce_nav policy on the ROS graph. Subscribes crowd/state, publishes cmd_vel.

Every state gets exactly one command in reply (the lockstep simulator counts on it). The watchdog: a state
that does not decode, holds NaN/inf or impossible values, or is older than ``stale_after`` (default 2 dt,
measured on the node's clock, i.e. sim time with use_sim_time) is answered with zero velocity and a
throttled warning; so is a policy that raises. When no fresh state has come for ``stale_after``, one zero
command is sent (the robot stops). The node never dies of bad input.

Decision latency (state received -> command published, wall clock) is logged as p50/p99 every
``latency_log_period`` seconds and at shutdown, and written to ``stats_file`` (JSON) when that is set.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from snce_nav_msgs.msg import CrowdState

from snce_nav.data.conventions import FRAME_ID, actions_to_twists
from snce_nav.policies.registry import make_policy
from snce_nav.ros import cdr, names, qos
from snce_nav.ros.convert import human_next_velocities, observation_from_state
from snce_nav.ros.errors import MalformedMessageError
from snce_nav.ros.latency import LatencyStats
from snce_nav.ros.params import POLICY_NODE_DEFAULTS, declare_parameters, declare_sim_config


def check_state(state: cdr.CrowdStateData) -> None:
    """Raise MalformedMessageError unless the state is usable by a policy."""
    if not np.isfinite(state.robot).all():
        raise MalformedMessageError(f"CrowdState seed={state.seed} step={state.step}: robot holds NaN/inf")
    if not np.isfinite(state.humans).all():
        bad = np.argwhere(~np.isfinite(state.humans))[0]
        raise MalformedMessageError(
            f"CrowdState seed={state.seed} step={state.step}: humans[{bad[0]}] holds NaN/inf (column {bad[1]})")
    if state.robot_radius <= 0 or state.robot_v_pref <= 0:
        raise MalformedMessageError(f"CrowdState seed={state.seed} step={state.step}: robot radius "
                                    f"{state.robot_radius} / v_pref {state.robot_v_pref} must be > 0")
    if len(state.humans) and (state.human_radius <= 0).any():
        raise MalformedMessageError(f"CrowdState seed={state.seed} step={state.step}: a human radius is <= 0")


class PolicyNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("policy_node", **kwargs)
        self.config = declare_sim_config(self)
        p = declare_parameters(self, POLICY_NODE_DEFAULTS)
        self.p = p
        self.policy = make_policy(p["policy"], p["checkpoint"] or None)
        self.stamped = p["enable_stamped_cmd_vel"]
        # stale_after > 0: seconds; 0: 2 dt; < 0: no staleness check (lockstep evaluation without /clock)
        self.stale_ns = round((p["stale_after"] or 2 * self.config.dt) * 1e9) if p["stale_after"] >= 0 else None
        self.episode_id: int | None = None
        self.last_fresh_ns: int | None = None  # node-clock time of the last good state
        self.stopped = True
        self.latency = LatencyStats()
        self.decisions = 0
        self.zero_replies = 0
        self._warned: dict[str, float] = {}
        self.warm_up()

        cmd_type = TwistStamped if self.stamped else Twist
        self.pub_cmd = self.create_publisher(cmd_type, names.CMD_VEL, qos.reliable(qos.COMMAND_DEPTH))
        state_sub = self.create_subscription(CrowdState, names.CROWD_STATE, self.on_state,
                                             qos.reliable(qos.COMMAND_DEPTH), raw=True)
        # served by snce_nav.ros.spin.FastSpinner; with use_sim_time, so is rclpy's /clock subscription
        self.hot_subscriptions = [state_sub] + [s for s in self.subscriptions if s.topic_name == names.CLOCK]
        if self.stale_ns is not None:
            self.create_timer(self.stale_ns / 1e9, self.watchdog)  # node clock: sim time under use_sim_time
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(p["latency_log_period"], self.log_latency, clock=steady)
        privileged = " (privileged: human next velocities recomputed from the state)" \
            if getattr(self.policy, "privileged", False) else ""
        stale = "never stale" if self.stale_ns is None else f"stale after {self.stale_ns / 1e9:g}s"
        self.get_logger().info(f"policy '{p['policy']}'{privileged}, {stale}")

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
        t0 = time.perf_counter()
        stamp_ns = None
        stage = "undecodable"  # what went wrong, for the throttled warning
        try:
            state = cdr.decode_crowd_state(data)
            stamp_ns = state.stamp_ns
            stage = "invalid"
            check_state(state)
            now = self.get_clock().now().nanoseconds
            if self.stale_ns is not None and now - state.stamp_ns > self.stale_ns:
                stage = "stale"
                raise MalformedMessageError(
                    f"CrowdState seed={state.seed} step={state.step} is stale: "
                    f"{(now - state.stamp_ns) / 1e9:.3f}s old, limit {self.stale_ns / 1e9:g}s")
            stage = "policy"
            action = self.decide(state)
        except Exception as err:  # the watchdog: any failure answers zero velocity, never a crash
            self.zero_replies += 1
            self.warn(stage, f"{err}; zero velocity")
            self.publish(np.zeros(2), stamp_ns)
            return
        self.publish(action, stamp_ns)
        self.last_fresh_ns, self.stopped = self.get_clock().now().nanoseconds, False
        self.decisions += 1
        self.latency.add(time.perf_counter() - t0)

    def warn(self, kind: str, text: str, period: float = 1.0) -> None:
        """A warning at most once per ``period`` seconds per kind (rclpy's own throttling is per call site
        and costs a stack inspection even when it stays silent)."""
        now = time.monotonic()
        if now - self._warned.get(kind, -math.inf) >= period:
            self._warned[kind] = now
            self.get_logger().warn(text)

    def decide(self, state: cdr.CrowdStateData) -> np.ndarray:
        if state.episode_id != self.episode_id or state.step == 0:
            self.policy.reset(self.config, 1)
            self.episode_id = state.episode_id
        obs = observation_from_state(state, self.config.dt)
        if getattr(self.policy, "privileged", False):
            obs.human_next_vel = human_next_velocities(self.config, state)
        action = np.asarray(self.policy.act(obs), dtype=np.float64).reshape(-1)[:2]
        if not np.isfinite(action).all():
            raise MalformedMessageError(f"policy '{self.p['policy']}' returned {action.tolist()} "
                                        f"for seed={state.seed} step={state.step}")
        return action

    def publish(self, action: np.ndarray, stamp_ns: int | None) -> None:
        lx, ly, az = actions_to_twists(action[None], self.config.kinematics, self.config.dt)[0]
        if self.stamped:
            stamp = self.get_clock().now().nanoseconds if stamp_ns is None else stamp_ns
            self.pub_cmd.publish(cdr.encode_twist_stamped(stamp, FRAME_ID, lx, ly, az))
        else:
            self.pub_cmd.publish(cdr.encode_twist(lx, ly, az))

    # ------------------------------------------------------------------------ watchdog and figures
    def watchdog(self) -> None:
        if self.stopped or self.last_fresh_ns is None:
            return
        if self.get_clock().now().nanoseconds - self.last_fresh_ns > self.stale_ns:
            self.stopped = True
            self.warn("no state", f"no fresh {names.CROWD_STATE} for {self.stale_ns / 1e9:g}s: zero velocity")
            self.publish(np.zeros(2), None)

    def figures(self) -> dict:
        return {"policy": self.p["policy"], "decisions": self.decisions, "zero_replies": self.zero_replies,
                **self.latency.summary_ms()}

    def log_latency(self) -> None:
        if self.latency.count:
            f = self.figures()
            self.get_logger().info(f"decision latency p50={f['latency_p50_ms']:.3f} ms "
                                   f"p99={f['latency_p99_ms']:.3f} ms over {f['decisions']} decisions")

    def close(self) -> None:
        self.log_latency()
        if self.p["stats_file"]:
            Path(self.p["stats_file"]).write_text(json.dumps(self.figures(), indent=1) + "\n", encoding="utf-8")


def main(args: list[str] | None = None) -> None:
    from snce_nav.ros.spin import run_node

    run_node(PolicyNode, args)


if __name__ == "__main__":
    main()
