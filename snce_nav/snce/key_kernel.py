"""The key side of Social-NCE as one compiled loop: event encoder, normalization, similarities, InfoNCE
and the analytic gradients, per sample, without materializing the ~160 key embeddings of every sample.

Why: with autograd, each of the ~21,000 keys of a batch of 128 goes through ~15 tensor passes
(two matrix products, ReLU, norm, clamp, divide, dot, mask, logsumexp, and their backward), which made
the contrastive task cost 4x the imitation task. Here one loop per sample computes the similarities,
the softmax weights, and back-propagates through each key's small MLP while its numbers are in cache.

It computes exactly ``info_nce(q, phi(pos, dt), phi(neg, dt), ...)`` for the ``EventEncoder`` phi
(2-layer MLP on [x, y] plus a per-horizon bias, normalized; ``_kernel``) and for the official code's
encoders (``OfficialEventEncoder``: its spatial one has the same form, its temporal one a location layer
more, ``_deep_kernel``); ``tests/test_snce.py`` checks the loss and every gradient against the autograd
version. The query q arrives already normalized (its projection head
and normalization stay in autograd), so gradients flow on into the encoder as usual. This module holds
the compiled per-sample loops; snce_nav/snce/key_loss.py runs them over a batch as one autograd function.

Shapes: B samples, H horizons, M negatives per horizon, E hidden units, D embedding dimension.
    q (B, D); pos (B, H, 2); neg (B, H, M, 2); pos_mask (B, H); neg_valid (B, H, M)
    w1 (E, 2); c (H, E) = temporal layer of each horizon (+ its bias); w2 (D, E); b2 (D,)
"""
from __future__ import annotations

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a pinned dependency
    njit = None

_NORM_EPS = 1e-12  # as torch.nn.functional.normalize


def _add_rows(out, weights, rows):
    """out += weights @ rows: out (K,), weights (R,), rows (R, K), four rows per pass over the K columns
    (unroll and jam: one load and store of ``out`` per four multiply-adds)."""
    R, K = rows.shape
    R4 = R - R % 4
    for r in range(0, R4, 4):
        wa, wb, wc, wd = weights[r], weights[r + 1], weights[r + 2], weights[r + 3]
        ra, rb, rc, rd = rows[r], rows[r + 1], rows[r + 2], rows[r + 3]
        for j in range(K):
            out[j] += wa * ra[j] + wb * rb[j] + wc * rc[j] + wd * rd[j]
    for r in range(R4, R):
        w = weights[r]
        row = rows[r]
        for j in range(K):
            out[j] += w * row[j]


def _horizon_table(c, K1):
    """(E, H * K1): each horizon's term c[h] (H, E) spread over its K1 keys."""
    H, E = c.shape
    ck = np.empty((E, H * K1), dtype=np.float32)
    for e in range(E):
        for h in range(H):
            for j in range(h * K1, (h + 1) * K1):
                ck[e, j] = c[h, e]
    return ck


def _load_sample(b, q, pos, neg, pos_mask, neg_valid, qb, x0, x1, valid):
    """Sample b's query into qb and its keys side by side: key j = h * (M + 1) + k, k = 0 the positive of
    horizon h, k >= 1 its negatives; ``valid`` says which enter the loss. False (nothing loaded) when the
    sample has no valid positive."""
    H, M = neg.shape[1], neg.shape[2]
    any_pos = False
    for h in range(H):
        any_pos = any_pos or pos_mask[b, h]
    if not any_pos:
        return False
    for d in range(qb.shape[0]):
        qb[d] = q[b, d]
    K1 = M + 1
    for h in range(H):
        j0 = h * K1
        x0[j0] = pos[b, h, 0]
        x1[j0] = pos[b, h, 1]
        valid[j0] = pos_mask[b, h]
        for m in range(M):
            x0[j0 + 1 + m] = neg[b, h, m, 0]
            x1[j0 + 1 + m] = neg[b, h, m, 1]
            valid[j0 + 1 + m] = pos_mask[b, h] and neg_valid[b, h, m]
    return True


