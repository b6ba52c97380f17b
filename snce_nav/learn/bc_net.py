"""Training-time speed for the imitation network: its forward and backward written out by hand, the
parameters in flat buffers, and Adam's fused kernel called without Adam.step's bookkeeping.

Why: the network is small (widths 64 and 32) and a batch is only 640 per-human rows, so autograd's
bookkeeping (dozens of recorded operations, each with its backward node, then one accumulation per
parameter) and the optimizer's per-call overhead cost about as much as the arithmetic.
``DirectStep`` runs ``ImitationNetwork.forward`` for the default SARL-style encoder without a graph
and writes the analytic gradient of every parameter straight into its ``.grad`` (views of the flat
buffer of ``flatten_parameters``), with in-place activations. The attention layer's e-part and mlp2
read the same input and are one matrix product. The official code's network (``WorldStateEncoder``
with the linear head, ``--preset official``) has one too (``WorldNet``: its Linear + ReLU chains
forward and back, the masked attention's softmax, the pooling). ``FlatAdam`` makes torch's fused Adam
update, bit for bit. ``tests/test_bc_net.py`` checks outputs and every gradient of both networks
against autograd (masked humans, a sample with none, other crowd sizes) and FlatAdam against
torch.optim.Adam. The checkpoints are the
module's own state_dict; nothing about the model changes, only how its gradients are computed.
"""
from __future__ import annotations

import torch
from torch import nn

from snce_nav.policies.bc_policy import ImitationNetwork, SocialAttentionEncoder, WorldStateEncoder

_relu_grad = torch.ops.aten.threshold_backward  # grad * (activation > 0), one pass
_relu_grad_into = torch.ops.aten.threshold_backward.grad_input


def _net_forward(state, mask, w1, b1, w2, b2, wa, ba, wg, wo, bo, wm, bm, wr, br, wh1, bh1, wh2, bh2):
    """The network's forward pass; returns velocity (B, 2), h (B, social + robot) and what backward needs."""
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
    saved = (x, a1, e, present, mean_w, g, am, soft, weights, own, robot, h, z, w2, w_am, wg, wo, wh1, wh2)
    return velocity, h, saved


def _net_backward(saved, g_vel, g_h, out) -> None:
    """The gradients of the 17 parameters (in ``_parameters``' order) from those of velocity and h,
    each written into its tensor of ``out`` (views of the flat gradient buffer), overwriting it."""
    (x, a1, e, present, mean_w, g, am, soft, weights, own, robot, h, z,
     w2, w_am, wg, wo, wh1, wh2) = saved
    B, N = soft.shape
    W = wg.shape[0]
    S = am.shape[1] - W
    hidden, feat = am[:, :W], am[:, W:]
    # head
    torch.mm(g_vel.t(), z, out=out[15])  # gw_h2
    torch.sum(g_vel, 0, out=out[16])  # gb_h2
    gz = _relu_grad(g_vel @ wh2, z, 0)
    torch.mm(gz.t(), h, out=out[13])  # gw_h1
    torch.sum(gz, 0, out=out[14])  # gb_h1
    gh = gz @ wh1
    if g_h is not None:  # Social-NCE's gradient on h
        gh += g_h
    g_social = gh[:, :S]
    g_robot = _relu_grad(gh[:, S:], robot, 0)
    torch.mm(g_robot.t(), own, out=out[11])  # gw_r
    torch.sum(g_robot, 0, out=out[12])  # gb_r
    # attention pooling: social = sum_i weights_i feat_i
    g_weights = (feat.view(B, N, S) * g_social.unsqueeze(1)).sum(2)  # (B, N)
    g_am = torch.empty_like(am)
    _relu_grad_into((weights.unsqueeze(2) * g_social.unsqueeze(1)).view(B * N, S), feat, 0,
                    grad_input=g_am[:, W:])
    g_soft = g_weights * present
    g_scores = soft * (g_soft - (g_soft * soft).sum(1, keepdim=True))  # softmax backward, (B, N)
    g_scores_col = g_scores.view(B * N, 1)
    torch.mm(g_scores_col.t(), hidden, out=out[7])  # gw_o
    torch.sum(g_scores_col, 0, out=out[8])  # gb_o
    _relu_grad_into(g_scores_col @ wo, hidden, 0, grad_input=g_am[:, :W])
    g_att, g_mlp2 = g_am[:, :W], g_am[:, W:]
    torch.mm(g_att.t(), e, out=out[4])  # gw_a
    torch.sum(g_att, 0, out=out[5])  # gb_a
    torch.mm(g_mlp2.t(), e, out=out[9])  # gw_m
    torch.sum(g_mlp2, 0, out=out[10])  # gb_m
    g_hidden_sum = g_att.reshape(B, N, W).sum(1)  # (B, W): the mean's term is shared by all i
    torch.mm(g_hidden_sum.t(), g, out=out[6])  # gw_g
    ge = g_am @ w_am
    ge.view(B, N, W).add_(mean_w.unsqueeze(2) * (g_hidden_sum @ wg).unsqueeze(1))
    ge = _relu_grad(ge, e, 0)
    torch.mm(ge.t(), a1, out=out[2])  # gw_2
    torch.sum(ge, 0, out=out[3])  # gb_2
    ga1 = _relu_grad(ge @ w2, a1, 0)
    torch.mm(ga1.t(), x, out=out[0])  # gw_1
    torch.sum(ga1, 0, out=out[1])  # gb_1


