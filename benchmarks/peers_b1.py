"""One episode at a time (B = 1), side by side: our simulator with the ORCA robot against its peers.

    .venv/bin/python benchmarks/peers_b1.py [--episodes 100] [--rounds 3]

Each round times, alternating, on the same test cases:
- ours, whole episodes compiled (run_episodes(batch_size=1): what `snce-nav bench` reports as env_steps_per_s_b1),
  one compiled simulator step per call (kernels="step"), and the numpy step (kernels="numpy");
- the CrowdNav reference loop: tests/crowdnav_reference.py (CrowdNav's CrowdSim re-stated plainly, per-agent
  Python objects, RVO2 through pyrvo), the robot's ORCA with a fresh RVO2 simulator per decision as in
  crowd_nav/policy/orca.py (`fresh`) and kept across episodes as the reference's test script keeps it (`kept`);
  it also checks that its outcomes and times equal ours;
- social-jym (JAX) when it is installed: its SocialNav environment with ORCA humans stepped from Python (each
  step a jitted call; its own whole-episode jit is not driven here). Its episodes are its own scenarios, not
  CrowdNav's cases, so only the rate compares.
A peer that is not installed is named as such, never timed. Prints one JSON object (env-steps/s per runner,
each round's figure and the load average).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import sys
import time
from pathlib import Path


def ours(seeds, kernels):
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.policies.orca_policy import OrcaPolicy
    from snce_nav.sim.config import SimConfig

    policy = OrcaPolicy(compiled=kernels != "numpy")
    records = run_episodes(policy, SimConfig(), seeds, batch_size=1, kernels=kernels)
    return sum(r.steps for r in records), [(r.outcome.label, round(r.time, 6)) for r in records]


def reference(seeds, persistent):
    import crowdnav_reference as ref

    results = ref.run_orca_robot_episodes(seeds, ref.ReferenceOrcaRobot(persistent=persistent))
    steps = sum(int(round(t / 0.25)) for _, t, _ in results)
    return steps, [(o, round(t, 6)) for o, t, _ in results]


def social_jym_runner(episodes: int):
    """A runner stepping social-jym's SocialNav from Python, or the reason there is none (a string)."""
    try:
        import jax
        import jax.numpy as jnp
        from socialjym.envs.socialnav import SocialNav
        from socialjym.utils.rewards.socialnav_rewards.reward1 import Reward1
    except ImportError as exc:
        return f"not installed ({exc.name or exc})"
    try:
        env = SocialNav(robot_radius=0.3, robot_dt=0.25, humans_dt=0.25, scenario="circular_crossing", n_humans=5,
                        reward_function=Reward1(), humans_policy="orca", circle_radius=4.0)
    except Exception as exc:  # its constructor changes across versions
        return f"installed, but its SocialNav could not be built here ({type(exc).__name__}: {exc})"

    def run(_seeds):
        key = jax.random.PRNGKey(0)
        steps = 0
        for _ in range(episodes):
            state, key, _obs, info, outcome = env.reset(key)
            for _step in range(100):
                goal = info["robot_goal"] - state[-1, :2]
                action = goal / jnp.maximum(jnp.linalg.norm(goal), 1.0)
                out = env.step(state, info, action)
                state, info, outcome = out[0], out[2], out[4]
                steps += 1
                if not bool(outcome["nothing"]):
                    break
        return steps, None

    try:
        run(None)  # compile, and check that its step is what this driver expects
    except Exception as exc:
        return f"installed, but its step API differs from what this script drives ({type(exc).__name__}: {exc})"
    return run


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=100, help="test cases per runner and round")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the in-repo reference
    from snce_nav.sim.config import phase_seeds

    seeds = phase_seeds("test", args.episodes)
    runners = {"ours_whole_episodes": lambda s: ours(s, "episode"), "ours_compiled_step": lambda s: ours(s, "step"),
               "ours_numpy_step": lambda s: ours(s, "numpy")}
    absent = {}
    if importlib.util.find_spec("pyrvo") is not None:
        runners["reference_loop_fresh"] = lambda s: reference(s, False)
        runners["reference_loop_kept"] = lambda s: reference(s, True)
    else:
        absent["reference_loop"] = "not installed (pyrvo, the RVO2 bindings the reference re-statement drives)"
    sj = social_jym_runner(args.episodes)
    if callable(sj):
        runners["social_jym_stepped"] = sj
    else:
        absent["social_jym"] = sj
    ours(seeds[:2], "episode"), ours(seeds[:2], "step")  # compile / warm up
    rates = {name: [] for name in runners}
    episodes = {}
    for _ in range(args.rounds):
        for name, run in runners.items():
            t0 = time.perf_counter()
            steps, eps = run(seeds)
            rates[name].append(round(steps / (time.perf_counter() - t0)))
            episodes[name] = eps
    result = {"episodes": args.episodes, "rounds": args.rounds,
              "env_steps_per_s_median": {k: statistics.median(v) for k, v in rates.items()},
              "env_steps_per_s_rounds": rates, "not_timed": absent,
              "load_average": [round(x, 2) for x in os.getloadavg()]}
    if "reference_loop_fresh" in episodes:  # the reference's fresh-simulator episodes are ours, case by case
        result["reference_fresh_equals_ours"] = episodes["reference_loop_fresh"] == episodes["ours_whole_episodes"]
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
