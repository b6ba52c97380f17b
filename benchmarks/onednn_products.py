"""torch's default fp32 products (F.linear, through MKL's BLAS) against oneDNN's (``layers.onednn_linear``) on
the SARL network's products, and what the switch does to the lookahead's episodes.

1. Each product shape the lookahead (chunks of 512 candidate states x 5 humans), the training update (100
   states) and the target pass (2,000 states) multiply, timed both ways ``--rounds`` times alternating, at
   each thread count: median microseconds per product and the ratio.
2. The shipped SARL expert's greedy episodes on ``--test`` test cases (and ``--train`` train cases) with
   each product, timed, and the number of episodes whose robot path, outcome or return differ between the two.

    python benchmarks/onednn_products.py [--threads 1 2] [--test 500] [--train 0] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import snce_nav.policies.sarl as sarl  # noqa: E402
from snce_nav.eval.rollout import run_episodes  # noqa: E402
from snce_nav.policies.layers import onednn_available, onednn_linear  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.sim.config import Phase, SimConfig, phase_seeds  # noqa: E402

# (what, rows, inner, out): y (rows, out) = x (rows, inner) W^T
SHAPES = [("lookahead mlp1.0", 2560, 13, 150), ("lookahead mlp1.2", 2560, 150, 100),
          ("lookahead attention.0 / mlp2.0", 2560, 100, 100), ("lookahead mlp2.2", 2560, 100, 50),
          ("lookahead mlp3.0", 512, 56, 150), ("update mlp1.2", 500, 150, 100), ("update joint", 500, 100, 200),
          ("update mlp3.2", 100, 150, 100), ("target mlp1.2", 10000, 150, 100)]


def _time(fn, calls: int) -> float:
    for _ in range(5):
        fn()
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def products(threads: int, rounds: int) -> list[dict]:
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(0)
    rows_out = []
    for what, rows, inner, out in SHAPES:
        x, w, b = (torch.randn(rows, inner, generator=gen), torch.randn(out, inner, generator=gen),
                   torch.randn(out, generator=gen))
        calls = max(20, int(3e8 / (rows * inner * out)))
        t = {"torch": [], "onednn": []}
        for _ in range(rounds):
            t["torch"].append(_time(lambda: F.linear(x, w, b), calls))
            t["onednn"].append(_time(lambda: onednn_linear(x, w, b), calls))
        med = {k: float(np.median(v)) for k, v in t.items()}
        row = {"threads": threads, "product": what, "shape": [rows, inner, out], "torch_us": med["torch"],
               "onednn_us": med["onednn"], "speedup": med["torch"] / med["onednn"]}
        rows_out.append(row)
        print(f"threads {threads} {what:32s} {rows}x{inner}x{out}: torch {med['torch']:8.1f} us, "
              f"oneDNN {med['onednn']:8.1f} us ({row['speedup']:.2f}x)")
    return rows_out


def episodes(phase: Phase, n: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    config, seeds = SimConfig(), phase_seeds(phase, n)
    records, seconds = {}, {}
    for label, product in (("torch", F.linear), ("onednn", onednn_linear), ("torch", F.linear), ("onednn", onednn_linear)):
        sarl.LOOKAHEAD_PRODUCT = product
        t0 = time.perf_counter()
        got = run_episodes(make_policy("sarl"), config, seeds, batch_size=500, phase=phase.value)
        seconds.setdefault(label, []).append(time.perf_counter() - t0)
        records.setdefault(label, got)
    differ = [a.seed for a, b in zip(records["torch"], records["onednn"])
              if not (a.outcome == b.outcome and np.array_equal(a.robot_path, b.robot_path) and a.ret == b.ret)]
    out = {"phase": phase.value, "episodes": n, "threads": threads, "seconds": seconds, "differing_episodes": differ}
    print(f"sarl, {n} {phase.value} cases, {threads} threads: torch {min(seconds['torch']):.2f} s, oneDNN "
          f"{min(seconds['onednn']):.2f} s (best of 2 each); episodes differing: {len(differ)}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--test", type=int, default=500, help="test cases to run both ways (0: skip)")
    parser.add_argument("--train", type=int, default=0, help="train cases to run both ways (0: skip)")
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)
    if not onednn_available():
        print("this torch build has no oneDNN: nothing to compare")
        return 1
    report = {"products": [row for threads in args.threads for row in products(threads, args.rounds)],
              "episodes": [episodes(phase, n, max(args.threads)) for phase, n in
                           ((Phase.TEST, args.test), (Phase.TRAIN, args.train)) if n]}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
