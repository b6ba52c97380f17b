"""Training speed of `snce-nav train-bc`: seconds per epoch per 10k samples.

Times the trainer's own epoch loop (`snce_nav.learn.bc.run_epoch`: batch 128, Adam, 1 torch thread)
for vanilla, random and Social-NCE, fused (the default of train-bc: the network's hand-written
backward, flat Adam, the compiled key kernel) and with plain autograd (`train-bc --no-fused`).

    python benchmarks/bc_speed.py                       # synthetic samples of the real shapes
    python benchmarks/bc_speed.py --data DIR --demos 500  # samples from a demonstration bag
    python benchmarks/bc_speed.py --profile vanilla       # where one method's fused step spends its time

Quoted for comparison, not measured by this script: the official Social-NCE code took 0.5 s (vanilla)
and 1.2 s (Social-NCE) per 10k samples, timed once on the 2-core development machine.
Run it on a quiet machine: another busy process on the 2 cores changes the figures. The key kernel
uses numba's threads (every core unless NUMBA_NUM_THREADS says otherwise); NUMBA_NUM_THREADS=1 gives
the one-core figures.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from snce_nav.learn.bc import build, run_epoch
from snce_nav.learn.bc_config import BCArgs
from snce_nav.learn.demos import DemoTensors, load_demonstrations

REFERENCE = {"vanilla": 0.5, "random": None, "social": 1.2}


def synthetic(samples: int, humans: int = 5, horizons: int = 4, seed: int = 0) -> DemoTensors:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return DemoTensors(state=r(samples, humans, 13), human_mask=torch.ones(samples, humans, dtype=torch.bool),
                       label=r(samples, 2), robot_future=r(samples, horizons, 2),
                       human_future=r(samples, horizons, humans, 2) * 3,
                       future_mask=torch.rand(samples, horizons, generator=g) > 0.05,
                       episode=torch.zeros(samples, dtype=torch.int64), horizons=tuple(range(1, horizons + 1)),
                       episodes=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help="demonstration bag (default: synthetic samples)")
    ap.add_argument("--demos", type=int, default=500)
    ap.add_argument("--samples", type=int, default=20_000, help="synthetic samples per epoch")
    ap.add_argument("--epochs", type=int, default=2, help="timed epochs (after one warm-up epoch)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--profile", choices=("vanilla", "random", "social"),
                    help="instead of the table: torch.profiler's operator table for 100 fused batches of this method")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    data = (load_demonstrations(args.data, args.demos, (1, 2, 3, 4)) if args.data else synthetic(args.samples))
    import numba
    print(f"{len(data)} samples, batch 128, {args.threads} torch thread(s), key kernel on {numba.get_num_threads()} "
          "numba thread(s)")
    if args.profile:
        return profile(args.profile, data)
    print("| method | training step | s per epoch per 10k samples | reference | speed-up |")
    print("| --- | --- | --- | --- | --- |")
    for method, fused in (("vanilla", True), ("vanilla", False), ("random", True), ("social", True),
                          ("social", False)):
        bc, model, snce, opt, gen = warmed_up(method, fused, data)
        t0 = time.perf_counter()
        for _ in range(args.epochs):
            run_epoch(model, snce, opt, data, bc, gen)
        per10k = (time.perf_counter() - t0) / args.epochs / len(data) * 10_000
        ref = REFERENCE[method]
        kernel = "fused" if fused else "autograd"
        speed = f"{ref / per10k:.1f}x" if ref else "-"
        print(f"| {method} | {kernel} | {per10k:.3f} | {ref if ref else '-'} | {speed} |")
    return 0


def warmed_up(method: str, fused: bool, data: DemoTensors):
    """The trainer's objects for one method, after 20 batches of warm-up (and numba compilation)."""
    bc = BCArgs(method=method, progress=False, fused=fused)
    torch.manual_seed(0)
    model, snce, opt = build(bc)
    gen = torch.Generator().manual_seed(0)
    run_epoch(model, snce, opt, data, bc, gen, max_batches=20)
    return bc, model, snce, opt, gen


def profile(method: str, data: DemoTensors, batches: int = 100) -> int:
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    bc, model, snce, opt, gen = warmed_up(method, True, data)
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        run_epoch(model, snce, opt, data, bc, gen, max_batches=batches)
    print(f"{method}, fused step, {batches} batches of 128 (times include the profiler's own overhead)")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
