"""The key side of Social-NCE as one compiled loop: event encoder, normalization, similarities, InfoNCE
and the analytic gradients, per sample, without materializing the ~160 key embeddings of every sample.

Why: with autograd, each of the ~21,000 keys of a batch of 128 goes through ~15 tensor passes
(two matrix products, ReLU, norm, clamp, divide, dot, mask, logsumexp, and their backward), which made
the contrastive task cost 4x the imitation task. Here one loop per sample computes the similarities,
the softmax weights, and back-propagates through each key's small MLP while its numbers are in cache.

It computes exactly ``info_nce(q, phi(pos, dt), phi(neg, dt), ...)`` for the ``EventEncoder`` phi
(2-layer MLP on [x, y] plus a per-horizon bias, normalized); ``tests/test_snce.py`` checks the loss and
every gradient against the autograd version. The query q arrives already normalized (its projection head
and normalization stay in autograd), so gradients flow on into the encoder as usual.

Shapes: B samples, H horizons, M negatives per horizon, E hidden units, D embedding dimension.
    q (B, D); pos (B, H, 2); neg (B, H, M, 2); pos_mask (B, H); neg_valid (B, H, M)
    w1 (E, 2); c (H, E) = temporal layer of each horizon (+ its bias); w2 (D, E); b2 (D,)
"""
from __future__ import annotations

import numpy as np
import torch

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a pinned dependency
    njit = None

_NORM_EPS = 1e-12  # as torch.nn.functional.normalize


def _kernel(q, pos, neg, pos_mask, neg_valid, w1, c, w2, b2, inv_tau, across,
            dq, dw1, dc, dw2, db2):
    """Returns the sum over valid positives of -log softmax(positive); accumulates d(sum)/d(inputs).

    Key slot 0 of each horizon is its positive, slots 1..M its negatives.
    """
    B, H, M = neg.shape[0], neg.shape[1], neg.shape[2]
    E, D = w1.shape[0], w2.shape[0]
    K = M + 1
    total = 0.0
    z = np.empty((H, K, E), dtype=np.float32)  # hidden activations of every key of the sample
    o = np.empty((H, K, D), dtype=np.float32)  # unnormalized embeddings
    inv_n = np.empty((H, K), dtype=np.float32)
    xs = np.empty((H, K, 2), dtype=np.float32)  # the keys' locations
    s = np.empty((H, K), dtype=np.float64)  # similarities / tau
    ex = np.empty((H, K), dtype=np.float64)
    g = np.empty((H, K), dtype=np.float64)  # d(loss sum) / d(similarity / tau)
    valid = np.empty((H, K), dtype=np.bool_)
    neg_sum = np.empty(H, dtype=np.float64)
    row_w = np.empty(H, dtype=np.float64)
    den = np.empty(H, dtype=np.float64)
    do = np.empty(D, dtype=np.float32)
    dz = np.empty(E, dtype=np.float32)
    qb = np.empty(D, dtype=np.float32)
    # gradients accumulate in local arrays (the compiler knows they alias nothing) and are added at the end
    a_w1 = np.zeros((E, 2), dtype=np.float32)
    a_c = np.zeros((H, E), dtype=np.float32)
    a_w2 = np.zeros((D, E), dtype=np.float32)
    a_b2 = np.zeros(D, dtype=np.float32)
    for b in range(B):
        for d in range(D):
            qb[d] = q[b, d]
        mx = -np.inf
        # pass 1: every key's embedding and its similarity with the query
        for h in range(H):
            for k in range(K):
                ok = pos_mask[b, h] and (k == 0 or neg_valid[b, h, k - 1])
                valid[h, k] = ok
                if not ok:
                    continue
                if k == 0:
                    x0 = pos[b, h, 0]
                    x1 = pos[b, h, 1]
                else:
                    x0 = neg[b, h, k - 1, 0]
                    x1 = neg[b, h, k - 1, 1]
                xs[h, k, 0] = x0
                xs[h, k, 1] = x1
                for e in range(E):
                    v = w1[e, 0] * x0 + w1[e, 1] * x1 + c[h, e]
                    z[h, k, e] = v if v > 0 else 0
                nn = np.float32(0)
                dot = np.float32(0)
                for d in range(D):
                    acc = b2[d]
                    for e in range(E):
                        acc += w2[d, e] * z[h, k, e]
                    o[h, k, d] = acc
                    nn += acc * acc
                    dot += acc * qb[d]
                inv = np.float32(1) / max(np.sqrt(nn), np.float32(_NORM_EPS))
                inv_n[h, k] = inv
                sv = dot * inv * inv_tau
                s[h, k] = sv
                if sv > mx:
                    mx = sv
        if mx == -np.inf:
            continue
        # the softmax of each valid positive over itself and its negatives
        for h in range(H):
            neg_sum[h] = 0.0
            row_w[h] = 0.0
            for k in range(K):
                ex[h, k] = np.exp(s[h, k] - mx) if valid[h, k] else 0.0
                g[h, k] = 0.0
            for k in range(1, K):
                neg_sum[h] += ex[h, k]
        for h in range(H):
            if not pos_mask[b, h]:
                continue
            dn = ex[h, 0]
            if across:
                for hh in range(H):
                    dn += neg_sum[hh]
            else:
                dn += neg_sum[h]
            den[h] = dn
            total += mx + np.log(dn) - s[h, 0]
            g[h, 0] += ex[h, 0] / dn - 1.0
            if across:
                for hh in range(H):
                    row_w[hh] += 1.0 / dn
            else:
                row_w[h] += 1.0 / dn
        for h in range(H):
            for k in range(1, K):
                g[h, k] = ex[h, k] * row_w[h]
        # pass 2: back-propagate through normalization, the similarity and the event encoder
        for h in range(H):
            for k in range(K):
                if not valid[h, k]:
                    continue
                gs = np.float32(g[h, k] * inv_tau)
                inv = inv_n[h, k]
                kq = np.float32(0)
                for d in range(D):
                    kq += o[h, k, d] * qb[d]
                kq *= inv
                for d in range(D):
                    dq[b, d] += gs * o[h, k, d] * inv
                    do[d] = gs * (qb[d] - o[h, k, d] * inv * kq) * inv
                    a_b2[d] += do[d]
                    for e in range(E):
                        a_w2[d, e] += do[d] * z[h, k, e]
                x0 = xs[h, k, 0]
                x1 = xs[h, k, 1]
                for e in range(E):
                    dz[e] = 0
                for d in range(D):
                    for e in range(E):
                        dz[e] += do[d] * w2[d, e]
                for e in range(E):
                    if z[h, k, e] <= 0:
                        dz[e] = 0
                    a_w1[e, 0] += dz[e] * x0
                    a_w1[e, 1] += dz[e] * x1
                    a_c[h, e] += dz[e]
    dw1 += a_w1
    dc += a_c
    dw2 += a_w2
    db2 += a_b2
    return total


