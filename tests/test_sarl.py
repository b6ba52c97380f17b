"""SARL: rotated joint states, value network, 81-action lookahead in both modes, checkpoints (its training:
test_sarl_train.py)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from snce_nav.policies.registry import make_policy
from snce_nav.policies.sarl import (DEFAULT_CHECKPOINT, NUM_ACTIONS, SELF_STATE_DIM, LookaheadMode,
                                    SarlCheckpointError, SarlPolicy, SarlValueNetwork, holonomic_actions,
                                    load_sarl, observation_state, rotate_joint_state, unicycle_actions)
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdObservation, CrowdSim

torch.set_num_threads(1)
CONFIG = SimConfig()


def joint_state(robot_pos, robot_vel, goal, human_pos, human_vel, robot_radius=0.3, v_pref=1.0, human_radius=0.3):
    """rotate_joint_state of one robot and a list of humans, from plain lists."""
    hp = np.asarray(human_pos, float).reshape(-1, 2)
    return rotate_joint_state(np.asarray(robot_pos, float), np.asarray(robot_vel, float), np.asarray(goal, float),
                              np.asarray(robot_radius, float), np.asarray(v_pref, float), hp,
                              np.asarray(human_vel, float).reshape(-1, 2), np.full(len(hp), human_radius))


def make_obs(robot_pos=(0.0, -4.0), goal=(0.0, 4.0), robot_vel=(0.0, 0.0), human_pos=((10.0, 10.0),),
             human_vel=((0.0, 0.0),), human_next_vel="same", time=0.0) -> CrowdObservation:
    """A one-episode observation built by hand; by default the humans keep their velocity."""
    hp = np.asarray(human_pos, float)[None]
    hv = np.asarray(human_vel, float)[None]
    if isinstance(human_next_vel, str):
        human_next_vel = human_vel
    return CrowdObservation(
        robot_pos=np.asarray([robot_pos], float), robot_vel=np.asarray([robot_vel], float), robot_theta=np.zeros(1),
        robot_goal=np.asarray([goal], float), robot_radius=np.full(1, 0.3), robot_v_pref=np.ones(1),
        human_pos=hp, human_vel=hv, human_radius=np.full(hp.shape[:2], 0.3),
        human_mask=np.ones(hp.shape[:2], bool), time=np.full(1, time), active=np.ones(1, bool),
        human_next_vel=None if human_next_vel is None else np.asarray(human_next_vel, float)[None])


class HandValue(torch.nn.Module):
    """A hand-made value of the rotated state: a function of the 13 features of human 0."""

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, state, mask=None):
        return self.fn(state[:, 0])


# ---------------------------------------------------------------------------------------- frames
def test_rotated_state_of_a_robot_heading_to_a_goal_straight_up():
    # goal frame x = world +y; a human 1 m to the robot's world right (+x) is on the goal frame's right (-y)
    s = joint_state((0, -4), (0, 1), (0, 4), [(1, -4)], [(-1, 0)])[0]
    dg, v_pref, theta, r, vx, vy, px1, py1, vx1, vy1, r1, da, rsum = s
    np.testing.assert_allclose([dg, v_pref, theta, r, vx, vy], [8, 1, 0, 0.3, 1, 0], atol=1e-6)
    np.testing.assert_allclose([px1, py1, vx1, vy1, r1, da, rsum], [0, -1, 0, 1, 0.3, 1, 0.6], atol=1e-6)


def test_rotated_state_is_the_world_frame_when_the_goal_lies_along_x():
    s = joint_state((1, 2), (0.5, -0.25), (6, 2), [(3, 5)], [(0.1, 0.2)])[0]
    np.testing.assert_allclose(s, [5, 1, 0, 0.3, 0.5, -0.25, 2, 3, 0.1, 0.2, 0.3, math.hypot(2, 3), 0.6], atol=1e-6)


def _rot(v, a):
    c, s = math.cos(a), math.sin(a)
    v = np.asarray(v, float)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


coord = st.floats(-5, 5, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(robot=st.tuples(coord, coord), vel=st.tuples(coord, coord), goal=st.tuples(coord, coord),
       humans=st.lists(st.tuples(coord, coord, coord, coord), min_size=1, max_size=4),
       angle=st.floats(-math.pi, math.pi), shift=st.tuples(coord, coord))
def test_rotated_state_is_invariant_to_rotating_and_shifting_the_world(robot, vel, goal, humans, angle, shift):
    if math.hypot(goal[0] - robot[0], goal[1] - robot[1]) < 1e-2:
        return  # the goal direction is undefined at the goal
    h = np.asarray(humans, float)
    a = joint_state(robot, vel, goal, h[:, :2], h[:, 2:])
    b = joint_state(_rot(robot, angle) + shift, _rot(vel, angle), _rot(goal, angle) + shift,
                    _rot(h[:, :2], angle) + shift, _rot(h[:, 2:], angle))
    np.testing.assert_allclose(a, b, atol=2e-4)


def test_observation_state_zeroes_absent_humans_but_keeps_the_robot_part():
    sim = CrowdSim(CONFIG)
    obs = sim.reset([1000, 1001])
    obs.human_mask[0, 2] = False
    state, mask = observation_state(obs)
    assert state.shape == (2, 5, 13) and state.dtype == np.float32
    assert not mask[0, 2] and mask.sum() == 9
    np.testing.assert_array_equal(state[0, 2, 6:], 0)
    np.testing.assert_allclose(state[0, 2, :6], state[0, 0, :6])


# ---------------------------------------------------------------------------------------- network
def test_value_network_gives_one_value_per_state():
    net = SarlValueNetwork()
    assert net(torch.randn(7, 5, 13)).shape == (7,)
    assert net(torch.randn(7, 5, 13), torch.ones(7, 5, dtype=torch.bool)).shape == (7,)
    weights = net.attention_weights(net.mlp1(torch.randn(3, 5, 13)), torch.ones(3, 5, dtype=torch.bool))
    assert weights.shape == (3, 5) and weights.sum(1).allclose(torch.ones(3))


def test_value_network_ignores_absent_humans():
    torch.manual_seed(0)
    net = SarlValueNetwork()
    state = torch.randn(4, 5, 13)
    mask = torch.tensor([[True, True, False, True, False]] * 4)
    garbage = state.clone()
    garbage[:, [2, 4], 6:] = 1e3 * torch.randn(4, 2, 7)
    # absent humans change nothing, and dropping them gives the same value
    torch.testing.assert_close(net(state, mask), net(garbage, mask))
    torch.testing.assert_close(net(state, mask), net(state[:, [0, 1, 3]]), rtol=1e-5, atol=1e-6)
    weights = net.attention_weights(net.mlp1(state), mask)
    assert (weights[:, [2, 4]] == 0).all() and weights.sum(1).allclose(torch.ones(4))


def test_value_network_is_finite_without_any_human():
    net = SarlValueNetwork()
    value = net(torch.randn(2, 5, 13), torch.zeros(2, 5, dtype=torch.bool))
    assert torch.isfinite(value).all()


def test_value_network_keys_are_crowdnavs():
    keys = set(SarlValueNetwork().state_dict())
    assert {"mlp1.0.weight", "mlp1.2.weight", "mlp2.2.weight", "attention.0.weight", "attention.4.weight",
            "mlp3.6.weight"} <= keys
    sd = SarlValueNetwork().state_dict()
    assert sd["attention.0.weight"].shape == (100, 200) and sd["mlp3.0.weight"].shape == (150, 56)


def crowdnav_value(sd: dict, state: torch.Tensor) -> torch.Tensor:
    """CrowdNav's SARL ValueNetwork.forward written out with plain torch ops on a state_dict:
    every human present, attention on the explicit concatenation [e_i, mean_j e_j], and mlp3 on
    [self state, attention-weighted features]. state (B, N, 13) -> (B,)."""
    def linear(x, name):
        return x @ sd[name + ".weight"].T + sd[name + ".bias"]

    self_state = state[:, 0, :6]
    e = torch.relu(linear(torch.relu(linear(state, "mlp1.0")), "mlp1.2"))  # (B, N, 100)
    features = linear(torch.relu(linear(e, "mlp2.0")), "mlp2.2")  # (B, N, 50)
    pair = torch.cat([e, e.mean(1, keepdim=True).expand_as(e)], dim=2)  # (B, N, 200)
    scores = linear(torch.relu(linear(torch.relu(linear(pair, "attention.0")), "attention.2")), "attention.4")
    weights = torch.softmax(scores.squeeze(2), dim=1)  # (B, N)
    weighted = (weights.unsqueeze(2) * features).sum(1)  # (B, 50)
    x = torch.cat([self_state, weighted], dim=1)  # (B, 56)
    for name in ("mlp3.0", "mlp3.2", "mlp3.4"):
        x = torch.relu(linear(x, name))
    return linear(x, "mlp3.6").squeeze(1)


def test_value_network_computes_crowdnavs_function_from_its_state_dict():
    torch.manual_seed(4)
    net = SarlValueNetwork()
    state = torch.randn(64, 5, 13)
    torch.testing.assert_close(net(state), crowdnav_value(net.state_dict(), state), rtol=1e-5, atol=1e-6)


def test_value_networks_last_mlp_reads_the_self_state_first():
    # mlp3's first layer reading only its first 6 inputs (CrowdNav's self-state columns): the value is
    # then a function of the robot's own entries alone, whatever the humans do
    torch.manual_seed(5)
    net = SarlValueNetwork()
    with torch.no_grad():
        net.mlp3[0].weight[:, SELF_STATE_DIM:] = 0.0
    state = torch.randn(32, 5, 13)
    moved = state.clone()
    moved[:, :, SELF_STATE_DIM:] = 3.0 * torch.randn(32, 5, 13 - SELF_STATE_DIM)
    torch.testing.assert_close(net(state), net(moved))
    torch.testing.assert_close(net(state), crowdnav_value(net.state_dict(), state), rtol=1e-5, atol=1e-6)
    assert not torch.allclose(net(state), net(state + torch.linspace(0, 1, 13)))  # the self state does count


# The shipped checkpoint's first test cases as the run behind its model card gives them
# (`snce-nav evaluate --policy sarl / sarl-cv --episodes 500`): seed, outcome, time, discounted return.
SHIPPED_CASES = {
    "sarl": [(1000, "success", 11.0, 0.32125841356968965), (1001, "success", 10.5, 0.3396141069551285),
             (1002, "success", 11.5, 0.2964021015997709), (1003, "success", 9.75, 0.3675393472368629),
             (1374, "collision", 5.0, -0.16166634841234387)],
    "sarl-cv": [(1000, "success", 12.0, 0.28653831720785355), (1002, "success", 11.75, 0.28502239629469117),
                (1004, "success", 11.25, 0.31381059609000006), (1374, "collision", 5.0, -0.1635176224713454)],
    # snce-nav evaluate --policy sarl-unicycle --kinematics unicycle (docs/results/standard/inproc_sarl-unicycle_test500.json)
    "sarl-unicycle": [(1000, "success", 11.0, 0.32089081317511003), (1001, "success", 9.5, 0.37734900772792057),
                      (1002, "success", 11.0, 0.32218623105067123), (1158, "collision", 6.0, -0.14981799750232908)],
}


@pytest.mark.parametrize("name", sorted(SHIPPED_CASES))
def test_shipped_checkpoint_repeats_its_model_cards_episodes(name):
    from snce_nav.eval.rollout import run_episodes

    card = json.loads((DEFAULT_CHECKPOINT.parent / f"{name.removesuffix('-cv')}.json").read_text())
    config = SimConfig.from_dict(card["sim_config"])
    cases = SHIPPED_CASES[name]
    records = run_episodes(make_policy(name), config, [seed for seed, *_ in cases])
    got = [(r.seed, r.outcome.name.lower(), r.time, r.ret) for r in records]
    assert [g[:3] for g in got] == [c[:3] for c in cases]
    np.testing.assert_allclose([g[3] for g in got], [c[3] for c in cases], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------- actions
def test_action_set_is_stop_plus_five_exponential_speeds_times_sixteen_headings():
    a = holonomic_actions(1.0)
    assert a.shape == (NUM_ACTIONS, 2) == (81, 2)
    np.testing.assert_array_equal(a[0], [0, 0])
    speeds = np.linalg.norm(a[1:], axis=1).reshape(16, 5)
    expected = (np.exp((np.arange(5) + 1) / 5) - 1) / (np.e - 1)
    np.testing.assert_allclose(speeds, np.tile(expected, (16, 1)))
    headings = np.arctan2(a[1::5, 1], a[1::5, 0]) % (2 * np.pi)
    np.testing.assert_allclose(headings, np.arange(16) * 2 * np.pi / 16, atol=1e-12)
    np.testing.assert_allclose(holonomic_actions(np.array([0.5, 2.0])), np.stack([0.5 * a, 2.0 * a]))


# ---------------------------------------------------------------------------------------- lookahead
def test_lookahead_picks_the_action_that_a_hand_made_value_prefers():
    # V = -distance to goal: the best action runs straight at the goal at full speed
    policy = SarlPolicy(HandValue(lambda h: -h[:, 0]))
    policy.reset(CONFIG, 1)
    np.testing.assert_allclose(policy.act(make_obs()), [[0.0, 1.0]], atol=1e-12)
    # V = +distance to goal: the best action runs away from it
    policy = SarlPolicy(HandValue(lambda h: h[:, 0]))
    policy.reset(CONFIG, 1)
    np.testing.assert_allclose(policy.act(make_obs()), [[0.0, -1.0]], atol=1e-12)


def test_lookahead_value_is_reward_plus_discounted_next_value():
    # a standing human 0.75 m ahead (centres): body gap 0.15 m
    obs = make_obs(human_pos=[(0.0, -3.25)], human_vel=[(0.0, 0.0)], human_next_vel=[(0.0, 0.0)])
    policy = SarlPolicy(HandValue(lambda h: 0.1 * h[:, 0]))  # V = 0.1 * distance to goal
    policy.reset(CONFIG, 1)
    values, actions = policy.action_values(obs)
    assert values.shape == (1, 81) and actions.shape == (1, 81, 2)
    gbar = 0.9 ** 0.25
    # straight up at full speed closes the gap to -0.1: collision, -0.25; then 7.75 m to go
    up = np.flatnonzero(np.all(np.isclose(actions[0], [0.0, 1.0]), axis=1))[0]
    np.testing.assert_allclose(values[0, up], -0.25 + gbar * 0.1 * 7.75, rtol=1e-5)
    # straight down: the closest gap is the current 0.15 < 0.2, discomfort (0.15 - 0.2) * 0.5 * dt
    down = np.flatnonzero(np.all(np.isclose(actions[0], [0.0, -1.0]), axis=1))[0]
    np.testing.assert_allclose(values[0, down], -0.05 * 0.5 * 0.25 + gbar * 0.1 * 8.25, rtol=1e-5)


def test_lookahead_reward_is_the_simulators_reward_of_the_chosen_action():
    torch.manual_seed(1)
    config = SimConfig()
    sim = CrowdSim(config)
    obs = sim.reset(phase_seeds("test", 6))
    policy = SarlPolicy(SarlValueNetwork(), epsilon=0.5, rng=np.random.default_rng(3))
    policy.reset(config, 6)
    zero = SarlPolicy(HandValue(lambda h: 0 * h[:, 0]))  # with V = 0 the lookahead value is its reward term
    zero.reset(config, 6)
    for _ in range(30):
        act = policy.act(obs)
        run = np.flatnonzero(obs.active)
        rewards, acts = zero.action_values(obs.select(run))
        match = np.all(np.isclose(acts, act[run, None]), axis=2)  # the executed action among the 81
        assert match.any(axis=1).all()
        obs, info = sim.step(act)
        np.testing.assert_allclose(rewards[match], info.reward[run])
        if info.done.all():
            break


def test_oracle_mode_sees_the_true_next_human_states_and_constant_velocity_does_not():
    config = SimConfig()
    sim = CrowdSim(config)
    obs = sim.reset(phase_seeds("test", 4))
    obs, _ = sim.step(np.zeros((4, 2)))  # humans have a velocity now, and it changes next step
    oracle = SarlPolicy(SarlValueNetwork(), mode="oracle")
    cv = SarlPolicy(SarlValueNetwork(), mode=LookaheadMode.CONSTANT_VELOCITY)
    for p in (oracle, cv):
        p.reset(config, 4)
    pos_o, vel_o = oracle.next_human_states(obs)
    pos_c, vel_c = cv.next_human_states(obs)
    after, _ = sim.step(np.zeros((4, 2)))
    np.testing.assert_allclose(pos_o, after.human_pos, atol=1e-12)
    np.testing.assert_allclose(vel_o, after.human_vel, atol=1e-12)
    np.testing.assert_allclose(pos_c, obs.human_pos + obs.human_vel * config.dt)
    np.testing.assert_array_equal(vel_c, obs.human_vel)
    assert oracle.privileged and not cv.privileged
    assert oracle.name == "sarl" and cv.name == "sarl-cv"


def test_the_two_modes_value_actions_differently_when_humans_turn():
    # a human 2 m right of the robot walks left now but will walk up next step; V = its lateral offset py1,
    # so the modes' values differ by where each puts the human after the step
    obs = make_obs(human_pos=[(2.0, -4.0)], human_vel=[(-1.0, 0.0)], human_next_vel=[(0.0, 1.0)])
    value = HandValue(lambda h: h[:, 7])  # py1: the human's lateral offset in the goal frame
    vals = {}
    for mode in LookaheadMode:
        p = SarlPolicy(value, mode=mode)
        p.reset(CONFIG, 1)
        vals[mode] = p.action_values(obs)[0][0, 0]  # the stop action: robot stays, goal frame = world rotated
    # goal frame: x = world +y, y = world -x. oracle: human at (2, -3.75) -> py1 = -2; cv: (1.75, -4) -> -1.75
    np.testing.assert_allclose(vals[LookaheadMode.ORACLE], 0.9 ** 0.25 * -2.0, rtol=1e-6)
    np.testing.assert_allclose(vals[LookaheadMode.CONSTANT_VELOCITY], 0.9 ** 0.25 * -1.75, rtol=1e-6)


def test_constant_velocity_mode_needs_no_privileged_state_and_oracle_mode_does():
    obs = make_obs(human_next_vel=None)
    cv = SarlPolicy(SarlValueNetwork(), mode="constant-velocity")
    cv.reset(CONFIG, 1)
    assert cv.act(obs).shape == (1, 2)
    oracle = SarlPolicy(SarlValueNetwork(), mode="oracle")
    oracle.reset(CONFIG, 1)
    with pytest.raises(ValueError, match="human_next_vel"):
        oracle.act(obs)


def test_epsilon_one_explores_and_finished_episodes_get_zero():
    sim = CrowdSim(CONFIG)
    obs = sim.reset(phase_seeds("test", 40))
    obs.active[:5] = False
    policy = SarlPolicy(HandValue(lambda h: -h[:, 0]), epsilon=1.0, rng=np.random.default_rng(0))
    policy.reset(CONFIG, 40)
    act = policy.act(obs)
    np.testing.assert_array_equal(act[:5], 0)
    is_action = np.isclose(act[5:, None], holonomic_actions(1.0)[None]).all(axis=2)  # (35, 81)
    assert is_action.any(axis=1).all()
    assert len(np.unique(is_action.argmax(axis=1))) > 10  # 35 uniform picks of 81, not the greedy one
    policy.epsilon = 0.0
    np.testing.assert_allclose(policy.act(obs)[5:], np.tile([0.0, 1.0], (35, 1)), atol=1e-12)


def test_policy_rejects_unicycle_robots():
    with pytest.raises(ValueError, match="holonomic actions only.*use sarl-unicycle"):
        SarlPolicy(SarlValueNetwork()).reset(SimConfig(kinematics="unicycle"), 1)
    with pytest.raises(ValueError, match="unicycle actions only.*use sarl"):
        SarlPolicy(SarlValueNetwork(), kinematics="unicycle").reset(SimConfig(), 1)


UNICYCLE = SimConfig(kinematics="unicycle")


def test_unicycle_action_set_is_stop_plus_five_speeds_times_sixteen_turns_within_the_limit():
    a = unicycle_actions(np.array([1.0]), UNICYCLE.rotation_limit)[0]
    assert a.shape == (NUM_ACTIONS, 2) and np.array_equal(a[0], [0.0, 0.0])
    turns = a[1:, 1].reshape(16, 5)
    np.testing.assert_allclose(turns[:, 0], np.linspace(-math.pi / 4, math.pi / 4, 16))  # ends included
    assert (turns == turns[:, :1]).all()  # rotation-major, as CrowdNav's itertools.product(rotations, speeds)
    np.testing.assert_allclose(a[1:6, 0], holonomic_actions(1.0)[1:6, 0])  # the same five speeds


def test_unicycle_lookahead_feeds_the_value_network_the_simulators_next_state():
    """With the oracle lookahead, the state the value network sees for the executed action is the state
    the simulator shows after it: heading, turn and move exactly as CrowdSim.step does them."""
    seen = []

    def value(h):
        return 0.01 * h[:, 0]

    class Recording(HandValue):
        def forward(self, state, mask=None):
            seen.append(state.clone())
            return super().forward(state, mask)

    sim = CrowdSim(UNICYCLE)
    obs = sim.reset(phase_seeds("test", 3))
    obs.robot_theta[:] = [0.3, 2.0, -1.0]  # headings other than the goal's, so the turn matters
    sim.robot_theta[:] = obs.robot_theta
    policy = SarlPolicy(Recording(value), kinematics="unicycle")
    policy.reset(UNICYCLE, 3)
    zero = SarlPolicy(HandValue(lambda h: 0 * h[:, 0]), kinematics="unicycle")
    zero.reset(UNICYCLE, 3)
    for _ in range(4):
        seen.clear()
        act = policy.act(obs)
        states = torch.cat(seen).reshape(3, NUM_ACTIONS, *seen[0].shape[1:]).numpy()
        rewards, acts = zero.action_values(obs)
        chosen = np.all(np.isclose(acts, act[:, None]), axis=2).argmax(1)
        obs, info = sim.step(act)
        np.testing.assert_allclose(states[np.arange(3), chosen], observation_state(obs, unicycle=True)[0], atol=1e-5)
        np.testing.assert_allclose(rewards[np.arange(3), chosen], info.reward)


def test_unicycle_command_inverts_the_unicycle_velocity():
    from snce_nav.sim.rules import robot_velocity, unicycle_command

    rng = np.random.default_rng(0)
    theta = rng.uniform(-math.pi, math.pi, 200)
    action = np.stack([rng.uniform(0.05, 1.0, 200), rng.uniform(-math.pi / 4, math.pi / 4, 200)], axis=1)
    vel = robot_velocity(action, theta, holonomic=False)
    np.testing.assert_allclose(unicycle_command(vel, theta, math.pi / 4), action, atol=1e-12)
    # out of reach: turn clipped, speed scaled by the cosine left (facing away: stop and turn)
    back = unicycle_command(np.array([[-1.0, 0.0]]), np.zeros(1), math.pi / 4)[0]
    assert back[0] == 0.0 and abs(back[1]) == pytest.approx(math.pi / 4)


# ---------------------------------------------------------------------------------------- checkpoints
def test_checkpoint_round_trip_with_weights_only(tmp_path):
    torch.manual_seed(0)
    net = SarlValueNetwork()
    torch.save(net.state_dict(), tmp_path / "v.pt")
    policy = load_sarl(tmp_path / "v.pt")
    x = torch.randn(3, 5, 13)
    torch.testing.assert_close(policy.model(x), net(x))
    assert make_policy("sarl", tmp_path / "v.pt").privileged
    assert not make_policy("sarl-cv", tmp_path / "v.pt").privileged


def test_wrong_checkpoints_raise_an_error_naming_the_file(tmp_path):
    torch.save(torch.nn.Linear(3, 4).state_dict(), tmp_path / "linear.pt")
    with pytest.raises(SarlCheckpointError, match="linear.pt.*missing keys"):
        load_sarl(tmp_path / "linear.pt")
    sd = SarlValueNetwork().state_dict()
    sd["mlp1.0.weight"] = torch.zeros(150, 12)
    torch.save(sd, tmp_path / "shape.pt")
    with pytest.raises(SarlCheckpointError, match=r"shape.pt.*mlp1.0.weight.*\(150, 13\)"):
        load_sarl(tmp_path / "shape.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(SarlCheckpointError, match="list.pt.*state_dict"):
        load_sarl(tmp_path / "list.pt")
    (tmp_path / "text.pt").write_text("not a checkpoint")
    with pytest.raises(SarlCheckpointError, match="text.pt"):
        load_sarl(tmp_path / "text.pt")
    with pytest.raises(SarlCheckpointError, match="missing.pt.*not found"):
        load_sarl(tmp_path / "missing.pt")