def _info_nce_grads(total, b, o, qb, valid, pos_mask, inv_tau, across, nn, dot, inv, kq, s, ex, neg_sum, row_w, gs):
    """From sample b's unnormalized embeddings o (D, K) and its query qb: the norms, the similarities s, the
    softmax of each valid positive over itself and its negatives; adds its terms to ``total`` (returned)
    and leaves in ``gs`` d(loss sum) / d(q . key) of every key."""
    H = pos_mask.shape[1]
    K = valid.shape[0]
    K1 = K // H
    D = qb.shape[0]
    for j in range(K):
        nn[j] = 0
        dot[j] = 0
    for d in range(D):
        qd = qb[d]
        for j in range(K):
            nn[j] += o[d, j] * o[d, j]
            dot[j] += o[d, j] * qd
    mx = -np.inf
    for j in range(K):
        inv[j] = np.float32(1) / max(np.sqrt(nn[j]), np.float32(_NORM_EPS))
        kq[j] = dot[j] * inv[j]
        s[j] = kq[j] * inv_tau
        if valid[j] and s[j] > mx:
            mx = s[j]
    # the softmax of each valid positive over itself and its negatives
    for j in range(K):
        ex[j] = np.exp(s[j] - mx) if valid[j] else 0.0
    for h in range(H):
        acc = 0.0
        for j in range(h * K1 + 1, (h + 1) * K1):
            acc += ex[j]
        neg_sum[h] = acc
        row_w[h] = 0.0
    for h in range(H):
        gs[h * K1] = 0
        if not pos_mask[b, h]:
            continue
        dn = ex[h * K1]
        if across:
            for hh in range(H):
                dn += neg_sum[hh]
        else:
            dn += neg_sum[h]
        total += mx + np.log(dn) - s[h * K1]
        gs[h * K1] = np.float32((ex[h * K1] / dn - 1.0) * inv_tau)
        if across:
            for hh in range(H):
                row_w[hh] += 1.0 / dn
        else:
            row_w[h] += 1.0 / dn
    for h in range(H):
        for j in range(h * K1 + 1, (h + 1) * K1):
            gs[j] = np.float32(ex[j] * row_w[h] * inv_tau)
    return total


def _normalization_backward(od, qd, gs, inv, kq):
    """Row d of the embeddings: overwrites o[d] with d(loss)/d(o[d]) through q . o / |o|; returns the
    row's contributions to d(loss)/d(q[d]) and to the output bias."""
    acc_q = np.float32(0)
    acc_b = np.float32(0)
    for j in range(od.shape[0]):
        kd = od[j] * inv[j]
        acc_q += gs[j] * kd
        g = gs[j] * (qd - kd * kq[j]) * inv[j]
        od[j] = g
        acc_b += g
    return acc_q, acc_b

def _embed(o, w2, b2, z):
    """The output layer: o = w2 z + b2, (D, K) from the hidden activations z (E, K)."""
    for d in range(o.shape[0]):
        od = o[d]
        bd = b2[d]
        for j in range(od.shape[0]):
            od[j] = bd
        _add_rows(od, w2[d], z)


def _output_backward(o, qb, gs, inv, kq, z, a_q, a_b2, a_w2):
    """Back through the normalization (o becomes d(loss)/d(o)) and the output layer: the sample's
    d(loss)/d(q) into a_q, and adds to the bias's and weight's accumulators a_b2, a_w2; the weight's
    gradient takes four hidden units at a time (unroll and jam)."""
    D, K = o.shape
    E = z.shape[0]
    E4 = E - E % 4
    for d in range(D):
        acc_q, acc_b = _normalization_backward(o[d], qb[d], gs, inv, kq)
        a_q[d] = acc_q
        a_b2[d] += acc_b
        od = o[d]
        for e in range(0, E4, 4):
            za = z[e]
            zb = z[e + 1]
            zc = z[e + 2]
            zd = z[e + 3]
            sa = np.float32(0)
            sb = np.float32(0)
            sc = np.float32(0)
            sd = np.float32(0)
            for j in range(K):
                g = od[j]
                sa += g * za[j]
                sb += g * zb[j]
                sc += g * zc[j]
                sd += g * zd[j]
            a_w2[d, e] += sa
            a_w2[d, e + 1] += sb
            a_w2[d, e + 2] += sc
            a_w2[d, e + 3] += sd
        for e in range(E4, E):
            ze = z[e]
            acc = np.float32(0)
            for j in range(K):
                acc += od[j] * ze[j]
            a_w2[d, e] += acc


