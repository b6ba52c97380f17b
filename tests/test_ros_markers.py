"""The scene markers (visualization_msgs/MarkerArray) show the state they are built from."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("visualization_msgs")
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from snce_nav.ros.convert import state_from_sim  # noqa: E402
from snce_nav.ros.markers import MarkerThrottle, scene_markers  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402


def state_after(steps: int, config: SimConfig = SimConfig(randomize_attributes=True)):
    sim = CrowdSim(config)
    sim.reset([1007])
    for _ in range(steps):
        sim.step(np.array([[0.3, 0.4]]))
    return sim, state_from_sim(sim, 0, episode_id=3, stamp_ns=1_250_000_000 + steps)


def by_ns(array: MarkerArray) -> dict[str, list[Marker]]:
    out: dict[str, list[Marker]] = {}
    for m in array.markers:
        out.setdefault(m.ns, []).append(m)
    return out


def test_markers_place_every_agent_and_the_goal_at_their_positions_and_sizes():
    sim, state = state_after(5)
    groups = by_ns(scene_markers(state))
    assert sorted(groups) == ["goal", "heading", "human_velocity", "humans", "robot"]
    (robot,), (goal,) = groups["robot"], groups["goal"]
    assert (robot.pose.position.x, robot.pose.position.y) == tuple(sim.robot_pos[0])
    assert robot.scale.x == robot.scale.y == 2 * sim.robot_radius[0]
    assert (goal.pose.position.x, goal.pose.position.y) == tuple(sim.robot_goal[0])
    humans = sorted(groups["humans"], key=lambda m: m.id)
    assert [m.id for m in humans] == list(range(sim.human_pos.shape[1]))
    for m, pos, radius in zip(humans, sim.human_pos[0], sim.human_radius[0]):
        assert (m.pose.position.x, m.pose.position.y) == tuple(pos)
        assert m.scale.x == 2 * radius and m.type == Marker.CYLINDER
    for m, pos, vel in zip(sorted(groups["human_velocity"], key=lambda m: m.id), sim.human_pos[0], sim.human_vel[0]):
        start, end = m.points
        np.testing.assert_allclose([end.x - start.x, end.y - start.y], vel)
        assert (start.x, start.y) == tuple(pos)
    stamps = {(m.header.frame_id, m.header.stamp.sec, m.header.stamp.nanosec) for m in scene_markers(state).markers}
    assert stamps == {("map", 1, 250_000_005)}


def test_an_episode_start_clears_the_previous_episodes_markers_first():
    _, first = state_after(0)
    _, later = state_after(2)
    assert scene_markers(first).markers[0].action == Marker.DELETEALL
    assert all(m.action == Marker.ADD for m in scene_markers(later).markers)


def test_markers_survive_serialization():
    _, state = state_after(3)
    array = scene_markers(state)
    back = deserialize_message(serialize_message(array), MarkerArray)
    assert [(m.ns, m.id, m.pose.position.x) for m in back.markers] == [(m.ns, m.id, m.pose.position.x)
                                                                       for m in array.markers]


def test_the_throttle_passes_episode_starts_and_at_most_rate_per_second():
    throttle = MarkerThrottle(10.0)
    passed = [t for t in np.arange(0.0, 1.0, 0.01) if throttle.due(float(t), step=5)]
    assert len(passed) == 10
    assert throttle.due(0.995, step=0)  # an episode start always shows
    assert not any(MarkerThrottle(0.0).due(t, step=0) for t in (0.0, 5.0))
