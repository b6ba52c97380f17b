"""The compiled simulator step and the ORCA robot's compiled whole episodes (snce_nav.sim.step_kernels) give the
numpy path's episodes to the bit: outcomes, times, returns, rewards, distances and every recorded state, on the 500
test cases at B = 500 and B = 1, and on variants of the environment. Errors stay the numpy path's errors."""
from __future__ import annotations

import numpy as np
import pytest

from snce_nav.eval.rollout import run_batch, run_episodes
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim import step_kernels
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.errors import ActionError, SimError
from snce_nav.sim.scenarios import generate_scenario, start_arrays

pytestmark = pytest.mark.skipif(not step_kernels.compiled(), reason="no compiled kernels (numba missing)")

FIELDS = ("robot_path", "human_paths", "rewards", "d_min", "actions", "robot_vel", "robot_theta", "human_vel",
          "human_goals", "robot_goal", "human_radius")


def digest(records) -> list[tuple]:
    """Everything a record holds, as bytes where it is an array (NaN payloads and signed zeros included)."""
    return [(r.seed, r.outcome, r.time, r.ret, r.min_separation, r.robot_radius, r.v_pref, r.dt, r.phase,
             r.labels is None, r.extra["human_v_pref"].tobytes()) + tuple(getattr(r, f).tobytes() for f in FIELDS)
            for r in records]


def todays(config: SimConfig, seeds) -> list[tuple]:
    """The numpy path: the simulator's numpy step, the ORCA policy's numpy problem assembly."""
    return digest(run_batch(OrcaPolicy(compiled=False), config, seeds, kernels="numpy"))


def test_the_500_test_cases_are_todays_episodes_at_b500_and_b1():
    config, seeds = SimConfig(), phase_seeds("test", 500)
    today = todays(config, seeds)
    assert digest(run_batch(OrcaPolicy(), config, seeds)) == today  # whole episodes, B = 500
    assert digest(run_episodes(OrcaPolicy(), config, seeds, batch_size=1)) == today  # whole episodes, B = 1
    assert digest(run_batch(OrcaPolicy(), config, seeds, kernels="step")) == today  # compiled step per step
    assert digest(run_episodes(OrcaPolicy(), config, seeds[:60], batch_size=1, kernels="step")) == today[:60]
    outcomes = {t[1] for t in today}
    assert len(outcomes) == 3  # successes, collisions and timeouts all compared


@pytest.mark.parametrize("config", [
    SimConfig(randomize_attributes=True, human_num=10, scenario="square_crossing", robot_visible=True),
    SimConfig(randomize_attributes=True, robot_visible=True, human_safety_space=0.1),
    SimConfig(reward="dense", human_num=7),
    SimConfig(human_num=0),
    SimConfig(human_num=1, dt=0.1, time_limit=12.0),
], ids=["square-random-visible", "random-visible-safety", "dense", "empty", "one-human-fine-dt"])
def test_variants_are_todays_episodes(config):
    seeds = phase_seeds("val", 100)
    today = todays(config, seeds)
    assert digest(run_batch(OrcaPolicy(), config, seeds)) == today
    assert digest(run_batch(OrcaPolicy(), config, seeds, kernels="step")) == today
    assert digest(run_episodes(OrcaPolicy(), config, seeds[:20], batch_size=1)) == today[:20]


def test_the_policy_parameters_reach_the_compiled_episodes():
    config, seeds = SimConfig(), phase_seeds("test", 100)
    for policy in (lambda **k: OrcaPolicy(safety_space=0.0, **k), lambda **k: OrcaPolicy(safety_space=0.3, **k)):
        expected = digest(run_batch(policy(compiled=False), config, seeds, kernels="numpy"))
        assert digest(run_batch(policy(), config, seeds)) == expected


def test_the_persistent_orca_robot_keeps_the_stepped_path():
    config = SimConfig(randomize_attributes=True)
    seeds = phase_seeds("test", 50)
    assert OrcaPolicy(persistent_simulator=True).compiled_rollout() is None
    expected = digest(run_batch(OrcaPolicy(persistent_simulator=True), config, seeds, kernels="numpy"))
    assert digest(run_batch(OrcaPolicy(persistent_simulator=True), config, seeds)) == expected