def _linears(seq: nn.Sequential) -> list[tuple[nn.Linear, bool]]:
    """The Linear layers of an ``mlp`` and whether a ReLU follows each."""
    mods = list(seq)
    return [(m, i + 1 < len(mods) and isinstance(mods[i + 1], nn.ReLU))
            for i, m in enumerate(mods) if isinstance(m, nn.Linear)]


def _chain_forward(x, layers):
    """Linear (+ ReLU) layers in turn; returns the input and every layer's output (what backward needs)."""
    acts = [x]
    for w, b, relu in layers:
        y = torch.addmm(b, acts[-1], w.t())
        acts.append(y.relu_() if relu else y)
    return acts


def _chain_backward(acts, layers, g, out, need_input: bool = True):
    """Back through ``_chain_forward``'s layers from the gradient ``g`` of its last output; each layer's
    weight and bias gradients go into the next two tensors of the iterator ``out``, last layer first.
    Returns the gradient of the chain's input (None without ``need_input``)."""
    for i in range(len(layers) - 1, -1, -1):
        w, _, relu = layers[i]
        if relu:
            g = _relu_grad(g, acts[i + 1], 0)
        torch.mm(g.t(), acts[i], out=next(out))
        torch.sum(g, 0, out=next(out))
        if i == 0 and not need_input:
            return None
        g = g @ w
    return g


