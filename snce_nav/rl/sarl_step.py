"""One SGD step of the SARL value network with a hand-written backward pass (``train-sarl --update fused``).

An update of 100 states is small: torch's autograd spends more time dispatching its ~150 operations than
multiplying matrices. ``FusedSgdStep`` computes the same loss (MSE of V(state) against the targets), its
gradient and the same SGD-with-momentum step (torch's formula: buf = momentum buf + grad, the first buf
being the grad; p -= lr buf) with about half the operations: the forward keeps only what the backward
needs, ReLU derivatives are masks multiplied in place, mlp2's first layer and the attention's per-human
layer (both read the mlp1 embedding) are one matrix product, and the parameters are views of one flat
tensor, so the momentum step is two operations on it. The gradients equal autograd's to float32 rounding
(the sums run in another order), so a run is bit-reproducible from its command but not bit-identical to
``--update autograd`` (tests/test_sarl_step.py compares both). ``--update onednn`` is the same step with
its large products through oneDNN (``layers.onednn_linear``), another order of the sums again.

The RL targets (``td_targets``, ``sampled_targets``) and the imitation targets (``discounted_returns``) are
here too: the value network's regression targets, and the target network's pass each update mode uses.
"""
from __future__ import annotations

import functools
from typing import Callable

import numpy as np
import torch
from torch.nn import functional as F

from snce_nav.policies import single
from snce_nav.policies.layers import SELF_STATE_DIM, onednn_linear, onednn_mm
from snce_nav.policies.sarl import SarlValueNetwork