def sim_pair(config, seeds):
    fast, slow = CrowdSim(config), CrowdSim(config, compiled=False)
    assert fast.compiled and not slow.compiled
    return fast, slow, fast.reset(seeds), slow.reset(seeds)


def same_state(a: CrowdSim, b: CrowdSim) -> bool:
    names = ("robot_pos", "robot_vel", "robot_theta", "human_pos", "human_vel", "human_next_vel", "time", "steps",
             "done", "outcome", "seeds")
    return all(getattr(a, n).tobytes() == getattr(b, n).tobytes() for n in names)


def test_stepping_with_any_actions_and_auto_resets_gives_the_numpy_steps():
    """Random actions (not ORCA's), episodes ending at different steps, restarted in place as training does."""
    config = SimConfig(randomize_attributes=True, robot_visible=True, reward="dense")
    fast, slow, _, _ = sim_pair(config, phase_seeds("train", 64))
    rng = np.random.default_rng(3)
    next_seed = 3000
    for _ in range(300):
        actions = rng.uniform(-1.2, 1.2, (64, 2))
        actions[fast.done] = np.nan  # finished episodes' actions are ignored
        (obs_a, info_a), (obs_b, info_b) = fast.step(actions), slow.step(actions)
        for name in ("reward", "done", "outcome", "d_min", "stepped"):
            assert getattr(info_a, name).tobytes() == getattr(info_b, name).tobytes(), name
        assert all(np.array_equal(getattr(obs_a, k), getattr(obs_b, k)) for k in ("robot_pos", "human_next_vel"))
        assert same_state(fast, slow)
        ended = np.flatnonzero(fast.done)
        if len(ended):
            seeds = np.arange(next_seed, next_seed + len(ended))
            next_seed += len(ended)
            fast.reset_episodes(ended, seeds)
            slow.reset_episodes(ended, seeds)
    assert next_seed > 3100  # many episodes ended and restarted


def test_errors_are_the_numpy_paths():
    config = SimConfig()
    fast, slow, _, _ = sim_pair(config, [1000, 1001])
    bad = np.array([[0.5, 0.0], [np.nan, 0.0]])
    messages = []
    for sim in (fast, slow):
        with pytest.raises(ActionError) as info:
            sim.step(bad)
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "batch index [1]" in messages[0]
    assert same_state(fast, slow)  # nothing moved
    messages = []
    for sim in (fast, slow):
        sim.human_pos[0, 2, 0] = np.inf  # a state set from outside
        with pytest.raises(SimError) as info:
            sim.step(np.zeros((2, 2)))
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "non-finite simulator state" in messages[0]
    with pytest.raises(ActionError):
        fast.step(np.zeros((3, 2)))


def test_a_unicycle_robot_uses_the_numpy_step():
    assert not CrowdSim(SimConfig(kinematics="unicycle")).compiled


@pytest.mark.parametrize("config", [
    SimConfig(), SimConfig(randomize_attributes=True), SimConfig(human_num=10),
    SimConfig(scenario="square_crossing"),
    SimConfig(scenario="square_crossing", randomize_attributes=True, human_num=12),
    SimConfig(human_num=1, circle_radius=2.0, discomfort_dist=0.5),
], ids=["default", "random", "ten", "square", "square-random-twelve", "one-small-circle"])
def test_the_compiled_placement_is_generate_scenarios(config):
    seeds = list(range(0, 6000, 3))
    (robot_pos, robot_goal, _, _, human_pos, human_goal, human_radius, human_v_pref, _), theta = start_arrays(
        config, seeds)
    for e, seed in enumerate(seeds):
        sc = generate_scenario(config, seed)
        assert (human_pos[e].tobytes(), human_goal[e].tobytes(), human_radius[e].tobytes(), human_v_pref[e].tobytes(),
                robot_pos[e].tobytes(), robot_goal[e].tobytes(), theta[e]) == (
            sc.human_start.tobytes(), sc.human_goal.tobytes(), sc.human_radius.tobytes(), sc.human_v_pref.tobytes(),
            sc.robot_start.tobytes(), sc.robot_goal.tobytes(), sc.robot_theta), seed
