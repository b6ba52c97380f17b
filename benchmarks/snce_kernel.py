"""The key side of Social-NCE alone: the compiled kernel (snce_nav/snce/key_kernel.py) against plain autograd.

Times forward + backward of the loss for one batch of 128 samples with 4 horizons and 40 social
negatives each (164 keys per sample), given the queries: the event encoder, normalization,
similarities and masked InfoNCE, with gradients into the queries and the event encoder. The sampling
of the keys is done once, outside the timing.

    python benchmarks/snce_kernel.py [--batch 128] [--repeats 300] [--kernel-threads N]

The kernel runs the batch in 8 pieces on numba's threads (all cores unless NUMBA_NUM_THREADS or
--kernel-threads say otherwise); torch (autograd) uses 1 thread.

To compare with an earlier kernel, run it on that commit's kernel (git stash / git checkout REV --
snce_nav/snce/key_kernel.py). Run it on a quiet machine.
"""
from __future__ import annotations

import argparse
import time

import torch

from snce_nav.snce import SocialNCE, SocialNCEConfig
from snce_nav.snce.key_loss import fused_info_nce
from snce_nav.snce.loss import info_nce
from snce_nav.snce.sampling import positive_samples, social_negatives


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--kernel-threads", type=int, default=0, help="numba threads of the kernel (0: numba's default)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    import numba
    if args.kernel_threads:
        numba.set_num_threads(args.kernel_threads)
    g = torch.Generator().manual_seed(0)
    B, H, N = args.batch, 4, 5
    snce = SocialNCE(64, SocialNCEConfig())
    hz = snce.horizons
    pos = positive_samples(torch.randn(B, H, 2, generator=g), 0.05, g)
    neg, neg_mask = social_negatives(torch.randn(B, H, N, 2, generator=g) * 3, torch.ones(B, N, dtype=torch.bool),
                                     0.6, 0.05, g)
    pos_mask = torch.rand(B, H, generator=g) > 0.05
    query = torch.nn.functional.normalize(torch.randn(B, 8, generator=g), dim=-1).requires_grad_()
    ee = snce.event_encoder

    def compiled():
        fused_info_nce(query, ee, pos, neg, pos_mask, neg_mask, hz, 0.1, True).backward()

    def autograd():
        key_pos = ee(pos, hz[None, :])
        key_neg = ee(neg, hz[None, :, None])
        info_nce(query, key_pos, key_neg, pos_mask, neg_mask, 0.1, True).backward()

    print(f"batch {B}, {H} horizons x (1 + {neg.shape[2]}) keys per sample, kernel on {numba.get_num_threads()} "
          "thread(s), autograd on 1")
    print("| key side | ms per batch (forward + backward) |")
    print("| --- | --- |")
    for name, fn in (("compiled kernel", compiled), ("plain autograd", autograd)):
        for _ in range(20):  # warm-up (and numba compilation)
            fn()
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            fn()
        print(f"| {name} | {(time.perf_counter() - t0) / args.repeats * 1e3:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
