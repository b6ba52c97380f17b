"""The ``snce-nav bench`` job: throughput of the simulator and of the in-process evaluation, and the
whole-process time of ``snce-nav evaluate`` (start-up included). Every figure it prints it measured."""
from __future__ import annotations

import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

from snce_nav.eval.rollout import run_batch, run_episodes
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim.config import SimConfig, phase_seeds

EVALUATE_ARGS = ("evaluate", "--policy", "orca", "--episodes", "500", "--no-progress")


def snce_nav_command() -> list[str]:
    """How a user starts the command line: the ``snce-nav`` console script of this interpreter's
    environment, or ``python -m snce_nav.cli.main`` where there is none (a source checkout)."""
    script = Path(sys.executable).parent / "snce-nav"
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    found = shutil.which("snce-nav")
    return [found] if found else [sys.executable, "-m", "snce_nav.cli.main"]


def whole_process_seconds(runs: int = 5, command: list[str] | None = None) -> dict:
    """Wall time of ``snce-nav evaluate --policy orca --episodes 500 --no-progress`` as a whole process
    (interpreter start, imports, loading the compiled kernels, the 500 episodes, the table), ``runs`` times
    after one run that is not counted (it compiles the kernels if their cache is cold)."""
    command = list(command or snce_nav_command()) + list(EVALUATE_ARGS)

    def once() -> float:
        t0 = time.perf_counter()
        proc = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} exited {proc.returncode}: {proc.stderr.strip()[-500:]}")
        return wall

    from snce_nav.sim import orca_aot

    once()
    walls = [once() for _ in range(max(1, runs))]
    # The runs inherit this environment, so they find (or miss) the same compiled kernels as this check.
    return {"median_s": round(statistics.median(walls), 3), "min_s": round(min(walls), 3),
            "max_s": round(max(walls), 3), "runs": len(walls), "command": " ".join(command),
            "orca_kernel": orca_aot.status()}


