"""What the Ray path of the sweep runner (snce_nav/jobs/sweep.py) costs against the local pool, and what
a sweep would take on N machines.

    python benchmarks/ray_overhead.py                 # 4 tiny train-bc runs and 8 empty runs, both runners
    python benchmarks/ray_overhead.py --runs 8 --cores 16

Measured here, on this machine, with a Ray cluster the script starts (``ray.init``, ``--cpus`` CPUs):

- the cluster's start and connection (once per sweep: ``--ray`` with no address starts one);
- a small sweep, ``--runs`` train-bc runs of 2 epochs on 30 ORCA demonstrations (the sizes of the
  tests), on the local pool (``--cpus`` at a time) and as Ray tasks: wall time of each and the overhead
  per run;
- ``2 * --runs`` empty runs (``python -c``, writing run.json), which leave only the runner's own cost per run;

each sweep ``--repeats`` times per runner, alternating which goes first, after one warm-up run.

Then the projection: the sweep of ``--report`` (default docs/results/bc-table.json: every row's runs,
``--seeds`` seeds each, the row's committed train minutes per run) packed onto N machines of ``--cores``
cores by longest run first, each run on one core. Assumptions, printed with the table: a worker core is
as fast as this machine's were when the report was made; the runs are independent and CPU-bound, one
core each, and do not slow each other; the evaluation of the checkpoints is outside the committed train
minutes, so it is not in the projection; an empty run's cost on Ray (its share of a core) is added to
every run and the cluster's start once; the demonstration bag is already on the workers (shared filesystem).
Run it on a quiet machine: other processes on the cores change every figure.
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report from the cluster this starts
sys.path.insert(0, str(ROOT))

from snce_nav.jobs.collect import collect  # noqa: E402
from snce_nav.jobs.sweep import POLL_S, Job, connect, run_jobs  # noqa: E402
from snce_nav.studies.specs import Spec, train_command  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402

MACHINES = (1, 2, 4, 8, 16, 32)


def tiny_sweep(work: Path, data: Path, runs: int) -> list[Job]:
    """``runs`` train-bc runs (vanilla / Social-NCE alternating, one seed each) of 2 epochs into ``work``."""
    specs = [Spec("vanilla", demos=30), Spec("social", demos=30, weight=0.1, temperature=0.1)]
    jobs = []
    for i in range(runs):
        spec, seed = specs[i % 2], i // 2
        name = spec.run_name(data, 2, seed, 10)
        jobs.append(Job(name, train_command(spec, data, 2, seed, work / name, 10), work / name))
    return jobs


def empty_runs(work: Path, runs: int) -> list[Job]:
    """Runs that do nothing but start Python and write their run.json: the runner's own cost."""
    write = "import pathlib, sys; pathlib.Path(sys.argv[1], 'run.json').write_text('{}')"
    return [Job(f"empty_{i}", [sys.executable, "-c", write, str(work / f"empty_{i}")], work / f"empty_{i}")
            for i in range(runs)]


def timed(jobs: list[Job], cpus: int, ray: str | None) -> float:
    t0 = time.perf_counter()
    run_jobs(jobs, cpus, ray)
    return time.perf_counter() - t0


def makespan(minutes: list[float], slots: int) -> float:
    """Longest run first onto the earliest free of ``slots`` cores: when the last run ends (minutes)."""
    free = [0.0] * slots
    for m in sorted(minutes, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + m)
    return max(free)