_compiled = njit(cache=True, fastmath=True, error_model="numpy")(_kernel) if njit is not None else _kernel


class _FusedInfoNCE(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q, w1, c, w2, b2, pos, neg, pos_mask, neg_valid, temperature, across):
        qa = q.detach().contiguous().numpy()
        grads = [np.zeros(t.shape, dtype=np.float32) for t in (q, w1, c, w2, b2)]
        total = _compiled(qa, pos.detach().contiguous().numpy(), neg.detach().contiguous().numpy(),
                          pos_mask.contiguous().numpy(), neg_valid.contiguous().numpy(),
                          w1.detach().contiguous().numpy(), c.detach().contiguous().numpy(),
                          w2.detach().contiguous().numpy(), b2.detach().contiguous().numpy(),
                          np.float32(1.0 / temperature), bool(across), *grads)
        count = max(int(pos_mask.sum()), 1)
        ctx.grads = [torch.from_numpy(g / count).to(q.dtype) for g in grads]
        return q.new_tensor(total / count)

    @staticmethod
    def backward(ctx, grad_out):
        gq, gw1, gc, gw2, gb2 = (g * grad_out for g in ctx.grads)
        return gq, gw1, gc, gw2, gb2, None, None, None, None, None, None


def fused_info_nce(query, event_encoder, positives, negatives, pos_mask, neg_valid, horizons,
                   temperature: float, across_horizons: bool) -> torch.Tensor:
    """``info_nce`` of the event encoder's keys, computed by the compiled kernel (CPU tensors).

    ``horizons``: (H,) steps ahead; the event encoder's temporal layer is evaluated once per horizon.
    """
    ee = event_encoder
    dt = (horizons.to(query) / ee.max_horizon)[:, None]  # (H, 1)
    c = ee.temporal(dt)  # (H, E): per-horizon bias of the first layer, through autograd
    return _FusedInfoNCE.apply(query, ee.spatial.weight, c, ee.out.weight, ee.out.bias, positives, negatives,
                               pos_mask, neg_valid & pos_mask[:, :, None], temperature, across_horizons)


__all__ = ["fused_info_nce"]
