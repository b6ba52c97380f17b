"""Training-time speed for the imitation network: its forward and backward written out by hand, and all
parameters of a run in one flat buffer so that Adam is one pass over memory.

Why: the network is small (widths 64 and 32) and a batch is only 640 per-human rows, so autograd's
bookkeeping (dozens of recorded operations, each with its backward node) and the per-parameter
optimizer cost about as much as the arithmetic. ``fused_forward`` computes ``ImitationNetwork.forward``
for the default SARL-style encoder as one autograd node whose backward is the analytic gradient, with
in-place activations and no graph inside. The attention layer's e-part and mlp2 read the
same input and are one matrix product. ``tests/test_fused_net.py`` checks outputs and every gradient
against autograd (masked humans, a sample with none, other crowd sizes). The checkpoints are the
module's own state_dict; nothing about the model changes, only how its gradients are computed.
"""
from __future__ import annotations

import torch
from torch import nn

from snce_nav.policies.bc_policy import ImitationNetwork, SocialAttentionEncoder

_relu_grad = torch.ops.aten.threshold_backward  # grad * (activation > 0), one pass
_relu_grad_into = torch.ops.aten.threshold_backward.grad_input


class _FusedImitation(torch.autograd.Function):
    """(state (B, N, 13), mask (B, N), parameters) -> (velocity (B, 2), h (B, social + robot))."""

    @staticmethod
    def forward(ctx, state, mask, w1, b1, w2, b2, wa, ba, wg, wo, bo, wm, bm, wr, br, wh1, bh1, wh2, bh2):
        B, N, F_in = state.shape
        W = wa.shape[0]
        x = state.reshape(B * N, F_in)
        a1 = torch.addmm(b1, x, w1.t()).relu_()
        e = torch.addmm(b2, a1, w2.t()).relu_()  # (BN, W) per-human features
        present = mask.to(state.dtype)
        mean_w = present / present.sum(1, keepdim=True).clamp_(min=1.0)  # (B, N): weights of the mean
        g = (e.view(B, N, W) * mean_w.unsqueeze(2)).sum(1)  # (B, W) mean over present humans
        w_am = torch.cat([wa, wm])
        am = torch.addmm(torch.cat([ba, bm]), e, w_am.t())  # (BN, W + S): attention e-part | mlp2
        am[:, :W].view(B, N, W).add_((g @ wg.t()).unsqueeze(1))
        am.relu_()
        hidden, feat = am[:, :W], am[:, W:]
        scores = torch.addmm(bo, hidden, wo.t()).view(B, N).masked_fill_(~mask, -1e9)
        soft = torch.softmax(scores, 1)
        weights = soft * present
        S = feat.shape[1]
        social = (feat.view(B, N, S) * weights.unsqueeze(2)).sum(1)
        own = state[:, 0, :wr.shape[1]]
        robot = torch.addmm(br, own, wr.t()).relu_()
        h = torch.cat([social, robot], 1)
        z = torch.addmm(bh1, h, wh1.t()).relu_()
        velocity = torch.addmm(bh2, z, wh2.t())
        ctx.save_for_backward(x, a1, e, present, mean_w, g, am, soft, weights, own, robot, h, z,
                              w2, w_am, wg, wo, wh1, wh2)
        ctx.shape = (B, N, W)
        return velocity, h

    @staticmethod
    def backward(ctx, g_vel, g_h):
        (x, a1, e, present, mean_w, g, am, soft, weights, own, robot, h, z,
         w2, w_am, wg, wo, wh1, wh2) = ctx.saved_tensors
        B, N, W = ctx.shape
        S = am.shape[1] - W
        hidden, feat = am[:, :W], am[:, W:]
        # head
        gw_h2 = g_vel.t() @ z
        gb_h2 = g_vel.sum(0)
        gz = _relu_grad(g_vel @ wh2, z, 0)
        gw_h1 = gz.t() @ h
        gb_h1 = gz.sum(0)
        gh = gz @ wh1
        if g_h is not None:  # Social-NCE's gradient on h
            gh += g_h
        g_social = gh[:, :S]
        g_robot = _relu_grad(gh[:, S:], robot, 0)
        gw_r = g_robot.t() @ own
        gb_r = g_robot.sum(0)
        # attention pooling: social = sum_i weights_i feat_i
        g_weights = (feat.view(B, N, S) * g_social.unsqueeze(1)).sum(2)  # (B, N)
        g_am = torch.empty_like(am)
        _relu_grad_into((weights.unsqueeze(2) * g_social.unsqueeze(1)).view(B * N, S), feat, 0,
                        grad_input=g_am[:, W:])
        g_soft = g_weights * present
        g_scores = soft * (g_soft - (g_soft * soft).sum(1, keepdim=True))  # softmax backward, (B, N)
        g_scores_col = g_scores.view(B * N, 1)
        gw_o = g_scores_col.t() @ hidden
        gb_o = g_scores.sum().reshape(1)
        _relu_grad_into(g_scores_col @ wo, hidden, 0, grad_input=g_am[:, :W])
        gw_am = g_am.t() @ e
        gb_am = g_am.sum(0)
        g_hidden_sum = g_am[:, :W].reshape(B, N, W).sum(1)  # (B, W): the mean's term is shared by all i
        gw_g = g_hidden_sum.t() @ g
        ge = g_am @ w_am
        ge.view(B, N, W).add_(mean_w.unsqueeze(2) * (g_hidden_sum @ wg).unsqueeze(1))
        ge = _relu_grad(ge, e, 0)
        gw_2 = ge.t() @ a1
        gb_2 = ge.sum(0)
        ga1 = _relu_grad(ge @ w2, a1, 0)
        gw_1 = ga1.t() @ x
        gb_1 = ga1.sum(0)
        return (None, None, gw_1, gb_1, gw_2, gb_2, gw_am[:W], gb_am[:W], gw_g, gw_o, gb_o, gw_am[W:], gb_am[W:],
                gw_r, gb_r, gw_h1, gb_h1, gw_h2, gb_h2)