def projection(report: Path, seeds: int, cores: int, overhead_s: float, start_s: float) -> list[str]:
    rows = json.loads(report.read_text())["rows"]
    minutes = [r["train_minutes"] + overhead_s / 60 for r in rows for _ in range(seeds)]
    lines = [f"Projection: {report.name}'s sweep, {len(rows)} configurations x {seeds} seeds = {len(minutes)} runs, "
             f"{sum(minutes):.1f} run-minutes (committed train minutes per run, {min(minutes):.2f}-"
             f"{max(minutes):.2f}, + {overhead_s:.2f} s each: an empty run's share of a core on Ray), on machines of "
             f"{cores} cores:", "",
             "| machines | cores | sweep (min) | runs per hour | speed-up vs 1 machine |",
             "| --- | --- | --- | --- | --- |"]
    one = makespan(minutes, cores) + start_s / 60
    for n in MACHINES:
        span = makespan(minutes, n * cores) + start_s / 60
        lines.append(f"| {n} | {n * cores} | {span:.1f} | {60 * len(minutes) / span:.0f} | {one / span:.2f} |")
    lines += ["", "Assumptions: a worker core is as fast as this machine's were for the report; runs independent, "
              "CPU-bound, one core each, not slowing each other; checkpoint evaluation not included (outside the "
              "committed train minutes); an empty run's cost on Ray (measured above) added to every run, the "
              "cluster start once; the bag already on the workers. A sweep cannot end before its longest run: "
              f"{max(minutes):.1f} min here."]
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=4, help="tiny train-bc runs of the measured sweep")
    ap.add_argument("--cpus", type=int, default=2, help="local pool size and the Ray cluster's CPUs")
    ap.add_argument("--report", type=Path, default=ROOT / "docs/results/bc-table.json")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per configuration of the projected sweep")
    ap.add_argument("--cores", type=int, default=2, help="cores per machine of the projection")
    ap.add_argument("--repeats", type=int, default=2, help="times each sweep runs on each runner (fastest shown)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="ray-overhead-") as tmp:
        work = Path(tmp)
        data = work / "demos"
        collect(policy_name="orca", config=SimConfig(), episodes=30, out_dir=data, noise=0.2, progress=False)
        timed(tiny_sweep(work / "warm-up", data, 1), 1, None)  # the file caches warm, the kernels loaded once
        t0 = time.perf_counter()
        ray = connect("")  # a cluster on this machine
        start = time.perf_counter() - t0
        cpus = ray.cluster_resources().get("CPU", 0)
        walls: dict[tuple[str, str], list[float]] = {}
        for r in range(args.repeats):  # alternating which runner goes first
            for name in (("local", "ray") if r % 2 == 0 else ("ray", "local")):
                address = None if name == "local" else ""
                walls.setdefault(("train-bc", name), []).append(
                    timed(tiny_sweep(work / f"{name}{r}", data, args.runs), args.cpus, address))
                walls.setdefault(("empty", name), []).append(
                    timed(empty_runs(work / f"{name}_empty{r}", 2 * args.runs), args.cpus, address))
        ray.shutdown()
    best = {k: min(v) for k, v in walls.items()}
    per_run = (best["train-bc", "ray"] - best["train-bc", "local"]) / args.runs
    per_empty = (best["empty", "ray"] - best["empty", "local"]) / (2 * args.runs)
    lines = ["", f"Ray overhead on this machine ({args.cpus} runs at a time locally; a Ray cluster of {cpus:g} CPUs "
             f"started here); each sweep the fastest of {args.repeats}:", "",
             "| sweep | local pool (s) | Ray (s) | Ray - local per run (s) |", "| --- | --- | --- | --- |",
             f"| {args.runs} train-bc runs, 2 epochs, 30 demonstrations | {best['train-bc', 'local']:.2f} | "
             f"{best['train-bc', 'ray']:.2f} | {per_run:+.2f} |",
             f"| {2 * args.runs} empty runs (python -c) | {best['empty', 'local']:.2f} | {best['empty', 'ray']:.2f} | "
             f"{per_empty:+.2f} |",
             f"| Ray cluster start and connection, once | - | {start:.2f} | - |", "",
             f"(The local pool looks at its runs every {POLL_S:g} s, so each of its runs ends up to that late.)", ""]
    # what one run costs a core on Ray beyond its own work: an empty run's share of the cluster's CPUs
    lines += projection(args.report, args.seeds, args.cores, best["empty", "ray"] * cpus / (2 * args.runs), start)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