def _kernel(q, pos, neg, pos_mask, neg_valid, w1, c, w2, b2, inv_tau, across,
            dq, dw1, dc, dw2, db2):
    """Returns the sum over valid positives of -log softmax(positive); accumulates d(sum)/d(inputs).

    The H * (M + 1) keys of a sample are laid out side by side (key j = h * (M + 1) + k; k = 0 is the
    positive of horizon h, k >= 1 its negatives), so every inner loop runs over all K keys, contiguous,
    and the compiler vectorizes it: the horizon term of the first layer is spread once into an (E, K)
    table instead of being added horizon by horizon over 41-key pieces, and the three E x D products
    take four rows per pass over the keys (unroll and jam: one load and store of the running sum per four
    multiply-adds). Invalid keys are computed like the others but get zero weight.
    """
    B, H, M = neg.shape[0], neg.shape[1], neg.shape[2]
    E, D = w1.shape[0], w2.shape[0]
    K1 = M + 1
    K = H * K1
    total = 0.0
    x0 = np.zeros(K, dtype=np.float32)  # the keys' locations
    x1 = np.zeros(K, dtype=np.float32)
    valid = np.zeros(K, dtype=np.bool_)
    z = np.empty((E, K), dtype=np.float32)  # hidden activations
    o = np.empty((D, K), dtype=np.float32)  # unnormalized embeddings, then d(loss)/d(o)
    nn = np.empty(K, dtype=np.float32)
    dot = np.empty(K, dtype=np.float32)
    inv = np.empty(K, dtype=np.float32)
    kq = np.empty(K, dtype=np.float32)
    gs = np.empty(K, dtype=np.float32)  # d(loss sum) / d(q . key)
    s = np.empty(K, dtype=np.float64)  # similarities / tau
    ex = np.empty(K, dtype=np.float64)
    neg_sum = np.empty(H, dtype=np.float64)
    row_w = np.empty(H, dtype=np.float64)
    qb = np.empty(D, dtype=np.float32)
    a_w1 = np.zeros((E, 2), dtype=np.float32)  # local accumulators (alias nothing), added at the end
    a_c = np.zeros((H, E), dtype=np.float32)
    a_w2 = np.zeros((D, E), dtype=np.float32)
    a_b2 = np.zeros(D, dtype=np.float32)
    a_q = np.empty(D, dtype=np.float32)
    dz = np.empty(K, dtype=np.float32)
    ck = _horizon_table(c, K1)  # the horizon term of each hidden unit and key (same for all samples)
    for b in range(B):
        if not _load_sample(b, q, pos, neg, pos_mask, neg_valid, qb, x0, x1, valid):
            continue
        # forward: event encoder, norms, similarities
        for e in range(E):
            we0 = w1[e, 0]
            we1 = w1[e, 1]
            ze = z[e]
            ce = ck[e]
            for j in range(K):
                ze[j] = max(we0 * x0[j] + we1 * x1[j] + ce[j], np.float32(0))
        _embed(o, w2, b2, z)
        total = _info_nce_grads(total, b, o, qb, valid, pos_mask, inv_tau, across, nn, dot, inv, kq, s, ex, neg_sum,
                                row_w, gs)
        # backward: through the similarity, the normalization and the event encoder
        _output_backward(o, qb, gs, inv, kq, z, a_q, a_b2, a_w2)
        for d in range(D):
            dq[b, d] += a_q[d]
        for e in range(E):
            for j in range(K):
                dz[j] = 0
            _add_rows(dz, w2[:, e], o)
            acc0 = np.float32(0)
            acc1 = np.float32(0)
            for j in range(K):
                g = dz[j] if z[e, j] > 0 else np.float32(0)
                dz[j] = g
                acc0 += g * x0[j]
                acc1 += g * x1[j]
            a_w1[e, 0] += acc0
            a_w1[e, 1] += acc1
            for h in range(H):
                acc_h = np.float32(0)
                for j in range(h * K1, (h + 1) * K1):
                    acc_h += dz[j]
                a_c[h, e] += acc_h
    dw1 += a_w1
    dc += a_c
    dw2 += a_w2
    db2 += a_b2
    return total



