"""The single-episode gymnasium wrapper."""
import numpy as np
from gymnasium.utils.env_checker import check_env

from snce_nav.sim.config import SimConfig
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.gym_env import CrowdNavEnv


def test_env_passes_gymnasiums_checker():
    check_env(CrowdNavEnv(), skip_render_check=True)


def test_reset_seed_is_the_case_seed_and_steps_match_the_batched_sim():
    env = CrowdNavEnv()
    obs, info = env.reset(seed=1003)
    sim = CrowdSim(SimConfig())
    sim.reset([1003])
    assert info["seed"] == 1003
    np.testing.assert_array_equal(obs[9:].reshape(5, 5)[:, :2], sim.human_pos[0])
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step([0.0, 1.0])
        _, sinfo = sim.step(np.array([[0.0, 1.0]]))
        assert reward == sinfo.reward[0]
        if terminated or truncated:
            break
    assert terminated or truncated
    assert info["outcome"] in ("success", "collision", "timeout")
    assert (info["outcome"] == "timeout") == truncated


def test_reset_without_seed_walks_through_the_phase_cases():
    env = CrowdNavEnv(phase="val")
    assert [env.reset()[1]["seed"] for _ in range(3)] == [0, 1, 2]
