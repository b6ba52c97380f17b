"""What policy_node checks around each decision, as plain classes (no rclpy): the state's sanity bounds,
the speed limit of the command, the staleness of a state on the simulator's time base and the wall-clock
watchdog that stops the robot when the states cease.

- ``check_state``: a state a policy can use holds finite numbers, positive radii and v_pref, and stays within
  ``Bounds`` (speeds, v_pref, coordinates, radii); otherwise MalformedMessageError naming the field.
- ``clamp_speed``: the command never asks for more than the robot's v_pref (holonomic: the velocity's norm,
  unicycle: |v|). Commands within ``SPEED_TOLERANCE`` (10 %) of v_pref pass unchanged (ORCA overshoots it
  by up to 5 %, in process too), so a policy is answered bit for bit as in process; faster ones are scaled
  down to v_pref. sim_node applies the same function to the commands it receives.
- ``SimTime``: the newest sim time seen (state stamps, and the node's ROS clock under use_sim_time); a
  state more than ``stale_after`` behind it is stale. This needs no shared clock between the nodes, so
  policy_node judges sim-stamped states correctly with or without use_sim_time.
- ``Watchdog``: wall-clock (steady) time since the last fresh state; when it passes ``stale_after`` it
  fires once (one zero command), and again only after a fresh state. It works whatever the time source:
  sim time stops with the simulator, wall time does not.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from snce_nav.sim.config import Kinematics
from snce_nav.ros import cdr
from snce_nav.ros.errors import MalformedMessageError

# Relative margin over v_pref that a command may have untouched, in sim_node and policy_node alike. ORCA itself
# (RVO2's arithmetic, bit for bit, in process too) overshoots v_pref where its third linear program runs: on the
# 600 val and test cases 4,959 of 28,167 ORCA robot commands are above v_pref, 5 by more than 1e-4, one by
# 5.1 % (val case 1). Episodes through ROS must equal the in-process ones, so the margin is 10 %; anything
# faster (a bad policy, 1e6 m/s) is scaled down to v_pref itself.
SPEED_TOLERANCE = 0.1


@dataclasses.dataclass(frozen=True)
class Bounds:
    """The sane range of a state's values (policy_node's max_* parameters)."""

    max_speed: float = 20.0  # m/s, robot and human velocities (norm)
    max_v_pref: float = 10.0  # m/s
    max_position: float = 1000.0  # m, every position and goal coordinate
    max_radius: float = 10.0  # m


def check_state(state: cdr.CrowdStateData, bounds: Bounds | None = None) -> None:
    """Raise MalformedMessageError unless the state is usable by a policy (and within ``bounds``)."""
    where = f"CrowdState seed={state.seed} step={state.step}"
    if not np.isfinite(state.robot).all():
        raise MalformedMessageError(f"{where}: robot holds NaN/inf")
    if not np.isfinite(state.humans).all():
        bad = np.argwhere(~np.isfinite(state.humans))[0]
        raise MalformedMessageError(f"{where}: humans[{bad[0]}] holds NaN/inf (column {bad[1]})")
    if state.robot_radius <= 0 or state.robot_v_pref <= 0:
        raise MalformedMessageError(f"{where}: robot radius {state.robot_radius} / v_pref {state.robot_v_pref} "
                                    "must be > 0")
    n = len(state.humans)
    if n and (state.human_radius <= 0).any():
        raise MalformedMessageError(f"{where}: a human radius is <= 0")
    if bounds is None or _within(state, bounds):
        return
    checks = [("robot speed", np.hypot(*state.robot_vel), bounds.max_speed, "max_speed"),
              ("robot v_pref", state.robot_v_pref, bounds.max_v_pref, "max_v_pref"),
              ("robot radius", state.robot_radius, bounds.max_radius, "max_radius"),
              ("robot position", np.abs(state.robot_pos).max(), bounds.max_position, "max_position"),
              ("robot goal", np.abs(state.robot_goal).max(), bounds.max_position, "max_position")]
    if n:
        checks += [("human speed", np.hypot(state.human_vel[:, 0], state.human_vel[:, 1]), bounds.max_speed,
                    "max_speed"),
                   ("human v_pref", state.human_v_pref, bounds.max_v_pref, "max_v_pref"),
                   ("human radius", state.human_radius, bounds.max_radius, "max_radius"),
                   ("human position", np.abs(state.human_pos).max(axis=1), bounds.max_position, "max_position"),
                   ("human goal", np.abs(state.human_goal).max(axis=1), bounds.max_position, "max_position")]
    for label, values, limit, param in checks:
        values = np.atleast_1d(values)
        if (values > limit).any():
            i = int(np.argmax(values))
            which = f"{label}" if label.startswith("robot") else f"{label} of humans[{i}]"
            raise MalformedMessageError(f"{where}: {which} {float(values[i]):g} exceeds {param}={limit:g}")


def _within(state: cdr.CrowdStateData, b: Bounds) -> bool:
    """The fast path of the bounds check (a few microseconds); the detailed one names what is out."""
    x, y, _, vx, vy, _, radius, v_pref, _, gx, gy, _ = state.robot.tolist()
    if not (vx * vx + vy * vy <= b.max_speed ** 2 and v_pref <= b.max_v_pref and radius <= b.max_radius
            and max(abs(x), abs(y), abs(gx), abs(gy)) <= b.max_position):
        return False
    h = state.humans
    if not len(h):
        return True
    limits = _limits_row(b)
    return bool((np.abs(h) <= limits).all() and ((h[:, 3] ** 2 + h[:, 4] ** 2) <= b.max_speed ** 2).all())


_LIMITS: dict[Bounds, np.ndarray] = {}


def _limits_row(b: Bounds) -> np.ndarray:
    """Per-column limits of an agent row (``cdr.agent_row``'s layout): |position|, |goal|, radius, v_pref."""
    row = _LIMITS.get(b)
    if row is None:
        inf = np.inf
        row = np.array([b.max_position, b.max_position, inf, inf, inf, inf, b.max_radius, b.max_v_pref, inf,
                        b.max_position, b.max_position, inf])
        _LIMITS[b] = row
    return row


def clamp_speed(action: np.ndarray, v_pref: float, kinematics: Kinematics | str) -> tuple[np.ndarray, bool]:
    """(action limited to speed ``v_pref``, whether it was changed). Holonomic (vx, vy): scaled down to norm
    v_pref; unicycle (v, rotation): v clipped to [-v_pref, v_pref], rotation kept."""
    limit = v_pref * (1.0 + SPEED_TOLERANCE)
    if Kinematics(kinematics) is Kinematics.HOLONOMIC:
        speed = float(np.hypot(action[0], action[1]))
        if speed <= limit:
            return action, False
        return action * (v_pref / speed), True
    if abs(float(action[0])) <= limit:
        return action, False
    out = np.array(action, dtype=np.float64)
    out[0] = np.copysign(v_pref, out[0])
    return out, True


class SimTime:
    """The newest sim time seen; a state whose stamp lags it by more than ``stale_ns`` is stale."""

    def __init__(self, stale_ns: int | None) -> None:
        self.stale_ns = stale_ns
        self.newest_ns: int | None = None

    def observe(self, stamp_ns: int) -> None:
        if self.newest_ns is None or stamp_ns > self.newest_ns:
            self.newest_ns = stamp_ns

    def age_ns(self, stamp_ns: int, clock_ns: int | None = None) -> int:
        """How far ``stamp_ns`` lags the newest sim time (``clock_ns``: the ROS clock, if it follows /clock)."""
        newest = max(v for v in (self.newest_ns, clock_ns, stamp_ns) if v is not None)
        return newest - stamp_ns

    def stale(self, stamp_ns: int, clock_ns: int | None = None) -> bool:
        return self.stale_ns is not None and self.age_ns(stamp_ns, clock_ns) > self.stale_ns

    def reset(self) -> None:
        """Forget the sim time (the simulator went away; a restarted one starts again at 0)."""
        self.newest_ns = None


class Watchdog:
    """Fires once when ``limit_s`` of wall time passed since the last fresh state (``fresh``)."""

    def __init__(self, limit_s: float | None) -> None:
        self.limit_s = limit_s
        self.last_fresh: float | None = None
        self.fired = True  # nothing to stop before the first fresh state

    def fresh(self, now: float) -> None:
        self.last_fresh, self.fired = now, False

    def due(self, now: float) -> bool:
        """True once per silence longer than ``limit_s`` (the caller then sends its zero command)."""
        if self.limit_s is None or self.fired or self.last_fresh is None:
            return False
        if now - self.last_fresh > self.limit_s:
            self.fired = True
            return True
        return False
