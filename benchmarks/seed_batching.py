"""Would training the seeds of a study row as one batched model be faster? The matrix products, timed.

The imitation study trains each row's seeds one after another. Stacking S seeds' parameters and running
every layer as one batched product (``baddbmm`` forward, ``bmm`` for the two backward products) would
share the per-call overhead among the seeds. This times exactly those products for every Linear layer of
the official network (``--preset official``; per-human layers on batch x humans rows, the others on batch
rows), once per seed with ``addmm`` / ``mm`` as the trainer does now, and once batched, on one thread.

    python benchmarks/seed_batching.py                # 5 seeds, batch 128, 5 humans
    python benchmarks/seed_batching.py --seeds 10

It prints each layer's time per seed both ways and the ratio (above 1: batching is faster). Only the
network's products are timed, the part that batching could speed up (the key kernel works per sample,
the same either way), so the total ratio bounds the gain for the network's share of a step.
"""
from __future__ import annotations

import argparse
import time

import torch

from snce_nav.learn.bc import build
from snce_nav.learn.bc_net import WorldNet
from snce_nav.learn.presets import resolve

PER_HUMAN = ("human_encoder", "human_head", "joint_embedding", "pairwise", "attention")


def _per_call(fn, repeats: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats


def layer_times(rows: int, out_f: int, in_f: int, seeds: int, repeats: int) -> tuple[float, float]:
    """Seconds per seed for one layer's forward and backward products: separately, then batched."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(seeds, rows, in_f, generator=g)
    w = torch.randn(seeds, out_f, in_f, generator=g)
    b = torch.randn(seeds, 1, out_f, generator=g)
    gy = torch.randn(seeds, rows, out_f, generator=g)
    gw = torch.empty(seeds, out_f, in_f)

    def separate():
        for s in range(seeds):
            torch.addmm(b[s, 0], x[s], w[s].t())
            torch.mm(gy[s].t(), x[s], out=gw[s])
            gy[s] @ w[s]

    def batched():
        torch.baddbmm(b, x, w.transpose(1, 2))
        torch.bmm(gy.transpose(1, 2), x, out=gw)
        torch.bmm(gy, w)

    return _per_call(separate, repeats) / seeds, _per_call(batched, repeats) / seeds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--humans", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=500)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model, _, _ = build(resolve("official", {"method": "social"}))
    chains = WorldNet(model).chains
    print(f"{args.seeds} seeds, batch {args.batch}, {args.humans} humans, 1 thread; microseconds per seed")
    print("| layer | rows | out x in | separate | batched | ratio |")
    print("| --- | --- | --- | --- | --- | --- |")
    total_sep = total_bat = 0.0
    for name, chain in chains.items():
        rows = args.batch * (args.humans if name in PER_HUMAN else 1)
        for i, (weight, _, _) in enumerate(chain):
            out_f, in_f = weight.shape
            sep, bat = layer_times(rows, out_f, in_f, args.seeds, args.repeats)
            total_sep += sep
            total_bat += bat
            print(f"| {name}[{i}] | {rows} | {out_f} x {in_f} | {sep * 1e6:.1f} | {bat * 1e6:.1f} | {sep / bat:.2f} |")
    print(f"| all layers | | | {total_sep * 1e6:.1f} | {total_bat * 1e6:.1f} | {total_sep / total_bat:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
