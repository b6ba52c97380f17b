"""The scene as a ``visualization_msgs/MarkerArray`` for RViz and Foxglove (sim_node's ``crowd/markers``).

One array per published scene, in the state's frame (``map``) and stamp:

- ``robot`` (id 0): a cylinder of the robot's diameter, blue;
- ``heading`` (id 1): an arrow of the robot's velocity (its heading when it stands still), 1 m per m/s;
- ``goal`` (id 2): a flat red disc of the robot's diameter at its goal;
- ``humans`` (ids 0..N-1): a cylinder of each human's diameter, orange;
- ``human_velocity`` (ids 0..N-1): an arrow of each human's velocity.

At step 0 of an episode the array begins with a DELETEALL marker, so markers of the previous episode (a
different number of humans, say) do not linger. Heights are small and fixed (0.1 m cylinders at z = 0.05)
because the simulator is planar.
"""
from __future__ import annotations

import math

from snce_nav.ros.cdr import CrowdStateData

HEIGHT = 0.1  # m, cylinder height of the planar agents
ROBOT_RGBA = (0.12, 0.47, 0.71, 0.9)
GOAL_RGBA = (0.84, 0.15, 0.16, 0.6)
HUMAN_RGBA = (1.0, 0.5, 0.05, 0.8)
ARROW_RGBA = (0.2, 0.2, 0.2, 0.9)


def _header(marker, state: CrowdStateData) -> None:
    marker.header.frame_id = state.frame_id
    marker.header.stamp.sec, marker.header.stamp.nanosec = divmod(int(state.stamp_ns), 10**9)


def _disc(Marker, state: CrowdStateData, ns: str, ident: int, x: float, y: float, diameter: float,
          rgba: tuple[float, float, float, float], height: float = HEIGHT):
    m = Marker()
    _header(m, state)
    m.ns, m.id, m.type, m.action = ns, ident, Marker.CYLINDER, Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = float(x), float(y), height / 2
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = float(diameter)
    m.scale.z = float(height)
    m.color.r, m.color.g, m.color.b, m.color.a = rgba
    return m


def _arrow(Marker, Point, state: CrowdStateData, ns: str, ident: int, x: float, y: float, dx: float, dy: float):
    m = Marker()
    _header(m, state)
    m.ns, m.id, m.type, m.action = ns, ident, Marker.ARROW, Marker.ADD
    m.pose.orientation.w = 1.0
    start, end = Point(), Point()
    start.x, start.y, start.z = float(x), float(y), HEIGHT
    end.x, end.y, end.z = float(x + dx), float(y + dy), HEIGHT
    m.points = [start, end]
    m.scale.x, m.scale.y, m.scale.z = 0.05, 0.1, 0.1  # shaft diameter, head diameter, head length
    m.color.r, m.color.g, m.color.b, m.color.a = ARROW_RGBA
    return m


def scene_markers(state: CrowdStateData):
    """The MarkerArray of one crowd state (see the module docstring for its contents)."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    markers = []
    if state.step == 0:
        clear = Marker()
        _header(clear, state)
        clear.action = Marker.DELETEALL
        markers.append(clear)
    (px, py), (vx, vy) = state.robot_pos, state.robot_vel
    diameter = 2 * state.robot_radius
    markers.append(_disc(Marker, state, "robot", 0, px, py, diameter, ROBOT_RGBA))
    if math.hypot(vx, vy) > 1e-9:
        dx, dy = vx, vy
    else:  # standing still: show the heading, half a metre long
        dx, dy = 0.5 * math.cos(state.robot_theta), 0.5 * math.sin(state.robot_theta)
    markers.append(_arrow(Marker, Point, state, "heading", 1, px, py, dx, dy))
    gx, gy = state.robot_goal
    markers.append(_disc(Marker, state, "goal", 2, gx, gy, diameter, GOAL_RGBA, height=0.02))
    for i, (pos, vel, radius) in enumerate(zip(state.human_pos, state.human_vel, state.human_radius)):
        markers.append(_disc(Marker, state, "humans", i, pos[0], pos[1], 2 * radius, HUMAN_RGBA))
        markers.append(_arrow(Marker, Point, state, "human_velocity", i, pos[0], pos[1], vel[0], vel[1]))
    array = MarkerArray()
    array.markers = markers
    return array


class MarkerThrottle:
    """Publish markers at most ``rate`` times per second of wall time (plus every step 0): a viewer needs
    no more, and a lockstep graph stepping at a kHz should not pay for them. ``rate`` <= 0 turns them off."""

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate if rate > 0 else math.inf
        self.last = -math.inf

    def due(self, now: float, step: int) -> bool:
        if self.period == math.inf:
            return False
        if step == 0 or now - self.last >= self.period:
            self.last = now
            return True
        return False


def main(argv=None) -> int:
    """``python -m snce_nav.ros.markers --png OUT``: draw the markers sim_node publishes for one scene."""
    import argparse

    import numpy as np

    from snce_nav.eval.plot import plot_scene_markers
    from snce_nav.policies.registry import make_policy
    from snce_nav.ros.convert import state_from_sim
    from snce_nav.sim.config import SimConfig
    from snce_nav.sim.crowd_sim import CrowdSim

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--png", required=True, help="where to write the picture")
    parser.add_argument("--seed", type=int, default=1000, help="case seed (test cases start at 1000)")
    parser.add_argument("--steps", type=int, default=16, help="steps of the ORCA robot before the picture")
    args = parser.parse_args(argv)
    config = SimConfig()
    sim, policy = CrowdSim(config), make_policy("orca")
    obs = sim.reset([args.seed])
    policy.reset(config, 1)
    for _ in range(args.steps):
        if sim.done[0]:
            break
        obs, _ = sim.step(np.asarray(policy.act(obs), dtype=np.float64))
    state = state_from_sim(sim, 0, episode_id=0, stamp_ns=int(sim.steps[0]) * round(config.dt * 1e9))
    out = plot_scene_markers(scene_markers(state).markers, args.png,
                             title=f"crowd/markers, seed {args.seed}, step {int(sim.steps[0])}")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