def _deep_kernel(q, pos, neg, pos_mask, neg_valid, ws, bs, wa, c, w2, b2, inv_tau, across,
                 dq, dws, dbs, dwa, dc, dw2, db2):
    """``_kernel`` for the official code's temporal event encoder, one layer deeper: a location layer
    s = ReLU(ws [x, y] + bs) (P units) before the hidden layer z = ReLU(wa s + c_h) (E units), then
    o = w2 z + b2 as before. ``c`` (H, E) is the time branch of each horizon already passed through its
    layer and the hidden layer's time columns and bias (computed once per batch, in autograd).

    It is made of ``_kernel``'s pieces (the inlined helpers above: key layout, output layer, softmax,
    backward through the normalization and the output layer) plus its own first two layers; a separate
    function, not a flag of ``_kernel``, so that the joint encoder's machine code, and with it the numbers
    of every run trained with it, stays what it was.
    """
    B, H, M = neg.shape[0], neg.shape[1], neg.shape[2]
    P, E, D = ws.shape[0], wa.shape[0], w2.shape[0]
    K1 = M + 1
    K = H * K1
    total = 0.0
    x0 = np.zeros(K, dtype=np.float32)
    x1 = np.zeros(K, dtype=np.float32)
    valid = np.zeros(K, dtype=np.bool_)
    sp = np.empty((P, K), dtype=np.float32)  # location layer, then its gradient
    z = np.empty((E, K), dtype=np.float32)  # hidden layer
    dz = np.empty((E, K), dtype=np.float32)
    o = np.empty((D, K), dtype=np.float32)  # unnormalized embeddings, then d(loss)/d(o)
    nn = np.empty(K, dtype=np.float32)
    dot = np.empty(K, dtype=np.float32)
    inv = np.empty(K, dtype=np.float32)
    kq = np.empty(K, dtype=np.float32)
    gs = np.empty(K, dtype=np.float32)
    s = np.empty(K, dtype=np.float64)
    ex = np.empty(K, dtype=np.float64)
    neg_sum = np.empty(H, dtype=np.float64)
    row_w = np.empty(H, dtype=np.float64)
    qb = np.empty(D, dtype=np.float32)
    a_ws = np.zeros((P, 2), dtype=np.float32)
    a_bs = np.zeros(P, dtype=np.float32)
    a_wa = np.zeros((E, P), dtype=np.float32)
    a_c = np.zeros((H, E), dtype=np.float32)
    a_w2 = np.zeros((D, E), dtype=np.float32)
    a_b2 = np.zeros(D, dtype=np.float32)
    a_q = np.empty(D, dtype=np.float32)
    wat = np.ascontiguousarray(wa.T)  # (P, E): the hidden layer's columns as rows, for the backward
    w2t = np.ascontiguousarray(w2.T)  # (E, D)
    ck = _horizon_table(c, K1)
    for b in range(B):
        if not _load_sample(b, q, pos, neg, pos_mask, neg_valid, qb, x0, x1, valid):
            continue
        # forward: location layer, hidden layer, embedding, norms, similarities
        for p in range(P):
            wp0 = ws[p, 0]
            wp1 = ws[p, 1]
            bp = bs[p]
            sr = sp[p]
            for j in range(K):
                sr[j] = max(wp0 * x0[j] + wp1 * x1[j] + bp, np.float32(0))
        for e in range(E):
            ze = z[e]
            ce = ck[e]
            for j in range(K):
                ze[j] = ce[j]
            _add_rows(ze, wa[e], sp)
            for j in range(K):
                ze[j] = max(ze[j], np.float32(0))
        _embed(o, w2, b2, z)
        total = _info_nce_grads(total, b, o, qb, valid, pos_mask, inv_tau, across, nn, dot, inv, kq, s, ex, neg_sum,
                                row_w, gs)
        # backward: similarity and normalization -> o; then w2, b2 and the hidden layer
        _output_backward(o, qb, gs, inv, kq, z, a_q, a_b2, a_w2)
        for d in range(D):
            dq[b, d] += a_q[d]
        for e in range(E):
            de = dz[e]
            for j in range(K):
                de[j] = 0
            _add_rows(de, w2t[e], o)
            ze = z[e]
            for j in range(K):
                if ze[j] <= 0:
                    de[j] = 0
            for h in range(H):
                acc_h = np.float32(0)
                for j in range(h * K1, (h + 1) * K1):
                    acc_h += de[j]
                a_c[h, e] += acc_h
            for p in range(P):
                sr = sp[p]
                acc = np.float32(0)
                for j in range(K):
                    acc += de[j] * sr[j]
                a_wa[e, p] += acc
        # the location layer: its gradient overwrites its activations, row by row
        for p in range(P):
            sr = sp[p]
            for j in range(K):
                nn[j] = 0
            _add_rows(nn, wat[p], dz)
            acc0 = np.float32(0)
            acc1 = np.float32(0)
            acc_b = np.float32(0)
            for j in range(K):
                g = nn[j] if sr[j] > 0 else np.float32(0)
                acc0 += g * x0[j]
                acc1 += g * x1[j]
                acc_b += g
            a_ws[p, 0] += acc0
            a_ws[p, 1] += acc1
            a_bs[p] += acc_b
    dws += a_ws
    dbs += a_bs
    dwa += a_wa
    dc += a_c
    dw2 += a_w2
    db2 += a_b2
    return total


if njit is not None:  # the helpers first: the kernels' compilation looks them up by name
    _add_rows = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(_add_rows)
    _horizon_table = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(_horizon_table)
    _load_sample = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(_load_sample)
    _info_nce_grads = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(_info_nce_grads)
    _normalization_backward = njit(cache=True, fastmath=True, error_model="numpy",
                                   inline="always")(_normalization_backward)
    _embed = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(_embed)
    _output_backward = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(_output_backward)
# the compiled kernels (snce_nav/snce/key_loss.py calls them); nogil: the pieces of a batch run on threads of
# one process (``key_loss._chunked``)
compiled_kernel = (njit(cache=True, fastmath=True, error_model="numpy", nogil=True)(_kernel) if njit is not None
                   else _kernel)
compiled_deep_kernel = (njit(cache=True, fastmath=True, error_model="numpy", nogil=True)(_deep_kernel)
                        if njit is not None else _deep_kernel)

__all__ = ["compiled_deep_kernel", "compiled_kernel"]