def run_bench(repeats: int = 3, b1_episodes: int = 50, process_runs: int = 5) -> dict:
    """Median wall times over ``repeats`` runs (start-up, imports and JIT compilation excluded), then the
    whole-process time of the evaluate command over ``process_runs`` runs (start-up included; 0: skip).

    The ORCA robot's 500 test cases run at B = 500 and at B = 1 as the in-process runner plays them (whole
    episodes in one compiled call each); ``b1_episodes`` of them also one compiled simulator step per call
    (what a gymnasium user or a ROS lane pays per step) and on the numpy step (the path before the compiled
    step). Each repeat runs every variant once, alternating, so a changing load falls on all of them."""
    config = SimConfig()
    seeds = phase_seeds("test", 500)
    run_batch(OrcaPolicy(), config, seeds[:4])  # compile / warm up
    run_batch(OrcaPolicy(), config, seeds[:4], kernels="step")

    variants = {
        "b500": lambda: run_batch(OrcaPolicy(), config, seeds),
        "b1": lambda: run_episodes(OrcaPolicy(), config, seeds, batch_size=1),
        "b1_stepped": lambda: run_episodes(OrcaPolicy(), config, seeds[:b1_episodes], batch_size=1, kernels="step"),
        "b1_numpy": lambda: run_episodes(OrcaPolicy(compiled=False), config, seeds[:b1_episodes], batch_size=1,
                                         kernels="numpy"),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    steps: dict[str, int] = {}
    for _ in range(repeats):
        for name, run in variants.items():
            t0 = time.perf_counter()
            records = run()
            times[name].append(time.perf_counter() - t0)
            steps[name] = sum(r.steps for r in records)
    rate = {name: round(steps[name] / statistics.median(times[name])) for name in variants}

    tracemalloc.start()
    run_batch(OrcaPolicy(), config, seeds)
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    from snce_nav.sim import step_kernels

    result = {
        "orca_test500_s": round(statistics.median(times["b500"]), 4),
        "env_steps_per_s_b500": rate["b500"],
        "env_steps_per_s_b1": rate["b1"],
        "env_steps_per_s_b1_stepped": rate["b1_stepped"],
        "env_steps_per_s_b1_numpy": rate["b1_numpy"],
        "steps_test500": steps["b500"],
        "b1_stepped_episodes": b1_episodes,
        "step_kernels": step_kernels.KERNEL,
        "peak_traced_mb_b500": round(traced_peak / 2**20, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "repeats": repeats,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    import torch

    result["torch_threads"] = torch.get_num_threads()  # the decision figures' (intra-op threads)
    result.update(gym_figures(repeats))
    result.update(decision_figures())
    if process_runs > 0:
        result["evaluate_orca500_process"] = whole_process_seconds(process_runs)
    return result


DECISION_POLICIES = {"sarl": "sarl_decision", "bc-snce": "bc_snce_decision", "rainbow-snce": "rainbow_snce_decision"}


def decision_latency(policy, config: SimConfig, episodes: int = 10) -> dict:
    """The wall time of each ``policy.act`` (one observation, B = 1) along the first ``episodes`` test cases, the
    policy deciding its own episodes, after 20 decisions not counted: p50 and p99 in ms, and the count."""
    import numpy as np

    from snce_nav.sim.crowd_sim import CrowdSim

    sim = CrowdSim(config)
    policy.reset(config, 1)
    obs = sim.reset([1000])
    for _ in range(20):
        policy.act(obs)
    waits = []
    for seed in phase_seeds("test", episodes):
        obs = sim.reset([seed])
        while not sim.done[0]:
            t0 = time.perf_counter()
            action = policy.act(obs)
            waits.append(time.perf_counter() - t0)
            obs, _ = sim.step(action)
    return {"p50_ms": round(float(np.percentile(waits, 50)) * 1e3, 4),
            "p99_ms": round(float(np.percentile(waits, 99)) * 1e3, 4), "decisions": len(waits)}


def decision_figures(episodes: int = 10) -> dict:
    """Decision latency at B = 1 in process (``decision_latency``) per shipped policy, keys
    ``<policy>_decision_p50_ms`` / ``_p99_ms``."""
    from snce_nav.policies.registry import make_policy

    out = {}
    for name, key in DECISION_POLICIES.items():
        figures = decision_latency(make_policy(name), SimConfig(), episodes)
        out[f"{key}_p50_ms"], out[f"{key}_p99_ms"] = figures["p50_ms"], figures["p99_ms"]
    return out


def gym_figures(repeats: int = 3, episodes: int = 100, num_envs: int = 500, vector_steps: int = 200) -> dict:
    """Steps/s of the gymnasium environments (median of ``repeats``). ``CrowdNavEnv``: the ORCA robot's recorded
    actions of ``episodes`` test cases replayed through reset(seed) and step (resets inside the timing; no policy
    computed). ``CrowdNavVectorEnv`` with ``num_envs`` sub-environments from the first test case, ``vector_steps``
    steps with autoreset, the actions the ORCA robot's (OrcaPolicy.act on the simulator's observation, inside the
    timing); the figure counts the sub-environments that moved (not the autoreset steps)."""
    from snce_nav.sim.gym_env import CrowdNavEnv
    from snce_nav.sim.gym_vector import CrowdNavVectorEnv

    config = SimConfig()
    records = run_batch(OrcaPolicy(), config, phase_seeds("test", episodes))
    env = CrowdNavEnv(config)

    def single() -> int:
        for r in records:
            env.reset(seed=r.seed)
            for a in r.actions:
                env.step(a)
        return sum(r.steps for r in records)

    venv, robot = CrowdNavVectorEnv(num_envs, config), OrcaPolicy()
    robot.reset(config, num_envs)

    def vector() -> int:
        venv.reset(seed=1000)
        moved, restarts = 0, 0
        for _ in range(vector_steps):
            _, _, terminated, truncated, _ = venv.step(robot.act(venv.sim.observe()))
            moved += num_envs - restarts
            restarts = int((terminated | truncated).sum())
        return moved

    rates = {}
    for name, run in (("gym_env_steps_per_s", single), ("gym_vector_env_steps_per_s", vector)):
        run()  # warm up
        times, count = [], 0
        for _ in range(repeats):
            t0 = time.perf_counter()
            count = run()
            times.append(time.perf_counter() - t0)
        rates[name] = round(count / statistics.median(times))
    rates["gym_vector_num_envs"] = num_envs
    return rates


ROWS = (  # (key, label, format) of the figures format_bench prints when the result has them
    ("env_steps_per_s_b500", "env-steps/s at B=500 (ORCA robot, whole episodes compiled)", "{:,}"),
    ("env_steps_per_s_b1", "env-steps/s at B=1 (ORCA robot, whole episodes compiled)", "{:,}"),
    ("env_steps_per_s_b1_stepped", "env-steps/s at B=1, one compiled step per call", "{:,}"),
    ("env_steps_per_s_b1_numpy", "env-steps/s at B=1, the numpy step", "{:,}"),
    ("gym_env_steps_per_s", "gymnasium CrowdNavEnv.step, steps/s", "{:,}"),
    ("gym_vector_env_steps_per_s", "gymnasium CrowdNavVectorEnv (500 envs), env-steps/s", "{:,}"),
    ("sarl_decision_p50_ms", "SARL decision at B=1, p50 ms", "{}"),
    ("sarl_decision_p99_ms", "SARL decision at B=1, p99 ms", "{}"),
    ("bc_snce_decision_p50_ms", "bc-snce decision at B=1, p50 ms", "{}"),
    ("bc_snce_decision_p99_ms", "bc-snce decision at B=1, p99 ms", "{}"),
    ("rainbow_snce_decision_p50_ms", "rainbow-snce decision at B=1, p50 ms", "{}"),
    ("rainbow_snce_decision_p99_ms", "rainbow-snce decision at B=1, p99 ms", "{}"),
)


def format_bench(result: dict) -> str:
    rows = [("500 test cases, ORCA robot, B=500", f"{result['orca_test500_s']:.3f} s (in process, start-up excluded)")]
    rows += [(label, fmt.format(result[key])) for key, label, fmt in ROWS if key in result]
    rows += [
        ("peak traced memory, B=500 run", f"{result['peak_traced_mb_b500']} MiB"),
        ("peak RSS of the process", f"{result['peak_rss_mb']} MiB"),
    ]
    proc = result.get("evaluate_orca500_process")
    if proc is not None:
        rows.append(("evaluate --policy orca --episodes 500, whole process",
                     f"{proc['median_s']:.3f} s median of {proc['runs']} (range {proc['min_s']:.3f}-"
                     f"{proc['max_s']:.3f} s; start-up included)"))
        rows.append(("ORCA kernels of those runs", proc.get("orca_kernel", "?")))
    if "load_average" in result:
        rows.append(("load average (1, 5, 15 min) at the end", " ".join(str(x) for x in result["load_average"])))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}} | {v}" for k, v in rows)


def write_bench(result: dict, path: Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(result, indent=2) + "\n")
