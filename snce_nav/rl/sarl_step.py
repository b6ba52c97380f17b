"""One SGD step of the SARL value network with a hand-written backward pass (``train-sarl --update fused``).

An update of 100 states is small: torch's autograd spends more time dispatching its ~150 operations than
multiplying matrices. ``FusedSgdStep`` computes the same loss (MSE of V(state) against the targets), its
gradient and the same SGD-with-momentum step (torch's formula: buf = momentum buf + grad, the first buf
being the grad; p -= lr buf) with about half the operations: the forward keeps only what the backward
needs, ReLU derivatives are masks multiplied in place, mlp2's first layer and the attention's per-human
layer (both read the mlp1 embedding) are one matrix product, and the parameters are views of one flat
tensor, so the momentum step is two operations on it. The gradients equal autograd's to float32 rounding
(the sums run in another order), so a run is bit-reproducible from its command but not bit-identical to
``--update autograd`` (tests/test_sarl_step.py compares both).
"""
from __future__ import annotations

from typing import Callable

import torch
from torch.nn import functional as F

from snce_nav.policies.layers import SELF_STATE_DIM
from snce_nav.policies.sarl import SarlValueNetwork


def _relu_back(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """grad where the ReLU's output ``out`` is positive, else 0 (one kernel, as autograd's)."""
    return torch.ops.aten.threshold_backward(grad, out, 0)


EMBED = 100  # mlp1's output width: the attention's first layer reads [e_i, mean e] (2 x EMBED)


class FusedSgdStep:
    """``step(batch) -> loss``: one MSE regression step of ``model`` onto ``batch["value"]`` with plain SGD
    (momentum, no dampening, no weight decay, no Nesterov), updating the model's parameters in place."""

    def __init__(self, model: SarlValueNetwork, lr: float, momentum: float) -> None:
        self.lr, self.momentum = float(lr), float(momentum)
        m = model
        self.linears = [m.mlp1[0], m.mlp1[2], m.mlp2[0], m.mlp2[2], m.attention[0], m.attention[2],
                        m.attention[4], m.mlp3[0], m.mlp3[2], m.mlp3[4], m.mlp3[6]]
        self.params = [p for layer in self.linears for p in (layer.weight, layer.bias)]
        # the parameters become views of one flat tensor, so the momentum step is two operations
        self.flat = torch.cat([p.detach().reshape(-1) for p in self.params])
        self.flat_grad = torch.zeros_like(self.flat)
        self.grad_views: list[torch.Tensor] = []
        offset = 0
        for p in self.params:
            n = p.numel()
            p.data = self.flat[offset:offset + n].view_as(p)
            self.grad_views.append(self.flat_grad[offset:offset + n].view_as(p))
            offset += n
        self.buffer: torch.Tensor | None = None

    def __call__(self, batch: dict[str, torch.Tensor]) -> float:
        loss = self.gradients(batch["state"], batch["mask"], batch["value"])
        with torch.no_grad():
            if self.buffer is None:
                self.buffer = self.flat_grad.clone()
            else:
                self.buffer.mul_(self.momentum).add_(self.flat_grad)
            self.flat.add_(self.buffer, alpha=-self.lr)
        return loss

    @torch.no_grad()
    def gradients(self, state: torch.Tensor, mask: torch.Tensor, target: torch.Tensor) -> float:
        """Write the loss's gradient for every parameter into ``self.grad_views`` (``self.params``' order,
        one flat tensor ``self.flat_grad``) and return the loss.
        state: (B, N, 13), mask: (B, N) bool, target: (B,)."""
        (l1, l2, m21, m22, a1, a2, a3, l31, l32, l33, l34) = self.linears
        B, N, D = state.shape
        x = state.reshape(B * N, D)
        present = mask.to(x.dtype)  # (B, N)
        count = present.sum(1, keepdim=True).clamp_(min=1.0)  # (B, 1)
        # ---- forward, keeping the activations the backward reads
        h1 = torch.addmm(l1.bias, x, l1.weight.t()).clamp_(min=0)  # (BN, 150)
        e = torch.addmm(l2.bias, h1, l2.weight.t()).clamp_(min=0)  # (BN, 100)
        H2 = m21.out_features  # mlp2's hidden width: the joint product's first H2 columns
        w_joint = torch.cat([m21.weight, a1.weight[:, :EMBED]])  # (200, 100): mlp2's first and attention's e_i part
        b_joint = torch.cat([m21.bias, a1.bias])
        u = torch.addmm(b_joint, e, w_joint.t())  # (BN, 200)
        g = torch.bmm(present.unsqueeze(1), e.view(B, N, EMBED)).squeeze(1) / count  # (B, 100) mean of present
        f1 = u[:, :H2].clamp(min=0)  # (BN, 100)
        f = torch.addmm(m22.bias, f1, m22.weight.t())  # (BN, 50)
        s1 = (u[:, H2:].view(B, N, -1) + (g @ a1.weight[:, EMBED:].t()).unsqueeze(1)).clamp_(min=0)
        s1 = s1.view(B * N, -1)  # (BN, 100)
        s2 = torch.addmm(a2.bias, s1, a2.weight.t()).clamp_(min=0)  # (BN, 100)
        scores = torch.addmm(a3.bias, s2, a3.weight.t()).view(B, N)
        p = torch.softmax(scores.masked_fill(~mask, -1e9), dim=1)
        w = p * present  # (B, N)
        f3 = f.view(B, N, -1)
        attended = torch.bmm(w.unsqueeze(1), f3).squeeze(1)  # (B, 50)
        z0 = torch.cat([state[:, 0, :SELF_STATE_DIM], attended], dim=1)  # (B, 56)
        z1 = torch.addmm(l31.bias, z0, l31.weight.t()).clamp_(min=0)
        z2 = torch.addmm(l32.bias, z1, l32.weight.t()).clamp_(min=0)
        z3 = torch.addmm(l33.bias, z2, l33.weight.t()).clamp_(min=0)
        value = torch.addmm(l34.bias, z3, l34.weight.t()).squeeze(1)  # (B,)
        diff = value - target
        loss = float(diff.dot(diff)) / B
        # ---- backward
        grads = self.grad_views

        def linear_back(k: int, dy: torch.Tensor, xin: torch.Tensor) -> None:
            """The k-th linear layer's weight and bias gradients from its output's gradient and its input."""
            torch.mm(dy.t(), xin, out=grads[2 * k])
            torch.sum(dy, 0, out=grads[2 * k + 1])

        dv = (diff * (2.0 / B)).unsqueeze(1)  # (B, 1)
        linear_back(10, dv, z3)
        dz = _relu_back(dv @ l34.weight, z3)
        linear_back(9, dz, z2)
        dz = _relu_back(dz @ l33.weight, z2)
        linear_back(8, dz, z1)
        dz = _relu_back(dz @ l32.weight, z1)
        linear_back(7, dz, z0)
        d_att = dz @ l31.weight[:, SELF_STATE_DIM:]  # (B, 50)
        # attended = sum_n w_n f_n
        df = (w.unsqueeze(2) * d_att.unsqueeze(1)).view(B * N, -1)  # (BN, 50)
        dw = torch.bmm(f3, d_att.unsqueeze(2)).squeeze(2) * present  # (B, N)
        d_scores = p * (dw - (p * dw).sum(1, keepdim=True))  # softmax's backward; 0 where masked
        ds = d_scores.view(B * N, 1)
        linear_back(6, ds, s2)
        ds = _relu_back(ds @ a3.weight, s2)
        linear_back(5, ds, s1)
        ds = _relu_back(ds @ a2.weight, s1)  # (BN, 100): d of the attention's first layer output
        linear_back(3, df, f1)
        df1 = _relu_back(df @ m22.weight, f1)  # (BN, 100)
        du = torch.cat([df1, ds], dim=1)  # (BN, 200)
        dw_joint = du.t() @ e  # (200, 100)
        db_joint = du.sum(0)
        d_global = ds.view(B, N, -1).sum(1)  # (B, 100): the g term is broadcast over the humans
        grads[4].copy_(dw_joint[:H2])
        grads[5].copy_(db_joint[:H2])
        grads[8][:, :EMBED].copy_(dw_joint[H2:])
        grads[8][:, EMBED:].copy_(d_global.t() @ g)
        grads[9].copy_(db_joint[H2:])
        de = du @ w_joint  # (BN, 100)
        de_g = (d_global @ a1.weight[:, EMBED:]) / count  # (B, 100), to each present human
        de.view(B, N, -1).addcmul_(present.unsqueeze(2), de_g.unsqueeze(1))
        de = _relu_back(de, e)
        linear_back(1, de, h1)
        dh = _relu_back(de @ l2.weight, h1)
        linear_back(0, dh, x)
        return loss


def make_optimizer(model: torch.nn.Module, name: str, lr: float, momentum: float) -> torch.optim.Optimizer:
    if name == "adam":
        return torch.optim.Adam(model.parameters(), lr=lr)
    return torch.optim.SGD(model.parameters(), lr=lr, momentum=momentum)


def update(model: SarlValueNetwork, optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor]) -> float:
    """One MSE regression step of V(state) onto batch["value"] with torch's autograd; returns the loss."""
    loss = F.mse_loss(model(batch["state"], batch["mask"]), batch["value"])
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return loss.item()


def make_step(model: SarlValueNetwork, how: str, optimizer: str, lr: float,
              momentum: float) -> Callable[[dict[str, torch.Tensor]], float]:
    """``step(batch) -> loss``: one update of ``model`` with ``optimizer`` (sgd | adam) at ``lr``, computed
    ``how`` says: autograd (torch's backward and optimizer) or fused (``FusedSgdStep``, SGD only)."""
    if how == "fused":
        if optimizer != "sgd":
            raise ValueError("the fused update computes SGD steps only")
        return FusedSgdStep(model, lr, momentum)
    torch_optimizer = make_optimizer(model, optimizer, lr, momentum)
    return lambda batch: update(model, torch_optimizer, batch)


def own_tensors(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state_dict with each tensor in its own storage (``FusedSgdStep`` makes the parameters views of
    one flat tensor; saved as they are, every entry would carry all of it)."""
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


__all__ = ["FusedSgdStep", "make_optimizer", "make_step", "own_tensors", "update"]