def _relu_back(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """grad where the ReLU's output ``out`` is positive, else 0 (one kernel, as autograd's)."""
    return torch.ops.aten.threshold_backward(grad, out, 0)


EMBED = 100  # mlp1's output width: the attention's first layer reads [e_i, mean e] (2 x EMBED)


def _onednn_mm(a: torch.Tensor, b: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    product = onednn_mm(a, b)
    return product if out is None else out.copy_(product)


# the products of a step, (linear(x, weight, bias), mm(a, b, out=None)): torch's (addmm and mm, through its BLAS;
# ``--update fused``) or oneDNN's for the large ones (``--update onednn``; layers.onednn_linear says why)
PRODUCTS: dict[str, tuple[Callable, Callable]] = {
    "torch": (lambda x, weight, bias: torch.addmm(bias, x, weight.t()), torch.mm),
    "onednn": (onednn_linear, _onednn_mm),
}


class FusedSgdStep:
    """``step(batch) -> loss``: one MSE regression step of ``model`` onto ``batch["value"]`` with plain SGD
    (momentum, no dampening, no weight decay, no Nesterov), updating the model's parameters in place."""

    def __init__(self, model: SarlValueNetwork, lr: float, momentum: float, products: str = "torch") -> None:
        self.lr, self.momentum = float(lr), float(momentum)
        if products not in PRODUCTS:
            raise ValueError(f"products must be one of {sorted(PRODUCTS)}, got {products!r}")
        self.lin, self.mm = PRODUCTS[products]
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
        lin, mm = self.lin, self.mm
        B, N, D = state.shape
        x = state.reshape(B * N, D)
        present = mask.to(x.dtype)  # (B, N)
        count = present.sum(1, keepdim=True).clamp_(min=1.0)  # (B, 1)
        # ---- forward, keeping the activations the backward reads
        h1 = lin(x, l1.weight, l1.bias).clamp_(min=0)  # (BN, 150)
        e = lin(h1, l2.weight, l2.bias).clamp_(min=0)  # (BN, 100)
        H2 = m21.out_features  # mlp2's hidden width: the joint product's first H2 columns
        w_joint = torch.cat([m21.weight, a1.weight[:, :EMBED]])  # (200, 100): mlp2's first and attention's e_i part
        b_joint = torch.cat([m21.bias, a1.bias])
        u = lin(e, w_joint, b_joint)  # (BN, 200)
        g = torch.bmm(present.unsqueeze(1), e.view(B, N, EMBED)).squeeze(1) / count  # (B, 100) mean of present
        f1 = u[:, :H2].clamp(min=0)  # (BN, 100)
        f = lin(f1, m22.weight, m22.bias)  # (BN, 50)
        s1 = (u[:, H2:].view(B, N, -1) + mm(g, a1.weight[:, EMBED:].t()).unsqueeze(1)).clamp_(min=0)
        s1 = s1.view(B * N, -1)  # (BN, 100)
        s2 = lin(s1, a2.weight, a2.bias).clamp_(min=0)  # (BN, 100)
        scores = lin(s2, a3.weight, a3.bias).view(B, N)
        p = torch.softmax(scores.masked_fill(~mask, -1e9), dim=1)
        w = p * present  # (B, N)
        f3 = f.view(B, N, -1)
        attended = torch.bmm(w.unsqueeze(1), f3).squeeze(1)  # (B, 50)
        z0 = torch.cat([state[:, 0, :SELF_STATE_DIM], attended], dim=1)  # (B, 56)
        z1 = lin(z0, l31.weight, l31.bias).clamp_(min=0)
        z2 = lin(z1, l32.weight, l32.bias).clamp_(min=0)
        z3 = lin(z2, l33.weight, l33.bias).clamp_(min=0)
        value = lin(z3, l34.weight, l34.bias).squeeze(1)  # (B,)
        diff = value - target
        loss = float(diff.dot(diff)) / B
        # ---- backward
        grads = self.grad_views

        def linear_back(k: int, dy: torch.Tensor, xin: torch.Tensor) -> None:
            """The k-th linear layer's weight and bias gradients from its output's gradient and its input."""
            mm(dy.t(), xin, out=grads[2 * k])
            torch.sum(dy, 0, out=grads[2 * k + 1])

        dv = (diff * (2.0 / B)).unsqueeze(1)  # (B, 1)
        linear_back(10, dv, z3)
        dz = _relu_back(mm(dv, l34.weight), z3)
        linear_back(9, dz, z2)
        dz = _relu_back(mm(dz, l33.weight), z2)
        linear_back(8, dz, z1)
        dz = _relu_back(mm(dz, l32.weight), z1)
        linear_back(7, dz, z0)
        d_att = mm(dz, l31.weight[:, SELF_STATE_DIM:])  # (B, 50)
        # attended = sum_n w_n f_n
        df = (w.unsqueeze(2) * d_att.unsqueeze(1)).view(B * N, -1)  # (BN, 50)
        dw = torch.bmm(f3, d_att.unsqueeze(2)).squeeze(2) * present  # (B, N)
        d_scores = p * (dw - (p * dw).sum(1, keepdim=True))  # softmax's backward; 0 where masked
        ds = d_scores.view(B * N, 1)
        linear_back(6, ds, s2)
        ds = _relu_back(mm(ds, a3.weight), s2)
        linear_back(5, ds, s1)
        ds = _relu_back(mm(ds, a2.weight), s1)  # (BN, 100): d of the attention's first layer output
        linear_back(3, df, f1)
        df1 = _relu_back(mm(df, m22.weight), f1)  # (BN, 100)
        du = torch.cat([df1, ds], dim=1)  # (BN, 200)
        dw_joint = mm(du.t(), e)  # (200, 100)
        db_joint = du.sum(0)
        d_global = ds.view(B, N, -1).sum(1)  # (B, 100): the g term is broadcast over the humans
        grads[4].copy_(dw_joint[:H2])
        grads[5].copy_(db_joint[:H2])
        grads[8][:, :EMBED].copy_(dw_joint[H2:])
        grads[8][:, EMBED:].copy_(mm(d_global.t(), g))
        grads[9].copy_(db_joint[H2:])
        de = mm(du, w_joint)  # (BN, 100)
        de_g = mm(d_global, a1.weight[:, EMBED:]) / count  # (B, 100), to each present human
        de.view(B, N, -1).addcmul_(present.unsqueeze(2), de_g.unsqueeze(1))
        de = _relu_back(de, e)
        linear_back(1, de, h1)
        dh = _relu_back(mm(de, l2.weight), h1)
        linear_back(0, dh, x)
        return loss


# ---------------------------------------------------------------------------------------- targets
ValueFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # V(states, masks): a value network or its pass


def discounted_returns(rewards: np.ndarray, gamma_bar: float) -> np.ndarray:
    """Imitation targets: value_i = sum_{t>=i} gamma_bar^(t-i) r_t. rewards: (T,) -> (T,)."""
    out = np.zeros(len(rewards))
    acc = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        acc = rewards[i] + gamma_bar * acc
        out[i] = acc
    return out


def td_targets(target_model: ValueFn, states: torch.Tensor, masks: torch.Tensor, rewards: np.ndarray,
               gamma_bar: float) -> torch.Tensor:
    """RL targets of one episode: r_i + gamma_bar V_target(s_{i+1}), r_i at the last step.

    states: (T, N, 13), masks: (T, N), rewards: (T,) -> (T,).
    """
    targets = torch.as_tensor(rewards, dtype=torch.float32).clone()
    if len(targets) > 1:
        with torch.inference_mode():
            targets[:-1] += gamma_bar * target_model(states[1:], masks[1:])
    return targets


def sampled_targets(target_model: ValueFn, batch: dict[str, torch.Tensor], gamma_bar: float) -> torch.Tensor:
    """r + gamma_bar V_target(s') of sampled transitions, r alone where terminal: (n,)."""
    with torch.inference_mode():
        next_value = target_model(batch["next_state"], batch["next_mask"])
    return batch["reward"] + gamma_bar * torch.where(batch["done"], 0.0, next_value)


def target_pass(target_model: SarlValueNetwork, how: str) -> ValueFn:
    """V_target for the RL targets as an update ``how`` computes them: the network itself, or with
    ``onednn`` its inference pass (``single.sarl_values``) multiplying through oneDNN; both read the target
    network's tensors, so the copies made into it in place are seen."""
    if how != "onednn":
        return target_model
    return functools.partial(single.sarl_values, single.Weights(target_model, onednn_linear))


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
    if how in ("fused", "onednn"):
        if optimizer != "sgd":
            raise ValueError(f"the {how} update computes SGD steps only")
        return FusedSgdStep(model, lr, momentum, "torch" if how == "fused" else "onednn")
    torch_optimizer = make_optimizer(model, optimizer, lr, momentum)
    return lambda batch: update(model, torch_optimizer, batch)


def own_tensors(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state_dict with each tensor in its own storage (``FusedSgdStep`` makes the parameters views of
    one flat tensor; saved as they are, every entry would carry all of it)."""
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


__all__ = ["FusedSgdStep", "discounted_returns", "make_optimizer", "make_step", "own_tensors", "sampled_targets",
           "target_pass", "td_targets", "update"]
