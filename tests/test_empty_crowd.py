"""Every shipped policy with nobody in view (the common case on a real robot) drives straight to its goal,
and with more people than it was trained on it still decides."""
import numpy as np
import pytest

from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.base import goal_action
from snce_nav.policies.registry import CHECKPOINT_DIR, available_policies, make_policy
from snce_nav.sim.config import Kinematics, SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome


def _shipped():
    """Every policy name but bc (it needs a --checkpoint); the differential-drive ones once trained."""
    names = [n for n in available_policies() if n != "bc"]
    return [n for n in names if "unicycle" not in n
            or (CHECKPOINT_DIR / f"{n.removesuffix('-oracle')}.pt").is_file()]


def _config(name: str, **fields) -> SimConfig:
    kinematics = Kinematics.UNICYCLE if "unicycle" in name else Kinematics.HOLONOMIC
    return SimConfig(kinematics=kinematics, **fields)


@pytest.mark.parametrize("name", _shipped())
def test_an_empty_crowd_is_crossed_in_a_straight_line(name):
    config = _config(name, human_num=0)
    records = run_episodes(make_policy(name), config, phase_seeds("test", 3), phase="test", progress=False)
    straight = 2 * config.circle_radius / config.robot_v_pref
    for r in records:
        assert r.outcome is Outcome.SUCCESS, (name, r.seed, r.outcome)
        assert r.time <= straight + 3 * config.dt, (name, r.time)  # no detour, no wait


@pytest.mark.parametrize("name", _shipped())
def test_people_out_of_view_in_some_episodes_only_change_those(name):
    """Episode 0 sees nobody (its humans masked out), episode 1 sees its crowd: the first gets the goal
    action, the second the same decision as when decided alone."""
    config = _config(name)
    sim = CrowdSim(config)
    obs = sim.reset(phase_seeds("test", 2))
    obs.human_mask[0] = False
    policy = make_policy(name)
    policy.reset(config, 2)
    both = policy.act(obs)
    np.testing.assert_allclose(both[0], goal_action(obs.select(np.array([0])), config)[0], atol=1e-12)
    if name != "rainbow-explore":  # its noise is drawn anew at every call
        alone = make_policy(name)
        alone.reset(config, 1)
        np.testing.assert_allclose(both[1], alone.act(obs.select(np.array([1])))[0], atol=1e-5)
    assert np.isfinite(both).all()


@pytest.mark.parametrize("name", ["sarl-cv", "bc-snce", "rainbow-snce"])
def test_more_people_than_trained_on_still_decide(name):
    config = _config(name, human_num=12)
    records = run_episodes(make_policy(name), config, phase_seeds("test", 4), phase="test", progress=False)
    assert len(records) == 4 and all(r.outcome is not Outcome.RUNNING for r in records)


def test_the_unicycle_goal_action_turns_within_its_limit_then_drives():
    config = SimConfig(kinematics=Kinematics.UNICYCLE, human_num=0)
    sim = CrowdSim(config)
    obs = sim.reset([1000])
    obs.robot_theta[:] = -np.pi / 2  # facing away from the goal (which lies straight ahead at +y)
    v, turn = goal_action(obs, config)[0]
    assert abs(turn) == pytest.approx(config.rotation_limit) and v == 0.0  # still facing away: turn only
    obs.robot_theta[:] = np.pi / 2 + 0.1
    v, turn = goal_action(obs, config)[0]
    assert turn == pytest.approx(-0.1) and v == pytest.approx(config.robot_v_pref)
    # driven by it, the robot reaches the goal
    while not sim.done.all():
        obs, _ = sim.step(goal_action(obs, config))
    assert Outcome(int(sim.outcome[0])) is Outcome.SUCCESS


def test_unicycle_demonstrations_label_the_velocity_the_robot_moved_with():
    """A unicycle expert's (v, rotation) labels become the world velocity of the move they made (the
    displacement over dt), in the goal frame; the state carries the robot's heading in that frame."""
    import torch

    from snce_nav.learn.demos import episode_samples
    from snce_nav.policies.sarl import SarlPolicy, SarlValueNetwork, goal_frame, to_goal_frame

    torch.manual_seed(0)
    config = SimConfig(kinematics=Kinematics.UNICYCLE)
    expert = SarlPolicy(SarlValueNetwork(), kinematics="unicycle", epsilon=0.5, rng=np.random.default_rng(1))
    record = run_episodes(expert, config, [2000], phase="train", progress=False)[0]
    record.labels = record.actions
    samples = episode_samples(record, (1, 2), kinematics="unicycle")
    T = record.steps
    moved = (record.robot_path[1:T + 1] - record.robot_path[:T]) / config.dt
    cos, sin = goal_frame(record.robot_path[:T], np.broadcast_to(record.robot_goal, (T, 2)))
    np.testing.assert_allclose(samples["label"], to_goal_frame(moved, cos, sin), atol=1e-9)
    bearing = np.arctan2(*(record.robot_goal - record.robot_path[:T]).T[::-1])
    np.testing.assert_allclose(samples["state"][:, 0, 2], record.robot_theta[:T] - bearing, atol=1e-5)
    with pytest.raises(ValueError, match="rotated inputs"):
        episode_samples(record, (1,), inputs="world", kinematics="unicycle")


def test_an_imitation_policy_on_a_unicycle_moves_with_its_predicted_velocity():
    import torch

    from snce_nav.policies.bc_policy import ImitationNetwork, ImitationPolicy

    torch.manual_seed(0)
    config = SimConfig(kinematics=Kinematics.UNICYCLE)
    holonomic, unicycle = ImitationPolicy(ImitationNetwork()), ImitationPolicy(ImitationNetwork())
    unicycle.model.load_state_dict(holonomic.model.state_dict())
    sim = CrowdSim(config)
    obs = sim.reset(phase_seeds("test", 4))
    unicycle.reset(config, 4)
    action = unicycle.act(obs)
    assert (np.abs(action[:, 1]) <= config.rotation_limit + 1e-12).all()
    before = obs.robot_pos.copy()
    obs, _ = sim.step(action)
    from snce_nav.sim.rules import robot_velocity

    np.testing.assert_allclose((obs.robot_pos - before) / config.dt,
                               robot_velocity(action, sim.robot_theta - action[:, 1], holonomic=False), atol=1e-9)
    with pytest.raises(ValueError, match="trained for a holonomic robot"):
        make_policy("bc-snce").reset(config, 1)
