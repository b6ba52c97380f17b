"""The standard robot interface, as plain functions and classes (no rclpy): what policy_node and sim_node
exchange with ``interface:=standard`` instead of ``snce_nav_msgs/CrowdState``.

Topics (relative names, so a namespace or a remap moves them; ``names``):

- ``odom`` (nav_msgs/Odometry): the robot's pose in the global frame (``global_frame``, default ``odom``,
  REP-105) and its twist in the body frame (``child_frame_id``, default ``base_link``, REP-103);
- ``goal_pose`` (geometry_msgs/PoseStamped, in the global frame): where to go; RViz's "2D Goal Pose" and
  Nav2 publish there;
- ``plan`` (nav_msgs/Path, optional): a global plan; the policy's goal becomes the plan's point
  ``plan_lookahead`` metres ahead of the robot along it (``lookahead_goal``);
- ``people`` (geometry_msgs/PoseArray, positions in the global frame; or people_msgs/People with a
  velocity per person): the people in view. A PoseArray carries no velocities, so ``PeopleTracker``
  estimates them;
- ``cmd_vel`` (geometry_msgs/TwistStamped with frame ``base_link``, or Twist): a body-frame command,
  REP-103: ``linear.x`` forward, ``linear.y`` left (holonomic), ``angular.z`` counter-clockwise.

The simulator's actions are world-frame (vx, vy) for a holonomic robot and (v, rotation per step) for a
unicycle; ``action_to_body`` and ``body_to_action`` map them to and from body-frame twists exactly (for a
holonomic robot the body frame turns with the robot's heading, which CrowdSim keeps at its start value,
facing the goal).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from snce_nav.data.robot_frames import (  # noqa: F401 (re-exported: the interface's frames and tracker)
    PeopleTracker,
    action_to_body,
    body_to_action,
    quaternion_of,
    to_body,
    to_world,
    yaw_of,
)

GLOBAL_FRAME = "odom"
BASE_FRAME = "base_link"


# ---------------------------------------------------------------------------------------- goal from a plan
def lookahead_goal(path: np.ndarray, robot: np.ndarray, lookahead: float) -> np.ndarray:
    """The point ``lookahead`` metres along ``path`` (P, 2) ahead of the path point nearest the robot (the
    path's end when it is shorter): the carrot a local policy steers to while a global plan goes around
    walls."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(path) == 1:
        return path[0].copy()
    nearest = int(np.argmin(np.hypot(*(path - robot).T)))
    left = float(lookahead)
    for a, b in zip(path[nearest:-1], path[nearest + 1:]):
        seg = float(np.hypot(*(b - a)))
        if seg >= left:
            return a + (b - a) * (left / seg if seg > 0 else 0.0)
        left -= seg
    return path[-1].copy()


# ---------------------------------------------------------------------------------------- command limits
@dataclass
class CommandLimiter:
    """Bounds a body-frame command: speeds (``max_linear`` on the linear vector, ``max_angular``) and
    accelerations from the previous command (``max_linear_accel``, ``max_angular_accel``; <= 0: none)."""

    max_linear: float
    max_angular: float
    max_linear_accel: float = 0.0
    max_angular_accel: float = 0.0
    _last: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self) -> None:
        self._last = np.zeros(3)

    def limit(self, twist: np.ndarray, dt: float) -> tuple[np.ndarray, bool]:
        """(the bounded twist (lx, ly, az), whether anything was cut)."""
        out = np.asarray(twist, dtype=np.float64).copy()
        cut = False
        speed = math.hypot(out[0], out[1])
        if speed > self.max_linear:
            out[:2] *= self.max_linear / speed
            cut = True
        if abs(out[2]) > self.max_angular:
            out[2] = math.copysign(self.max_angular, out[2])
            cut = True
        if self.max_linear_accel > 0 and dt > 0:
            step = out[:2] - self._last[:2]
            norm = math.hypot(step[0], step[1])
            if norm > self.max_linear_accel * dt:
                out[:2] = self._last[:2] + step * (self.max_linear_accel * dt / norm)
                cut = True
        if self.max_angular_accel > 0 and dt > 0:
            change = out[2] - self._last[2]
            if abs(change) > self.max_angular_accel * dt:
                out[2] = self._last[2] + math.copysign(self.max_angular_accel * dt, change)
                cut = True
        self._last = out.copy()
        return out, cut


__all__ = ["BASE_FRAME", "GLOBAL_FRAME", "CommandLimiter", "PeopleTracker", "action_to_body", "body_to_action",
           "lookahead_goal", "quaternion_of", "to_body", "to_world", "yaw_of"]


