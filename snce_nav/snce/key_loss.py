"""Social-NCE's InfoNCE of the event encoder's keys, computed by the compiled key kernel
(snce_nav/snce/key_kernel.py) as one autograd function: the batch in pieces on threads, the loss in
forward and the gradients for the query and every encoder weight handed back in backward.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from snce_nav.snce.heads import EventEncoder
from snce_nav.snce.key_kernel import compiled_deep_kernel, compiled_kernel

try:
    import numba
except ImportError:  # pragma: no cover - numba is a pinned dependency
    numba = None

CHUNKS = 8  # the batch is cut into this many pieces, run on the available cores (numba's thread count)
_pools: dict[int, ThreadPoolExecutor] = {}  # by thread count


def _chunked(kernel, q, pos, neg, pos_mask, neg_valid, weights, inv_tau, across, dq, dweights):
    """``kernel`` (``compiled_kernel`` or ``compiled_deep_kernel``) over CHUNKS contiguous pieces of the batch, on up
    to numba's thread count of threads; each piece accumulates into its own gradient buffers, which are
    then added in a fixed order, so the result depends neither on how many threads ran it nor on numba's
    cache. ``weights`` are the kernel's shared arrays, ``dweights`` their gradients (same shapes).

    Why threads here and not a ``prange`` loop in compiled code: numba links the kernel into a parallel
    caller differently when it compiles the caller than when it loads the caller from its cache, and
    under fastmath the two machine codes round differently, so a run's numbers depended on whether the
    cache was warm. The kernel alone compiles to the same code either way."""
    B = q.shape[0]
    n = min(CHUNKS, B)
    pieces = [np.zeros((n,) + w.shape, dtype=np.float32) for w in weights]

    def piece(t: int) -> float:
        b0, b1 = t * B // n, (t + 1) * B // n
        return kernel(q[b0:b1], pos[b0:b1], neg[b0:b1], pos_mask[b0:b1], neg_valid[b0:b1], *weights,
                      inv_tau, across, dq[b0:b1], *(g[t] for g in pieces))

    threads = min(numba.get_num_threads() if numba is not None else 1, n)
    if threads > 1:
        if threads not in _pools:
            _pools[threads] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="snce-key-kernel")
        totals = list(_pools[threads].map(piece, range(n)))
    else:
        totals = [piece(t) for t in range(n)]
    total = 0.0
    for t in range(n):
        total += totals[t]
        for dw, g in zip(dweights, pieces):
            dw += g[t]
    return total


class _FusedInfoNCE(torch.autograd.Function):
    """The loss of ``kernel`` and, in backward, its gradients for q and each weight (computed in forward)."""

    @staticmethod
    def forward(ctx, kernel, pos, neg, pos_mask, neg_valid, temperature, across, q, *weights):
        arrays = [w.detach().contiguous().numpy() for w in weights]
        dq = np.zeros(q.shape, dtype=np.float32)
        dweights = [np.zeros(w.shape, dtype=np.float32) for w in arrays]
        total = _chunked(kernel, q.detach().contiguous().numpy(), pos.detach().contiguous().numpy(),
                         neg.detach().contiguous().numpy(), pos_mask.contiguous().numpy(),
                         neg_valid.contiguous().numpy(), arrays, np.float32(1.0 / temperature), bool(across),
                         dq, dweights)
        count = max(int(pos_mask.sum()), 1)
        ctx.grads = [torch.from_numpy(g / count).to(q.dtype) for g in [dq, *dweights]]
        return q.new_tensor(total / count)

    @staticmethod
    def backward(ctx, grad_out):
        return (None,) * 7 + tuple(g * grad_out for g in ctx.grads)


def fused_info_nce(query, event_encoder, positives, negatives, pos_mask, neg_valid, horizons,
                   temperature: float, across_horizons: bool) -> torch.Tensor:
    """``info_nce`` of the event encoder's keys, computed by the compiled kernel (CPU tensors).

    ``event_encoder``: an ``EventEncoder`` or an ``OfficialEventEncoder`` (heads.py), with or without
    its time branch. ``horizons``: (H,) steps ahead; whatever depends on the horizon only (the time
    branch, through the first layer it feeds) is evaluated once per horizon, in autograd. The kernel
    masks by ``pos_mask`` too.
    """
    ee = event_encoder
    args = (positives, negatives, pos_mask, neg_valid, temperature, across_horizons, query)
    if isinstance(ee, EventEncoder):
        dt = (horizons.to(query) / ee.max_horizon)[:, None]  # (H, 1)
        c = ee.temporal(dt)  # (H, E): per-horizon bias of the first layer
        return _FusedInfoNCE.apply(compiled_kernel, *args, ee.spatial.weight, c, ee.out.weight, ee.out.bias)
    location, out = ee.spatial[0], ee.encoder[-1]
    if ee.temporal is None:  # SpatialEncoder: the joint kernel's form, the location bias as the one horizon's
        c = location.bias.expand(len(horizons), -1)
        return _FusedInfoNCE.apply(compiled_kernel, *args, location.weight, c, out.weight, out.bias)
    hidden = ee.encoder[0]  # Linear(2E, E) on [time, location]
    E = ee.temporal[0].out_features
    time = ee.temporal(ee.time_input(horizons.to(query))[:, None])  # (H, E)
    c = time @ hidden.weight[:, :E].T + hidden.bias  # (H, E): the hidden layer's time columns and bias
    return _FusedInfoNCE.apply(compiled_deep_kernel, *args, location.weight, location.bias, hidden.weight[:, E:], c,
                               out.weight, out.bias)


__all__ = ["fused_info_nce"]
