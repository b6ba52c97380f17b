"""The standard robot interface's pieces without ROS: frames, the people tracker, the plan's carrot, the
command limits, and the controller's observation equal to the simulator's."""
import math

import numpy as np
import pytest

from snce_nav.ros.standard import (CommandLimiter, PeopleTracker, StandardController, StandardSettings,
                                   action_to_body, body_to_action, lookahead_goal, quaternion_of, to_body,
                                   yaw_of)
from snce_nav.sim.config import Kinematics, SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.policies.registry import make_policy


@pytest.mark.parametrize("kinematics", ["holonomic", "unicycle"])
def test_body_twists_round_trip_the_simulators_actions(kinematics):
    rng = np.random.default_rng(0)
    for _ in range(50):
        action, yaw = rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)
        twist = action_to_body(action, kinematics, yaw, 0.25)
        np.testing.assert_allclose(body_to_action(*twist, kinematics, yaw, 0.25), action, atol=1e-12)
        assert yaw_of(*quaternion_of(yaw)) == pytest.approx(yaw)
    # REP-103: heading north, a world velocity north is forward; west is left
    np.testing.assert_allclose(to_body(0.0, 1.0, math.pi / 2), (1.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(to_body(-1.0, 0.0, math.pi / 2), (0.0, 1.0), atol=1e-12)


def test_the_tracker_gives_crowdnavs_observed_velocities_from_positions_alone():
    """Fed the simulator's human positions step by step (shuffled, as a detector lists them), the tracker's
    velocities are the humans' observed velocities of CrowdSim exactly (the last step's displacement)."""
    config = SimConfig()
    sim = CrowdSim(config)
    obs = sim.reset([1003])
    policy = make_policy("orca")
    policy.reset(config, 1)
    tracker = PeopleTracker()
    rng = np.random.default_rng(1)
    for t in range(30):
        order = rng.permutation(config.human_num)
        vel = tracker.update(obs.human_pos[0, order], t * config.dt)
        np.testing.assert_allclose(vel, obs.human_vel[0, order], atol=1e-9)
        obs, _ = sim.step(policy.act(obs))
        if sim.done[0]:
            break


def test_a_new_person_stands_still_and_a_lost_one_is_forgotten():
    tracker = PeopleTracker(max_age=0.5)
    tracker.update([[0.0, 0.0]], 0.0)
    v = tracker.update([[0.1, 0.0], [5.0, 5.0]], 0.25)
    np.testing.assert_allclose(v, [[0.4, 0.0], [0.0, 0.0]])
    v = tracker.update([[0.2, 0.0]], 1.0)  # seen 0.75 s ago: past max_age, a new track
    np.testing.assert_allclose(v, [[0.0, 0.0]])


def test_the_plan_gives_the_point_lookahead_metres_ahead():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(lookahead_goal(path, np.array([0.1, 0.1]), 1.5), [1.0, 0.5])
    np.testing.assert_allclose(lookahead_goal(path, np.array([1.0, 1.9]), 5.0), [1.0, 2.0])  # the end


def test_the_limiter_bounds_speed_and_acceleration():
    lim = CommandLimiter(max_linear=1.0, max_angular=0.5, max_linear_accel=2.0, max_angular_accel=1.0)
    out, cut = lim.limit(np.array([3.0, 4.0, 2.0]), 0.1)
    assert cut and np.hypot(*out[:2]) == pytest.approx(0.2) and out[2] == pytest.approx(0.1)
    out, cut = lim.limit(np.array([0.2, 0.0, 0.1]), 0.1)
    assert not cut or np.hypot(*out[:2]) <= 1.0


def test_the_controllers_observation_is_the_simulators():
    """odom (pose + body twist), goal and people made from a simulator state give back that state."""
    config = SimConfig(kinematics=Kinematics.UNICYCLE)
    sim = CrowdSim(config)
    obs = sim.reset(phase_seeds("test", 1))
    sim.step(np.array([[0.7, 0.3]]))
    obs = sim.step(np.array([[0.9, -0.2]]))[0]
    c = StandardController(config, StandardSettings())
    theta = float(obs.robot_theta[0])
    yaw = yaw_of(*quaternion_of(theta))
    assert c.on_goal(0.0, "odom", *obs.robot_goal[0], now=0.0) is None
    assert c.on_odom(0.5, "odom", *obs.robot_pos[0], yaw, *to_body(*obs.robot_vel[0], theta), now=0.0) is None
    c.tracker.update(obs.human_pos[0] - obs.human_vel[0] * config.dt, 0.25)  # the previous step
    assert c.on_people(0.5, "odom", obs.human_pos[0], None, now=0.0) is None
    mine = c.observation()
    for field in ("robot_pos", "robot_vel", "robot_theta", "robot_goal", "human_pos", "human_vel"):
        np.testing.assert_allclose(getattr(mine, field), getattr(obs, field), atol=1e-9, err_msg=field)
    assert mine.time[0] == pytest.approx(0.5 - 0.5)  # the robot jumped (first odom): its episode starts now
    # people seen before the odom that tells of a new episode start at rest
    c.tracker.update(obs.human_pos[0] + 0.3, 0.75)
    assert c.on_people(1.0, "odom", obs.human_pos[0], None, now=0.0) is None
    assert np.abs(c.people_vel).max() > 0.5
    assert c.on_odom(1.0, "odom", 5.0, 5.0, 0.0, 0.0, 0.0, now=0.0) is None  # a jump
    assert not c.people_vel.any() and c.new_episode
    assert "frame_id 'map'" in c.on_people(0.75, "map", obs.human_pos[0], None, now=0.0)
    assert "not finite" in c.on_odom(0.75, "odom", float("nan"), 0.0, 0.0, 0.0, 0.0, now=0.0)


@pytest.mark.parametrize("topic, call, needle", [
    ("goal_pose", lambda c: c.on_goal(0.0, "odom", float("inf"), 0.0, now=0.0), "goal_pose: position is not finite"),
    ("goal_pose", lambda c: c.on_goal(0.0, "map", 0.0, 4.0, now=0.0), "goal_pose: frame_id 'map'"),
    ("plan", lambda c: c.on_plan("odom", [[0.0, 0.0], [float("nan"), 1.0]], now=0.0), "plan: position is not finite"),
    ("plan", lambda c: c.on_plan("odom", [[0.0, 0.0], [5e3, 1.0]], now=0.0), "beyond max_position"),
    ("people", lambda c: c.on_people(0.0, "odom", [[1.0, 1.0]], [[50.0, 0.0]], now=0.0), "faster than max_speed"),
    ("people", lambda c: c.on_people(0.0, "odom", [[float("nan"), 1.0]], None, now=0.0), "people: position is not"),
    ("odom", lambda c: c.on_odom(0.0, "odom", 0.0, 0.0, 0.0, 1e3, 0.0, now=0.0), "odom: twist_linear"),
    ("odom", lambda c: c.on_odom(0.0, "base_link", 0.0, 0.0, 0.0, 0.0, 0.0, now=0.0), "odom: frame_id 'base_link'"),
])
def test_every_input_refuses_insane_values_naming_topic_and_field(topic, call, needle):
    c = StandardController(SimConfig(), StandardSettings())
    why = call(c)
    assert why is not None and needle in why and why.startswith(topic)
    assert c.zero_reason(0.0) is not None  # nothing accepted: the command stays zero


def test_zero_command_reasons_in_order():
    c = StandardController(SimConfig(), StandardSettings(input_timeout=0.5))
    assert c.zero_reason(0.0) == "no odom yet"
    c.on_odom(0.0, "odom", 0.0, -4.0, math.pi / 2, 0.0, 0.0, now=0.0)
    assert c.zero_reason(0.0) == "no people yet"
    c.on_people(0.0, "odom", [], None, now=0.0)
    assert c.zero_reason(0.1) == "no goal_pose yet"
    c.on_goal(0.0, "odom", 0.0, 4.0, now=0.0)
    assert c.zero_reason(0.1) is None
    assert "odom is 0.60 s old" in c.zero_reason(0.6)
    c.on_odom(1.0, "odom", 0.0, 3.8, math.pi / 2, 0.0, 0.0, now=1.0)
    c.on_people(1.0, "odom", [], None, now=1.0)
    assert c.zero_reason(1.0) == "goal reached"


def test_a_message_stamped_long_before_the_newest_is_stale():
    c = StandardController(SimConfig(), StandardSettings(input_timeout=0.5))
    assert c.on_odom(10.0, "odom", 0.0, -4.0, 0.0, 0.0, 0.0, now=0.0) is None
    assert "stale" in c.on_odom(9.0, "odom", 0.0, -4.0, 0.0, 0.0, 0.0, now=0.1)
    assert c.on_people(10.0, "odom", [[1.0, 1.0]], None, now=0.0) is None
    assert "people: stamp 8.000 s is 2.000 s older" in c.on_people(8.0, "odom", [[1.0, 1.0]], None, now=0.1)
    # the newest is input_timeout old: a restarted source's new timeline is taken
    assert c.on_odom(0.0, "odom", 0.0, -4.0, 0.0, 0.0, 0.0, now=0.7) is None
