"""The batched simulator reproduces CrowdNav's CrowdSim, seed for seed and step for step."""
import math

import numpy as np
import pytest

from crowdnav_reference import ReferenceCrowdSim
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim import rules
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome
from snce_nav.sim.errors import ActionError, ConfigError, SimError
from snce_nav.sim.scenarios import generate_scenario

OUTCOME = {"success": Outcome.SUCCESS, "collision": Outcome.COLLISION, "timeout": Outcome.TIMEOUT}


def ref_starts(seed, **kw):
    ref = ReferenceCrowdSim(**kw)
    ref.reset(seed)
    return (np.array([(h.px, h.py) for h in ref.humans]), np.array([(h.gx, h.gy) for h in ref.humans]),
            np.array([h.radius for h in ref.humans]), np.array([h.v_pref for h in ref.humans]))


@pytest.mark.parametrize("phase,count", [("test", 500), ("val", 100), ("train", 200)])
def test_same_seed_gives_crowdnavs_human_starts_and_goals(phase, count):
    config = SimConfig()
    for seed in phase_seeds(phase, count):
        start, goal, _, _ = ref_starts(seed)
        sc = generate_scenario(config, seed)
        np.testing.assert_allclose(sc.human_start, start, atol=1e-9, rtol=0)
        np.testing.assert_allclose(sc.human_goal, goal, atol=1e-9, rtol=0)


@pytest.mark.parametrize("kw,cfg", [
    ({"rule": "square_crossing"}, {"scenario": "square_crossing"}),
    ({"randomize": True}, {"randomize_attributes": True}),
    ({"human_num": 10}, {"human_num": 10}),
])
def test_scenario_variants_match_the_reference(kw, cfg):
    config = SimConfig(**cfg)
    for seed in range(1000, 1100):
        start, goal, radius, v_pref = ref_starts(seed, **kw)
        sc = generate_scenario(config, seed)
        np.testing.assert_allclose(sc.human_start, start, atol=1e-9, rtol=0)
        np.testing.assert_allclose(sc.human_goal, goal, atol=1e-9, rtol=0)
        np.testing.assert_allclose(sc.human_radius, radius, atol=1e-12, rtol=0)
        np.testing.assert_allclose(sc.human_v_pref, v_pref, atol=1e-12, rtol=0)


def play_against_reference(config, ref_kwargs, seeds, action_fn):
    """Step our batch and one reference CrowdSim per seed with the same actions; compare everything."""
    sim = CrowdSim(config)
    obs = sim.reset(seeds)
    refs = []
    for s in seeds:
        r = ReferenceCrowdSim(**ref_kwargs)
        r.reset(s)
        refs.append(r)
    ref_done = [None] * len(seeds)
    ref_return = np.zeros(len(seeds))
    our_return = np.zeros(len(seeds))
    t = 0
    while not sim.done.all():
        actions = action_fn(obs, refs, t)
        for i, r in enumerate(refs):
            if ref_done[i] is None:
                reward, done, outcome, _ = r.step(tuple(actions[i]))
                ref_return[i] += 0.9 ** (t * 0.25) * reward
                if done:
                    ref_done[i] = outcome
        obs, info = sim.step(actions)
        our_return += 0.9 ** (t * 0.25) * info.reward
        for i, r in enumerate(refs):
            np.testing.assert_allclose(sim.human_pos[i], [(h.px, h.py) for h in r.humans], atol=1e-6, rtol=0)
            np.testing.assert_allclose(sim.human_vel[i], [(h.vx, h.vy) for h in r.humans], atol=1e-6, rtol=0)
            np.testing.assert_allclose(sim.robot_pos[i], (r.robot.px, r.robot.py), atol=1e-6, rtol=0)
        t += 1
    assert [OUTCOME[o] for o in ref_done] == sim.outcome.tolist()
    np.testing.assert_allclose(our_return, ref_return, atol=1e-9)
    return sim


def test_orca_robot_episodes_equal_the_reference_on_test_cases():
    def orca_actions(obs, refs, t):
        ours = OrcaPolicy().act(obs) if t >= 0 else None
        for i, r in enumerate(refs):
            if obs.active[i]:
                np.testing.assert_allclose(ours[i], r.orca_robot_action(0.15), atol=1e-6, rtol=0)
        return ours

    sim = play_against_reference(SimConfig(), {}, phase_seeds("test", 60), orca_actions)
    assert {Outcome.SUCCESS, Outcome.COLLISION} <= set(sim.outcome.tolist())