class WorldNet:
    """``WorldStateEncoder`` with the linear head (the official network): forward without a graph and
    the analytic backward, in the module's own operations (``bc_policy.py``)."""

    BLOCKS = ("robot_encoder", "human_encoder", "human_head", "joint_embedding", "pairwise", "attention",
              "task_encoder", "joint_encoder")

    def __init__(self, model: ImitationNetwork) -> None:
        enc = model.encoder
        self.chains = {name: [(m.weight, m.bias, relu) for m, relu in _linears(getattr(enc, name))]
                       for name in self.BLOCKS}
        self.chains["head"] = [(m.weight, m.bias, relu) for m, relu in _linears(model.head)]
        # the order in which backward fills the gradients: blocks as they are reached, each last layer first
        order = ("head", "joint_encoder", "task_encoder", "attention", "pairwise", "joint_embedding", "human_head",
                 "human_encoder", "robot_encoder")
        self.grad_order = [t for name in order for w, b, _ in reversed(self.chains[name]) for t in (w, b)]
        self.inputs = enc.inputs  # the module's own input features

    def forward(self, state, mask):
        B, N, _ = state.shape
        c = self.chains
        humans, robot, task_in = self.inputs(state)
        a_human = _chain_forward(humans.reshape(B * N, -1), c["human_encoder"])
        a_head = _chain_forward(a_human[-1], c["human_head"])
        a_robot = _chain_forward(robot.contiguous(), c["robot_encoder"])
        emb_robot = a_robot[-1]
        pair_in = torch.cat([emb_robot[:, None, :].expand(B, N, -1).reshape(B * N, -1), a_head[-1]], dim=-1)
        a_pair = _chain_forward(pair_in, c["joint_embedding"])
        pair = a_pair[-1]
        a_att = _chain_forward(pair, c["attention"])
        scores = a_att[-1].view(B, N).masked_fill(~mask, -1e9)
        soft = torch.softmax(scores, dim=1)
        a_pw = _chain_forward(pair, c["pairwise"])
        W = a_pw[-1].shape[1]
        pw = a_pw[-1].view(B, N, W)
        crowd = (soft.unsqueeze(-1) * pw).sum(1)
        a_task = _chain_forward(task_in, c["task_encoder"])
        a_joint = _chain_forward(torch.cat([a_task[-1], crowd], dim=-1), c["joint_encoder"])
        h = a_joint[-1]
        a_out = _chain_forward(h, c["head"])
        saved = (mask, a_human, a_head, a_robot, a_pair, a_att, soft, a_pw, a_task, a_joint, a_out)
        return a_out[-1], h, saved

    def backward(self, saved, g_vel, g_h, out) -> None:
        mask, a_human, a_head, a_robot, a_pair, a_att, soft, a_pw, a_task, a_joint, a_out = saved
        c = self.chains
        B, N = soft.shape
        out = iter(out)
        gh = _chain_backward(a_out, c["head"], g_vel, out)
        if g_h is not None:  # Social-NCE's gradient on h
            gh = gh + g_h
        g_joint_in = _chain_backward(a_joint, c["joint_encoder"], gh, out)
        T = a_task[-1].shape[1]
        _chain_backward(a_task, c["task_encoder"], g_joint_in[:, :T], out, need_input=False)
        g_crowd = g_joint_in[:, T:]
        pw = a_pw[-1].view(B, N, -1)
        g_soft = (pw * g_crowd.unsqueeze(1)).sum(2)  # (B, N)
        g_scores = (soft * (g_soft - (g_soft * soft).sum(1, keepdim=True))).masked_fill_(~mask, 0.0)
        g_pair = _chain_backward(a_att, c["attention"], g_scores.view(B * N, 1), out)
        g_pw = (soft.unsqueeze(-1) * g_crowd.unsqueeze(1)).view(B * N, -1)
        g_pair += _chain_backward(a_pw, c["pairwise"], g_pw, out)
        g_pair_in = _chain_backward(a_pair, c["joint_embedding"], g_pair, out)
        R = a_robot[-1].shape[1]
        g_head = _chain_backward(a_head, c["human_head"], g_pair_in[:, R:], out)
        _chain_backward(a_human, c["human_encoder"], g_head, out, need_input=False)
        _chain_backward(a_robot, c["robot_encoder"], g_pair_in[:, :R].reshape(B, N, R).sum(1), out,
                        need_input=False)


class DirectStep:
    """The network's training step without autograd: gradients written straight into ``p.grad``.

    ``forward`` runs the network under ``no_grad`` and keeps what backward needs; ``backward`` takes
    the gradients of the loss with respect to velocity and h and overwrites every parameter's
    ``.grad`` (with ``flatten_parameters``, views of the flat gradient) -- no autograd graph, no
    accumulation, no zeroing for the network's parameters. Only for networks ``supports_fused`` accepts.
    """

    def __init__(self, model: ImitationNetwork) -> None:
        if not supports_fused(model):
            raise ValueError("DirectStep: only the default SARL-style imitation network and the official network "
                             "(world encoder, linear head) have a hand-written backward")
        self._world = WorldNet(model) if isinstance(model.encoder, WorldStateEncoder) else None
        self.params = _parameters(model) if self._world is None else self._world.grad_order
        if any(p.grad is None for p in self.params):
            raise ValueError("DirectStep: every parameter needs a .grad to write into (see flatten_parameters)")
        self.grads = [p.grad for p in self.params]
        self._saved = None

    def forward(self, state: torch.Tensor, mask: torch.Tensor):
        with torch.no_grad():
            if self._world is not None:
                velocity, h, self._saved = self._world.forward(state, mask)
            else:
                velocity, h, self._saved = _net_forward(state, mask, *self.params)
        return velocity, h

    def backward(self, g_velocity: torch.Tensor, g_h: torch.Tensor | None = None) -> None:
        if self._saved is None:
            raise RuntimeError("DirectStep.backward before forward")
        with torch.no_grad():
            if self._world is not None:
                self._world.backward(self._saved, g_velocity, g_h, out=self.grads)
            else:
                _net_backward(self._saved, g_velocity, g_h, out=self.grads)
        self._saved = None