def supports_fused(model: nn.Module) -> bool:
    """Whether ``fused_forward`` has a hand-written path for this network (the default SARL encoder)."""
    return (isinstance(model, ImitationNetwork) and isinstance(model.encoder, SocialAttentionEncoder)
            and len(model.encoder.mlp1) == 4 and len(model.head) == 3)


def fused_forward(model: ImitationNetwork, state: torch.Tensor, mask: torch.Tensor):
    """``model(state, mask)`` with the hand-written backward; other encoders go through autograd."""
    if not supports_fused(model):
        return model(state, mask)
    enc, head = model.encoder, model.head
    return _FusedImitation.apply(
        state, mask, enc.mlp1[0].weight, enc.mlp1[0].bias, enc.mlp1[2].weight, enc.mlp1[2].bias,
        enc.attention_e.weight, enc.attention_e.bias, enc.attention_g.weight, enc.attention_out.weight,
        enc.attention_out.bias, enc.mlp2[0].weight, enc.mlp2[0].bias, enc.robot[0].weight, enc.robot[0].bias,
        head[0].weight, head[0].bias, head[2].weight, head[2].bias)


def flatten_parameters(params) -> nn.Parameter:
    """One flat parameter whose storage holds every given parameter, and whose ``.grad`` holds their grads.

    Each parameter keeps its identity (the modules and their state_dicts are unchanged) but becomes a
    view of the flat tensor, and its ``.grad`` a view of the flat gradient, into which backward
    accumulates in place. An optimizer over ``[flat]`` then updates everything in one pass.
    Zero the gradient with ``optimizer.zero_grad(set_to_none=False)`` (or ``flat.grad.zero_()``):
    setting it to None would detach the parameters' gradients from the flat one.
    Copy the state_dict (``{k: v.clone()}``) before saving it, or the file holds the whole flat buffer.
    """
    params = [p for p in params if p.requires_grad]
    if not params:
        raise ValueError("flatten_parameters: no parameters that require a gradient")
    first = params[0]
    if any(p.dtype != first.dtype or p.device != first.device for p in params):
        raise ValueError("flatten_parameters: all parameters must share one dtype and device")
    total = sum(p.numel() for p in params)
    flat = nn.Parameter(torch.empty(total, dtype=first.dtype, device=first.device))
    flat.grad = torch.zeros_like(flat.data)
    offset = 0
    for p in params:
        n = p.numel()
        flat.data[offset:offset + n].copy_(p.data.reshape(-1))
        p.data = flat.data[offset:offset + n].view_as(p)
        p.grad = flat.grad[offset:offset + n].view_as(p)
        offset += n
    return flat


__all__ = ["flatten_parameters", "fused_forward", "supports_fused"]
