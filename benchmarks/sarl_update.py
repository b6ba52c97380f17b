"""What one SARL value-network update costs: torch's autograd + SGD against the fused update.

Both steps train their own copy of the shipped expert's value network on the same batches of ``--batch``
joint states (5 humans, one in ten absent) drawn from a fixed generator; each is timed over ``--updates``
updates after ``--warmup``, alternating the two ``--rounds`` times, at each thread count given. Prints one
line per (threads, update) with the median ms per update over the rounds and the ratio, and the largest
gap between the two copies' parameters after the last round (float rounding only: the fused update sums in
another order).

    python benchmarks/sarl_update.py [--threads 1 2] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from snce_nav.policies.sarl import DEFAULT_CHECKPOINT, load_value_network  # noqa: E402
from snce_nav.rl.sarl_step import make_step  # noqa: E402


def batches(n: int, size: int, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        mask = torch.rand(size, 5, generator=gen) >= 0.1
        out.append({"state": torch.randn(size, 5, 13, generator=gen), "mask": mask,
                    "value": torch.rand(size, generator=gen)})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)
    data = batches(args.updates, args.batch)
    results = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        models = {how: load_value_network(DEFAULT_CHECKPOINT).train() for how in ("autograd", "fused")}
        steps = {how: make_step(model, how, "sgd", 1e-3, 0.9) for how, model in models.items()}
        for how, step in steps.items():
            for batch in data[:args.warmup]:
                step(batch)
        times: dict[str, list[float]] = {how: [] for how in steps}
        for _ in range(args.rounds):
            for how, step in steps.items():
                t0 = time.perf_counter()
                for batch in data:
                    step(batch)
                times[how].append((time.perf_counter() - t0) / len(data) * 1e3)
        gap = max(float((a - b).abs().max()) for a, b in zip(models["autograd"].state_dict().values(),
                                                                models["fused"].state_dict().values()))
        med = {how: float(np.median(t)) for how, t in times.items()}
        row = {"threads": threads, "batch": args.batch, "autograd_ms": med["autograd"], "fused_ms": med["fused"],
               "speedup": med["autograd"] / med["fused"], "max_param_gap": gap,
               "rounds_ms": {how: [round(x, 4) for x in t] for how, t in times.items()}}
        results.append(row)
        print(f"threads {threads}: autograd {med['autograd']:.3f} ms, fused {med['fused']:.3f} ms per update of "
              f"{args.batch} states ({row['speedup']:.2f}x); parameters apart by at most {gap:.1e} after "
              f"{args.warmup + args.rounds * args.updates} updates")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