def test_random_holonomic_actions_and_randomized_humans_match_the_reference():
    rng = np.random.default_rng(0)

    def random_actions(obs, refs, t):
        a = rng.uniform(-1, 1, (obs.batch_size, 2))
        a[:, 1] += 0.5  # drift towards the goal so episodes end in several ways
        return a

    play_against_reference(SimConfig(randomize_attributes=True), {"randomize": True}, list(range(1000, 1030)),
                           random_actions)


def test_visible_robot_is_avoided_by_humans_as_in_the_reference():
    def straight(obs, refs, t):
        return np.tile([0.0, 1.0], (obs.batch_size, 1))

    play_against_reference(SimConfig(robot_visible=True), {"robot_visible": True}, list(range(1000, 1030)),
                           straight)


def test_batch_of_episodes_equals_episodes_run_one_by_one():
    seeds = phase_seeds("test", 12)
    config = SimConfig()

    def run(batch):
        sim = CrowdSim(config)
        pol = OrcaPolicy()
        obs = sim.reset(batch)
        pol.reset(config, len(batch))
        while not sim.done.all():
            obs, _ = sim.step(pol.act(obs))
        return sim.outcome.copy(), sim.time.copy(), sim.robot_pos.copy()

    together = run(seeds)
    alone = [run([s]) for s in seeds]
    for i in range(len(seeds)):
        assert together[0][i] == alone[i][0][0]
        assert together[1][i] == alone[i][1][0]
        np.testing.assert_array_equal(together[2][i], alone[i][2][0])


def test_finished_episodes_stay_frozen_and_ignore_their_actions():
    sim = CrowdSim(SimConfig())
    sim.reset([1000, 1001])
    sim.done[0] = True  # pretend episode 0 ended
    before = sim.robot_pos[0].copy(), sim.human_pos[0].copy(), sim.time[0]
    _, info = sim.step(np.array([[np.nan, np.nan], [0.0, 1.0]]))
    assert not info.stepped[0] and info.stepped[1]
    assert info.reward[0] == 0
    np.testing.assert_array_equal(sim.robot_pos[0], before[0])
    np.testing.assert_array_equal(sim.human_pos[0], before[1])
    assert sim.time[0] == before[2] and sim.time[1] == 0.25


def test_timeout_comes_first_then_collision_then_goal():
    config = SimConfig(human_num=1)
    t = np.array([24.0, 23.75, 23.75, 23.75, 5.0])
    robot = np.array([[0.0, 3.8], [0.0, 3.8], [0.0, 3.8], [0.0, 0.0], [0.0, 0.0]])
    goal = np.tile([0.0, 4.0], (5, 1))
    human = np.array([[[0.0, 3.9]], [[0.0, 3.9]], [[5.0, 5.0]], [[0.0, 0.7]], [[0.0, 0.81]]])
    action = np.tile([0.0, 0.0], (5, 1))
    reward, outcome, d_min = rules.step_outcome(config, t, robot, goal, np.zeros(5), np.full(5, 0.3), action,
                                                human, np.zeros((5, 1, 2)), np.full((5, 1), 0.3))
    assert outcome.tolist() == [Outcome.TIMEOUT, Outcome.COLLISION, Outcome.SUCCESS,
                                Outcome.RUNNING, Outcome.RUNNING]
    assert reward[0] == 0 and reward[1] == -0.25 and reward[2] == 1
    # discomfort: (d_min - 0.2) * 0.5 * dt while closer than 0.2
    assert d_min[3] == pytest.approx(0.1)
    assert reward[3] == pytest.approx((0.1 - 0.2) * 0.5 * 0.25)
    assert d_min[4] == pytest.approx(0.21)
    assert reward[4] == 0  # farther than the discomfort distance: no penalty


def test_swept_segment_catches_a_pass_through_that_endpoints_miss():
    # the human crosses the robot's position within one step: both endpoints are far, the segment is not
    d = rules.swept_distance(np.array([-1.0, 0.0]), np.array([8.0, 0.0]), 0.25)
    assert d == pytest.approx(0.0)
    assert rules.swept_distance(np.array([3.0, 4.0]), np.zeros(2), 0.25) == pytest.approx(5.0)