# ---------------------------------------------------------------------------------------- the controller
@dataclass
class StandardSettings:
    """policy_node's parameters of the standard interface (``snce_nav.ros.params``, POLICY_NODE_DEFAULTS)."""

    global_frame: str = GLOBAL_FRAME
    person_radius: float = 0.3
    people_velocity_alpha: float = 1.0
    people_gate: float = 1.0
    plan_lookahead: float = 2.0
    goal_tolerance: float = 0.3
    input_timeout: float = 0.5
    max_position: float = 1000.0
    max_speed: float = 20.0

    @classmethod
    def from_parameters(cls, p: dict) -> "StandardSettings":
        return cls(**{k: p[k] for k in cls.__dataclass_fields__ if k in p})


@dataclass
class _Input:
    stamp: float  # s, the message's header stamp
    received: float  # s of wall time (monotonic)


class StandardController:
    """The decisions of policy_node with the standard interface, without rclpy: the node hands each input
    message over as plain numbers (``odom``, ``goal``, ``plan``, ``people``) and asks for a command
    (``decide``), which is zero, with the reason, whenever an input is missing, stale, in another frame or
    insane. Every check names the topic and the field.

    The policy sees the robot as CrowdSim does: position, world velocity (odom's body twist turned by the
    heading), heading wrapped to [0, 2 pi), the configured radius and v_pref; time since the episode began,
    which is the later of the goal's stamp and the last jump of the robot's pose (more than ``JUMP`` metres
    between two odom messages: a relocalization, or the simulator's next episode); people with
    ``person_radius`` and their velocities (given, or ``PeopleTracker``'s). A new goal (a goal_pose with a
    new stamp) or a jump starts a new episode: the policy is reset and the tracker forgets its tracks.
    """

    JUMP = 1.0  # m between two odom messages: a new episode or a relocalization

    def __init__(self, config, settings: StandardSettings) -> None:
        self.config = config
        self.s = settings
        self.tracker = PeopleTracker(gate=settings.people_gate, alpha=settings.people_velocity_alpha,
                                     max_age=max(1.0, 4 * config.dt))
        self.robot: np.ndarray | None = None  # x, y, yaw, world vx, vy
        self.odom: _Input | None = None
        self.goal: np.ndarray | None = None
        self.goal_in: _Input | None = None
        self.plan: np.ndarray | None = None
        self.people_pos = np.zeros((0, 2))
        self.people_vel = np.zeros((0, 2))
        self.people_in: _Input | None = None
        self.origin: float | None = None  # s: the episode's start (see the class docstring)
        self.new_episode = True
        self.reason: str | None = "no odom yet"

    # ---- inputs: each returns None, or the reason the message was refused (the caller warns)
    def _frame(self, topic: str, frame: str) -> str | None:
        if frame != self.s.global_frame:
            return (f"{topic}: frame_id '{frame}' is not global_frame '{self.s.global_frame}' (no tf: publish "
                    f"{topic} in {self.s.global_frame}, or set global_frame)")
        return None

    def _finite(self, topic: str, **fields: float) -> str | None:
        for name, value in fields.items():
            v = np.asarray(value, dtype=np.float64)
            if not np.isfinite(v).all():
                return f"{topic}: {name} is not finite ({v.tolist()})"
            if name.startswith(("position", "pose", "x", "y")) and (np.abs(v) > self.s.max_position).any():
                return f"{topic}: {name} = {v.tolist()} lies beyond max_position {self.s.max_position:g} m"
            if name.startswith(("twist", "velocity")) and (np.abs(v) > self.s.max_speed).any():
                return f"{topic}: {name} = {v.tolist()} is faster than max_speed {self.s.max_speed:g} m/s"
        return None

    def _stale(self, topic: str, stamp: float, got: "_Input | None", now: float) -> str | None:
        """A message stamped more than input_timeout before the newest one of its topic, while that one is
        recent (a replay, a lagging driver), is stale; once the newest is input_timeout old (wall clock), a
        new timeline is taken (a restarted simulator or driver counts from zero again)."""
        if got is not None and stamp < got.stamp - self.s.input_timeout and now - got.received <= self.s.input_timeout:
            return (f"{topic}: stamp {stamp:.3f} s is {got.stamp - stamp:.3f} s older than the newest {topic} "
                    f"(input_timeout {self.s.input_timeout:g} s): stale")
        return None

    def on_odom(self, stamp: float, frame: str, x: float, y: float, yaw: float, body_vx: float, body_vy: float,
                now: float) -> str | None:
        bad = self._frame("odom", frame) or self._finite("odom", position=[x, y], pose_yaw=[yaw],
                                                         twist_linear=[body_vx, body_vy]) \
            or self._stale("odom", stamp, self.odom, now)
        if bad:
            return bad
        theta = yaw % (2 * math.pi)
        vx, vy = to_world(body_vx, body_vy, yaw)
        if self.robot is None or math.hypot(x - self.robot[0], y - self.robot[1]) > self.JUMP:
            self.new_episode = True
            self.origin = stamp
            self._restart_tracks(stamp)
        self.robot = np.array([x, y, theta, vx, vy])
        self.odom = _Input(stamp, now)
        return None

    def on_goal(self, stamp: float, frame: str, x: float, y: float, now: float) -> str | None:
        bad = self._frame("goal_pose", frame) or self._finite("goal_pose", position=[x, y])
        if bad:
            return bad
        if self.goal_in is None or stamp != self.goal_in.stamp:  # a new goal: a new episode
            self.origin = stamp if self.origin is None else max(self.origin, stamp)
            self.new_episode = True
            self._restart_tracks(stamp)
        self.goal, self.goal_in = np.array([x, y]), _Input(stamp, now)
        self.plan = None  # a new goal outdates the plan to the old one
        return None

    def _restart_tracks(self, since: float) -> None:
        """A new episode from ``since`` on: the tracker forgets its tracks, and people seen since then (their
        message may come before the odom or goal that tells) start at rest."""
        self.tracker.reset()
        if self.people_in is not None and self.people_in.stamp >= since:
            self.people_vel = self.tracker.update(self.people_pos, self.people_in.stamp)

    def on_plan(self, frame: str, points: np.ndarray, now: float) -> str | None:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        bad = self._frame("plan", frame) or self._finite("plan", position=points)
        if bad:
            return bad
        self.plan = points if len(points) else None
        return None

    def on_people(self, stamp: float, frame: str, positions: np.ndarray, velocities: np.ndarray | None,
                  now: float) -> str | None:
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        fields = {"position": positions}
        if velocities is not None:
            fields["velocity"] = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
        bad = self._frame("people", frame) or self._finite("people", **fields) \
            or self._stale("people", stamp, self.people_in, now)
        if bad:
            return bad
        tracked = self.tracker.update(positions, stamp)
        self.people_pos = positions
        self.people_vel = tracked if velocities is None else fields["velocity"]
        self.people_in = _Input(stamp, now)
        return None

    # ---- decisions
    def goal_point(self) -> np.ndarray:
        """The goal given to the policy: the plan's lookahead point when a plan is in, else goal_pose."""
        if self.plan is not None:
            return lookahead_goal(self.plan, self.robot[:2], self.s.plan_lookahead)
        return self.goal

    def zero_reason(self, now: float) -> str | None:
        """Why the command must be zero now (None: decide)."""
        for topic, got in (("odom", self.odom), ("people", self.people_in)):
            if got is None:
                return f"no {topic} yet"
            if now - got.received > self.s.input_timeout:
                return f"{topic} is {now - got.received:.2f} s old (input_timeout {self.s.input_timeout:g} s)"
        if self.goal is None:
            return "no goal_pose yet"
        if math.hypot(*(self.goal - self.robot[:2])) <= self.s.goal_tolerance:
            return "goal reached"
        return None

    def observation(self):
        """The (B = 1) CrowdObservation of the latest inputs."""
        from snce_nav.sim.crowd_sim import CrowdObservation

        c, r = self.config, self.robot
        n = len(self.people_pos)
        t = max(0.0, self.odom.stamp - (self.origin if self.origin is not None else self.odom.stamp))
        return CrowdObservation(
            robot_pos=r[None, 0:2].copy(), robot_vel=r[None, 3:5].copy(), robot_theta=r[None, 2].copy(),
            robot_goal=self.goal_point()[None].astype(np.float64), robot_radius=np.array([c.robot_radius]),
            robot_v_pref=np.array([c.robot_v_pref]), human_pos=self.people_pos[None].copy(),
            human_vel=self.people_vel[None].copy(), human_radius=np.full((1, n), self.s.person_radius),
            human_mask=np.ones((1, n), dtype=bool), time=np.array([t]), active=np.ones(1, dtype=bool))

    def status(self, now: float) -> dict[str, str]:
        """What a user watching the diagnostics sees (key -> value)."""
        age = lambda got: "none" if got is None else f"{now - got.received:.3f}"  # noqa: E731
        out = {"odom_age_s": age(self.odom), "people_age_s": age(self.people_in), "goal_age_s": age(self.goal_in),
               "people_in_view": str(len(self.people_pos)), "plan": "yes" if self.plan is not None else "no"}
        if self.robot is not None and self.goal is not None:
            out["goal_distance_m"] = f"{math.hypot(*(self.goal - self.robot[:2])):.3f}"
        out["zero_reason"] = self.reason or ""
        return out


__all__ += ["StandardController", "StandardSettings"]
