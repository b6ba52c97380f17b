"""Throughput figures of the simulator and the in-process evaluation (``snce-nav bench``)."""
from __future__ import annotations

import json
import platform
import resource
import statistics
import time
import tracemalloc
from pathlib import Path

from snce_nav.eval.runner import run_batch, run_episodes
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim.config import SimConfig, phase_seeds

REFERENCE_TEST500_S = 5.1  # CrowdNav's CrowdSim + RVO2, one process, this machine (issue 2)


def run_bench(repeats: int = 3, b1_episodes: int = 50) -> dict:
    """Median wall times over ``repeats`` runs; start-up (imports, JIT compilation) excluded."""
    config = SimConfig()
    seeds = phase_seeds("test", 500)
    run_batch(OrcaPolicy(), config, seeds[:4])  # compile / warm up

    times, steps = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        records = run_batch(OrcaPolicy(), config, seeds)
        times.append(time.perf_counter() - t0)
        steps = sum(r.steps for r in records)
    t500 = statistics.median(times)

    b1_times, b1_steps = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        recs = run_episodes(OrcaPolicy(), config, seeds[:b1_episodes], batch_size=1)
        b1_times.append(time.perf_counter() - t0)
        b1_steps = sum(r.steps for r in recs)
    t1 = statistics.median(b1_times)

    tracemalloc.start()
    run_batch(OrcaPolicy(), config, seeds)
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "orca_test500_s": round(t500, 4),
        "speedup_vs_reference": round(REFERENCE_TEST500_S / t500, 1),
        "env_steps_per_s_b500": round(steps / t500),
        "env_steps_per_s_b1": round(b1_steps / t1),
        "steps_test500": steps,
        "peak_traced_mb_b500": round(traced_peak / 2**20, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "repeats": repeats,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def format_bench(result: dict) -> str:
    rows = [
        ("500 test cases, ORCA robot, B=500", f"{result['orca_test500_s']:.3f} s "
         f"({result['speedup_vs_reference']}x the reference's {REFERENCE_TEST500_S} s)"),
        ("env-steps/s at B=500", f"{result['env_steps_per_s_b500']:,}"),
        ("env-steps/s at B=1", f"{result['env_steps_per_s_b1']:,}"),
        ("peak traced memory, B=500 run", f"{result['peak_traced_mb_b500']} MiB"),
        ("peak RSS of the process", f"{result['peak_rss_mb']} MiB"),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}} | {v}" for k, v in rows)


def write_bench(result: dict, path: Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(result, indent=2) + "\n")