def test_unicycle_robot_turns_then_moves():
    sim = CrowdSim(SimConfig(kinematics="unicycle", human_num=0))
    sim.reset([1000])
    sim.step(np.array([[1.0, -math.pi / 2]]))  # heading pi/2 -> 0, one dt at 1 m/s along +x
    np.testing.assert_allclose(sim.robot_pos[0], [0.25, -4.0], atol=1e-12)
    np.testing.assert_allclose(sim.robot_theta[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(sim.robot_vel[0], [1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("field,value", [("dt", 0.0), ("dt", -0.1), ("robot_radius", 0.0),
                                         ("human_radius", -1.0), ("human_num", -1), ("human_num", 10**12), ("scenario", "corridor"),
                                         ("kinematics", "flying"), ("dt", float("nan")), ("gamma", 1.5)])
def test_invalid_configuration_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field) as exc:
        SimConfig(**{field: value})
    assert exc.value.field == field


def test_unknown_config_field_is_rejected():
    with pytest.raises(ConfigError, match="robot_speed"):
        SimConfig.from_dict({"robot_speed": 2.0})


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_naming_the_episode(bad):
    sim = CrowdSim(SimConfig())
    sim.reset([1000, 1001, 1002])
    before = sim.robot_pos.copy()
    actions = np.zeros((3, 2))
    actions[1, 0] = bad
    with pytest.raises(ActionError, match=r"batch index \[1\].*seeds \[1001\]"):
        sim.step(actions)
    np.testing.assert_array_equal(sim.robot_pos, before)  # nothing moved
    assert (sim.time == 0).all()


def test_wrong_action_shape_is_an_error():
    sim = CrowdSim(SimConfig())
    sim.reset([1000, 1001])
    with pytest.raises(ActionError, match=r"shape \(2, 2\)"):
        sim.step(np.zeros((3, 2)))


def test_corrupted_human_state_raises_instead_of_propagating_nan():
    sim = CrowdSim(SimConfig(human_num=2))
    sim.reset([1000, 1001])
    sim.human_vel[1, 1] = np.nan  # e.g. a state written from outside
    with pytest.raises(SimError, match="seeds \\[1001\\]"):
        sim.step(np.zeros((2, 2)))


def test_reset_episodes_restarts_only_the_chosen_episodes():
    sim = CrowdSim(SimConfig())
    sim.reset([1000, 1001])
    for _ in range(3):
        sim.step(np.tile([0.0, 1.0], (2, 1)))
    kept = sim.robot_pos[1].copy()
    sim.reset_episodes([0], [1005])
    assert sim.time[0] == 0 and sim.time[1] == 0.75
    np.testing.assert_array_equal(sim.robot_pos[1], kept)
    np.testing.assert_allclose(sim.human_pos[0], generate_scenario(sim.config, 1005).human_start)


def test_a_crowd_that_does_not_fit_is_refused_not_hung(monkeypatch):
    """CrowdNav redraws a human's start forever; a crowd that cannot fit the circle is refused after the
    bound with one line naming the human, the count and the circle (the bound lowered to keep it quick)."""
    from snce_nav.sim import scenarios
    from snce_nav.sim.errors import ScenarioError

    monkeypatch.setattr(scenarios, "MAX_PLACEMENT_DRAWS", 2000)
    with pytest.raises(ScenarioError, match=r"human_num=30 .*circle_radius=1.0.*case seed 7"):
        CrowdSim(SimConfig(human_num=30, circle_radius=1.0)).reset([7])
    # the default crowd is placed within the bound, so nothing about it changes
    assert CrowdSim(SimConfig()).reset([7]) is not None


@pytest.mark.parametrize("dt,time_limit", [(0.1, 12.0), (0.1, 25.0), (0.25, 25.0), (0.3, 10.0), (0.05, 8.0)])
def test_an_episode_nothing_ends_times_out_within_max_steps(dt, time_limit):
    """The timeout step comes from dt summed step by step (0.1 s x 110 = 10.999... < 11): max_steps must count it
    (with dt 0.1 and time_limit 12 it was one short, and every rollout stopped with 'episodes still running')."""
    config = SimConfig(dt=dt, time_limit=time_limit, human_num=0)
    sim = CrowdSim(config)
    sim.reset([1000])
    steps = 0
    while not sim.done.all():
        sim.step(np.zeros((1, 2)))
        steps += 1
    assert sim.outcome[0] == Outcome.TIMEOUT and steps <= config.max_steps


def test_a_dt_that_leaves_too_many_steps_is_refused():
    with pytest.raises(ConfigError, match="'dt' = 1e-09: leaves more than 1,000,000 steps"):
        SimConfig(dt=1e-9)