def _parameters(model: ImitationNetwork) -> list[torch.Tensor]:
    enc, head = model.encoder, model.head
    return [enc.mlp1[0].weight, enc.mlp1[0].bias, enc.mlp1[2].weight, enc.mlp1[2].bias,
            enc.attention_e.weight, enc.attention_e.bias, enc.attention_g.weight, enc.attention_out.weight,
            enc.attention_out.bias, enc.mlp2[0].weight, enc.mlp2[0].bias, enc.robot[0].weight, enc.robot[0].bias,
            head[0].weight, head[0].bias, head[2].weight, head[2].bias]


def supports_fused(model: nn.Module) -> bool:
    """Whether ``DirectStep`` has a hand-written backward for this network: the default SARL encoder with
    the mlp head, or the official network (world encoder, linear head)."""
    if not isinstance(model, ImitationNetwork):
        return False
    if isinstance(model.encoder, WorldStateEncoder):
        return model.head_kind == "linear"
    return isinstance(model.encoder, SocialAttentionEncoder) and len(model.encoder.mlp1) == 4 and len(model.head) == 3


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


class FlatAdam(torch.optim.Adam):
    """``torch.optim.Adam(fused=True)`` for a few flat parameters, calling the same fused kernel directly.

    Adam's general ``step`` (grouping tensors by device and dtype, checking options, building its
    lists) costs about 0.1 ms per call, several times the update itself for these small networks. This
    keeps the parameters' state in Adam's own layout (``exp_avg``, ``exp_avg_sq``, ``step``), so
    state_dict and the learning-rate schedulers work unchanged, and makes exactly the same update
    (``tests/test_bc_net.py`` compares them bit for bit). Plain Adam only: no weight decay, amsgrad,
    maximize, or closures; the learning rate is read from the param group at every step.
    """

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        super().__init__(params, lr=lr, betas=betas, eps=eps, fused=True)
        self._lists = None

    def _state_lists(self, group) -> tuple[list, list, list, list]:
        params = list(group["params"])
        for p in params:
            st = self.state[p]
            if not st:  # Adam's own initial state (its _init_group)
                st["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
                st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        return (params, [self.state[p]["exp_avg"] for p in params], [self.state[p]["exp_avg_sq"] for p in params],
                [self.state[p]["step"] for p in params])

    @torch.no_grad()
    def step(self, closure=None):
        if closure is not None:
            raise ValueError("FlatAdam.step takes no closure")
        if self._lists is None or len(self._lists) != len(self.param_groups):
            self._lists = [self._state_lists(g) for g in self.param_groups]
        for group, (params, exp_avgs, exp_avg_sqs, steps) in zip(self.param_groups, self._lists):
            grads = [p.grad for p in params]
            if any(g is None for g in grads):
                raise ValueError("FlatAdam.step: a parameter has no gradient (zero it, do not set it to None)")
            beta1, beta2 = group["betas"]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"],
                               beta1=beta1, beta2=beta2, weight_decay=0.0, eps=group["eps"], maximize=False,
                               grad_scale=None, found_inf=None)
        return None

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict)
        self._lists = None


__all__ = ["DirectStep", "FlatAdam", "flatten_parameters", "supports_fused"]
