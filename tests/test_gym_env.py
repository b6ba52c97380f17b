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


def flat_states(record) -> np.ndarray:
    """(T + 1, 9 + 5 N): the runner's recorded states in the gymnasium observation layout."""
    T = record.steps + 1
    robot = np.concatenate([record.robot_path, record.robot_vel, np.full((T, 1), record.robot_radius),
                            np.tile(record.robot_goal, (T, 1)), np.full((T, 1), record.v_pref),
                            record.robot_theta[:, None]], axis=1)
    humans = np.concatenate([record.human_paths, record.human_vel,
                             np.broadcast_to(record.human_radius[None, :, None], record.human_paths.shape[:2] + (1,))],
                            axis=2)
    return np.concatenate([robot, humans.reshape(T, -1)], axis=1)


def test_env_steps_are_the_runners_episodes():
    """The 100 first test cases, the ORCA robot deciding from the env's own observation: every observation,
    reward, flag and time as the in-process runner records them."""
    from snce_nav.eval.rollout import run_batch
    from snce_nav.policies.orca_policy import OrcaPolicy
    from snce_nav.sim.config import phase_seeds

    config = SimConfig(randomize_attributes=True)
    records = run_batch(OrcaPolicy(), config, phase_seeds("test", 100))
    env, policy = CrowdNavEnv(config), OrcaPolicy()
    policy.reset(config, 1)
    for r in records:
        states = flat_states(r)
        obs, info = env.reset(seed=r.seed)
        assert obs.tobytes() == states[0].tobytes()
        for t in range(r.steps):
            action = policy.act(env.last_observation)[0]
            assert action.tobytes() == r.actions[t].tobytes()
            obs, reward, terminated, truncated, info = env.step(action)
            assert obs.tobytes() == states[t + 1].tobytes() and reward == r.rewards[t] and info["d_min"] == r.d_min[t]
            assert (terminated or truncated) == (t == r.steps - 1)
        assert info["outcome"] == r.outcome.label and info["time"] == r.time
        assert truncated == (r.outcome.label == "timeout")


def test_vector_env_autoresets_and_its_episodes_are_the_runners():
    from gymnasium.vector import AutoresetMode

    from snce_nav.eval.rollout import run_batch
    from snce_nav.policies.orca_policy import OrcaPolicy
    from snce_nav.sim.gym_vector import CrowdNavVectorEnv

    config, n = SimConfig(), 200
    env = CrowdNavVectorEnv(n, config)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    policy = OrcaPolicy()
    policy.reset(config, n)
    obs, infos = env.reset(seed=1000)
    assert obs.shape == (n, 9 + 5 * config.human_num) and infos["seed"].tolist() == list(range(1000, 1000 + n))
    current = {e: {"seed": 1000 + e, "obs": [obs[e]], "rewards": []} for e in range(n)}
    finished, ended = [], np.zeros(n, dtype=bool)
    while len(finished) < 300:
        obs, rewards, terminated, truncated, infos = env.step(policy.act(env.sim.observe()))
        for e in range(n):
            if ended[e]:  # the step after the end: the next case's first observation, reward 0, no flag
                assert rewards[e] == 0 and not terminated[e] and not truncated[e]
                current[e] = {"seed": int(infos["seed"][e]), "obs": [obs[e]], "rewards": []}
                continue
            current[e]["obs"].append(obs[e])
            current[e]["rewards"].append(rewards[e])
            if terminated[e] or truncated[e]:
                finished.append(dict(current[e], outcome=int(infos["outcome"][e]), truncated=bool(truncated[e])))
        ended = terminated | truncated
    seeds = sorted(ep["seed"] for ep in finished)
    assert seeds[-1] >= 1000 + n  # episodes of restarted sub-environments are among them
    runner = {r.seed: r for r in run_batch(OrcaPolicy(), config, seeds)}
    for ep in finished:
        r = runner[ep["seed"]]
        assert ep["outcome"] == int(r.outcome) and ep["truncated"] == (r.outcome.label == "timeout")
        assert np.asarray(ep["rewards"]).tobytes() == r.rewards.tobytes()
        assert np.asarray(ep["obs"]).tobytes() == flat_states(r).tobytes()
    assert len({ep["seed"] for ep in finished}) == len(finished)  # every case handed out once
