"""The Social-NCE paper's dense reward: each branch on a hand-built state, the default reward untouched,
and the dense return the metrics report equal to what a dense-reward simulator pays."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from snce_nav.eval.metrics import dense_return, summarize
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim.config import Reward, SimConfig
from snce_nav.sim.episode import Outcome
from snce_nav.sim.errors import ConfigError
from snce_nav.sim.rules import dense_rewards_of_path, step_outcome

DENSE = SimConfig(reward="dense")
ALPHA = 0.08


def one_step(config: SimConfig, robot_pos, goal, action, human_pos, human_vel=(0.0, 0.0), time=0.0):
    """Reward, outcome and d_min of one step of a robot (radius 0.3) next to one human (radius 0.3)."""
    r, o, d = step_outcome(config, np.array([time]), np.array([robot_pos], float), np.array([goal], float),
                           np.zeros(1), np.array([0.3]), np.array([action], float), np.array([[human_pos]], float),
                           np.array([[human_vel]], float), np.array([[0.3]]))
    return float(r[0]), Outcome(int(o[0])), float(d[0])


def test_free_step_earns_alpha_times_progress():
    r, o, d = one_step(DENSE, (0.0, -4.0), (0.0, 4.0), (0.0, 1.0), (3.0, 0.0))
    assert o is Outcome.RUNNING and d > 0.1
    assert r == pytest.approx(ALPHA * 0.25)  # 1 m/s for 0.25 s straight at the goal
    r_away, _, _ = one_step(DENSE, (0.0, -4.0), (0.0, 4.0), (0.0, -1.0), (3.0, 0.0))
    assert r_away == pytest.approx(-ALPHA * 0.25)


def test_collision_costs_one_plus_progress():
    r, o, d = one_step(DENSE, (0.0, 0.0), (0.0, 4.0), (0.0, 1.0), (0.0, 0.7))  # walks into the human
    assert o is Outcome.COLLISION and d < 0
    assert r == pytest.approx(-1.0 + ALPHA * 0.25)


def test_nearness_penalty_is_ten_d_min_minus_one_below_a_tenth_of_a_metre():
    r, o, d = one_step(DENSE, (0.0, 0.0), (0.0, 4.0), (0.0, 0.0), (0.65, 0.0))  # standing 0.05 m from a body
    assert o is Outcome.RUNNING and d == pytest.approx(0.05)
    assert r == pytest.approx(10 * 0.05 - 1.0)
    r, _, d = one_step(DENSE, (0.0, 0.0), (0.0, 4.0), (0.0, 0.0), (0.75, 0.0))  # 0.15 m: no penalty
    assert d == pytest.approx(0.15) and r == 0.0
    r_crowdnav, _, _ = one_step(SimConfig(), (0.0, 0.0), (0.0, 4.0), (0.0, 0.0), (0.75, 0.0))
    assert r_crowdnav == pytest.approx((0.15 - 0.2) * 0.5 * 0.25)  # CrowdNav's discomfort, for contrast


def test_reaching_the_goal_earns_one_plus_progress():
    r, o, _ = one_step(DENSE, (0.0, 3.8), (0.0, 4.0), (0.0, 1.0), (3.0, 0.0))
    assert o is Outcome.SUCCESS
    assert r == pytest.approx(1.0 + ALPHA * (0.2 - 0.05))


def test_timeout_pays_the_progress_only():
    r, o, _ = one_step(DENSE, (0.0, 0.0), (0.0, 4.0), (0.0, 1.0), (0.65, -0.2), time=24.0)
    assert o is Outcome.TIMEOUT
    assert r == pytest.approx(ALPHA * 0.25)


def test_alpha_is_a_setting_and_a_wrong_reward_name_is_refused():
    r, _, _ = one_step(dataclasses.replace(DENSE, dense_alpha=0.5), (0.0, -4.0), (0.0, 4.0), (0.0, 1.0), (3.0, 0.0))
    assert r == pytest.approx(0.5 * 0.25)
    with pytest.raises(ConfigError, match="reward"):
        SimConfig(reward="sparse")
    with pytest.raises(ConfigError, match="dense_alpha"):
        SimConfig(dense_alpha=float("nan"))
    assert SimConfig.from_dict(DENSE.to_dict()) == DENSE and DENSE.to_dict()["reward"] == "dense"
    assert SimConfig().reward is Reward.CROWDNAV


def test_the_dense_simulator_pays_what_the_metrics_compute_and_moves_the_same():
    seeds = list(range(1000, 1012))
    crowdnav = run_episodes(OrcaPolicy(), SimConfig(), seeds)
    dense = run_episodes(OrcaPolicy(), DENSE, seeds)
    outcomes = {rec.outcome for rec in crowdnav}
    assert Outcome.SUCCESS in outcomes
    for a, b in zip(crowdnav, dense):
        np.testing.assert_array_equal(a.robot_path, b.robot_path)  # the reward never changes the dynamics
        assert a.outcome is b.outcome
        np.testing.assert_allclose(dense_rewards_of_path(ALPHA, a.robot_path, a.robot_goal, a.d_min, a.outcome),
                                   b.rewards, rtol=0, atol=1e-12)
        assert dense_return(a) == pytest.approx(b.ret, abs=1e-12)
        assert not np.allclose(a.rewards, b.rewards)
    summary = summarize(crowdnav)
    assert summary["dense_reward_mean"] == pytest.approx(np.mean([b.ret for b in dense]), abs=1e-12)
    assert summary["reward_mean"] == pytest.approx(np.mean([a.ret for a in crowdnav]), abs=0)
