"""One observation at a time (B = 1): the deployable networks' forward passes without the module machinery.

A robot, a ROS lane and a gymnasium user decide one observation at a time. There most of a decision's time
goes to the framework, not to arithmetic (the imitation network is some 20,000 multiply-adds): each
``nn.Module`` call, each ``Sequential`` step and the numpy broadcasting that builds the joint state of one row.
For the imitation network and the SARL value pass this module runs the same torch operations, in the same
order and on the same shapes, as the modules' ``forward`` (so the same kernels: the outputs are equal to the
bit, and so are the episodes), called directly on weight tensors fetched once (``Weights``); the rotated joint
state is built with the float64 operations of ``sarl.rotate_joint_state`` on one row (the same values to the
bit). The Rainbow agent's greedy choice (``RainbowArrays``) runs in numpy with fused layers instead: its
Q-values equal the module's to float32 rounding, not to the bit, and where two actions' values are that close
the module's operations decide, so its action is the module's. tests/test_single.py checks all three;
``python benchmarks/single_decisions.py`` plays the 500 test cases both ways.

The tensors are the module's own (``state_dict`` shares their storage), so an update in place, as an optimizer
or ``load_state_dict`` makes, is seen; a parameter replaced by another tensor is not (and ``RainbowArrays``
copies its weights), which is why the imitation and Rainbow policies use this path only for a loaded checkpoint
(``frozen``), and the SARL lookahead reads the tensors again when its policy is given another module.
``sarl_values`` is the lookahead's value pass at every batch size, not only one observation.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch.nn import functional as F

from snce_nav.policies.layers import SELF_STATE_DIM


class Weights:
    """A module's parameters by name (noisy layers: their means, what evaluation applies)."""

    def __init__(self, module: torch.nn.Module, product: Callable = F.linear) -> None:
        self.product = product  # F.linear, or a function computing the same (layers.onednn_linear)
        self.tensors = {}
        for key, value in module.state_dict().items():
            layer, _, kind = key.rpartition(".")
            kind = {"weight_mu": "weight", "bias_mu": "bias"}.get(kind, kind)
            if kind in ("weight", "bias"):
                self.tensors[f"{layer}.{kind}"] = value

    def linear(self, name: str, x: torch.Tensor) -> torch.Tensor:
        return self.product(x, self.tensors[name + ".weight"], self.tensors.get(name + ".bias"))

    def relu(self, name: str, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.linear(name, x))


def joint_state(robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                human_radius, human_mask, robot_theta=None) -> np.ndarray:
    """``rotate_joint_state`` of one observation: robot arrays (2,) and scalars, human arrays (N, 2) / (N,)
    -> (N, 13) float32, the same values to the bit (the same float64 operations, on one row)."""
    return framed_joint_state(robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                              human_radius, human_mask, robot_theta)[0]


def framed_joint_state(robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                       human_radius, human_mask, robot_theta=None) -> tuple[np.ndarray, float, float]:
    """``joint_state`` and the goal frame's cos and sin (``sarl.goal_frame``'s values, as floats).

    The robot's entries are float64 scalars (Python floats are IEEE doubles: the same products and sums as
    numpy's elementwise ones); the trigonometry and ``hypot`` are numpy's, as in the batched path."""
    to_goal = robot_goal - robot_pos
    rot = np.arctan2(to_goal[1:2], to_goal[0:1])  # (1,): numpy's own trigonometry, as the batched path
    cos, sin = float(np.cos(rot)[0]), float(np.sin(rot)[0])
    rvx, rvy = robot_vel.tolist()
    theta = 0.0 if robot_theta is None else float(robot_theta - rot[0])
    robot = [float(np.hypot(to_goal[0], to_goal[1])), float(robot_v_pref), theta, float(robot_radius),
             rvx * cos + rvy * sin, rvy * cos - rvx * sin]
    rel = human_pos - robot_pos
    out = np.empty((len(human_pos), 13))
    out[:, :6] = robot
    out[:, 6] = rel[:, 0] * cos + rel[:, 1] * sin
    out[:, 7] = rel[:, 1] * cos - rel[:, 0] * sin
    out[:, 8] = human_vel[:, 0] * cos + human_vel[:, 1] * sin
    out[:, 9] = human_vel[:, 1] * cos - human_vel[:, 0] * sin
    out[:, 10] = human_radius
    out[:, 11] = np.hypot(rel[:, 0], rel[:, 1])
    out[:, 12] = robot_radius + human_radius
    if not human_mask.all():
        out[~human_mask, 6:] = 0.0
    return out.astype(np.float32), cos, sin


def observation_joint_state(obs, unicycle: bool = False) -> tuple[np.ndarray, float, float]:
    """``framed_joint_state`` of episode 0 of a CrowdObservation: (N, 13) float32, the goal frame's cos and sin."""
    return framed_joint_state(obs.robot_pos[0], obs.robot_vel[0], obs.robot_goal[0], obs.robot_radius[0],
                              obs.robot_v_pref[0], obs.human_pos[0], obs.human_vel[0], obs.human_radius[0],
                              obs.human_mask[0], robot_theta=obs.robot_theta[0] if unicycle else None)


def observation_inputs(obs, unicycle: bool = False) -> tuple[torch.Tensor, torch.Tensor, float, float]:
    """Episode 0 of a CrowdObservation as the networks' inputs, state (1, N, 13) and mask (1, N), and the cos
    and sin of its goal frame."""
    state, cos, sin = observation_joint_state(obs, unicycle)
    return torch.from_numpy(state[None]), torch.from_numpy(obs.human_mask[:1]), cos, sin


def from_goal_frame(vx: float, vy: float, cos: float, sin: float) -> tuple[float, float]:
    """``sarl.from_goal_frame`` of one goal-frame vector: the same float64 operations on scalars."""
    return vx * cos - vy * sin, vx * sin + vy * cos


def _everyone(mask: torch.Tensor) -> bool:
    """Every human of every state in view (and at least one human slot)."""
    return mask.shape[-1] > 0 and bool(mask.all())


def _present_mean(e: torch.Tensor, mask: torch.Tensor, everyone: bool) -> torch.Tensor:
    """The mean of the present humans' embeddings. With everyone present the mask multiplies by 1 and divides
    by N: the same sums without those operations (x * 1 is x, and the sum runs over the same values)."""
    if everyone:
        return e.sum(1) / float(e.shape[1])
    present = mask.unsqueeze(-1).to(e.dtype)
    return (e * present).sum(1) / present.sum(1).clamp(min=1.0)


def _masked_softmax(scores: torch.Tensor, mask: torch.Tensor, everyone: bool) -> torch.Tensor:
    if everyone:  # nothing to fill, and the weights times 1
        return torch.softmax(scores, dim=1)
    return torch.softmax(scores.masked_fill(~mask, -1e9), dim=1) * mask.to(scores.dtype)


def imitation_velocity(w: Weights, head: str, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``ImitationNetwork(encoder="sarl")`` forward's velocity (1, 2) (SocialAttentionEncoder, then the head)."""
    everyone = _everyone(mask)
    e = w.relu("encoder.mlp1.2", w.relu("encoder.mlp1.0", state))
    mean = _present_mean(e, mask, everyone)
    hidden = torch.relu(w.linear("encoder.attention_e", e) + w.linear("encoder.attention_g", mean).unsqueeze(1))
    weights = _masked_softmax(w.linear("encoder.attention_out", hidden).squeeze(-1), mask, everyone)
    social = (weights.unsqueeze(-1) * w.relu("encoder.mlp2.0", e)).sum(1)
    h = torch.cat([social, w.relu("encoder.robot.0", state[:, 0, :SELF_STATE_DIM])], dim=-1)
    return w.linear("head.2", w.relu("head.0", h)) if head == "mlp" else w.linear("head.0", h)


def rainbow_q_values(w: Weights, atoms: int, actions: int, support: torch.Tensor, state: torch.Tensor,
                     mask: torch.Tensor) -> torch.Tensor:
    """``RainbowNetwork.q_values`` in evaluation (mean weights): (1, actions)."""
    everyone = _everyone(mask)
    e = w.relu("interaction.mlp1.2", w.relu("interaction.mlp1.0", state))
    mean = _present_mean(e, mask, everyone)
    first_w, first_b = w.tensors["interaction.attention.0.weight"], w.tensors["interaction.attention.0.bias"]
    width = e.shape[-1]
    hidden = F.linear(e, first_w[:, :width], first_b) + F.linear(mean, first_w[:, width:]).unsqueeze(1)
    scores = w.linear("interaction.attention.4", w.relu("interaction.attention.2", torch.relu(hidden))).squeeze(-1)
    weights = _masked_softmax(scores, mask, everyone)
    attended = (weights.unsqueeze(-1) * w.linear("interaction.mlp2.2", w.relu("interaction.mlp2.0", e))).sum(1)
    h = torch.relu(w.linear("feature", torch.cat([state[:, 0, :SELF_STATE_DIM], attended], dim=1)))
    value = w.linear("value.1", w.relu("value.0", h)).view(-1, 1, atoms)
    advantage = w.linear("advantage.1", w.relu("advantage.0", h)).view(-1, actions, atoms)
    log_p = F.log_softmax(value + advantage - advantage.mean(1, keepdim=True), dim=-1)
    return (log_p.exp() * support).sum(-1)


class RainbowArrays:
    """A frozen ``RainbowNetwork``'s evaluation weights (noisy layers at their means) as float32 numpy arrays, for
    ``q_values`` of one observation.

    One observation is 5 rows through the interaction module and one through the heads: some 0.5 M multiply-adds,
    less than the cost of torch's calls around them (docs/figures.md, ``benchmarks/decision_floor.py``). numpy's
    calls cost less, and the layers that read the same input run as one product: the attention's first layer with
    the second module's (both read the embedding), the value and advantage heads' first layers (both read h); the
    attention-weighted sum is taken before the second module's last (linear) layer, as the weights sum to one.
    The same function as the module's, in another order of float32 sums: the Q-values differ from the module's
    by a few units in the seventh digit. ``greedy`` takes the best action from them unless the two best are
    within ``TIE`` of each other; then ``rainbow_q_values`` (the module's own operations, equal to the bit)
    decides, so the action, hence the episode, is always the module's (``exact_decisions`` counts those).
    """

    TIE = 1e-5  # some 7x the largest difference to the module's Q-values on the test cases (benchmarks/single_decisions.py)

    def __init__(self, w: Weights, atoms: int, actions: int, support: torch.Tensor) -> None:
        self.weights, self.support_tensor, self.exact_decisions = w, support, 0
        t = {k: v.detach().numpy().astype(np.float32) for k, v in w.tensors.items()}
        width = t["interaction.mlp1.2.weight"].shape[0]
        first = t["interaction.attention.0.weight"]
        self.atoms, self.actions, self.width = atoms, actions, width
        self.w1, self.b1 = t["interaction.mlp1.0.weight"].T.copy(), t["interaction.mlp1.0.bias"]
        self.w2, self.b2 = t["interaction.mlp1.2.weight"].T.copy(), t["interaction.mlp1.2.bias"]
        # the embedding's two readers: [attention's embedding half | second module's first layer]
        self.we = np.concatenate([first[:, :width].T, t["interaction.mlp2.0.weight"].T], axis=1)
        self.be = np.concatenate([t["interaction.attention.0.bias"], t["interaction.mlp2.0.bias"]])
        self.wg = first[:, width:].T.copy()  # the mean embedding's half
        self.wa2, self.ba2 = t["interaction.attention.2.weight"].T.copy(), t["interaction.attention.2.bias"]
        self.wa4, self.ba4 = t["interaction.attention.4.weight"][0].copy(), float(t["interaction.attention.4.bias"][0])
        self.wm2, self.bm2 = t["interaction.mlp2.2.weight"].T.copy(), t["interaction.mlp2.2.bias"]
        self.wf, self.bf = t["feature.weight"].T.copy(), t["feature.bias"]
        hidden = t["value.0.weight"].shape[0]
        self.hidden = hidden
        self.wh = np.concatenate([t["value.0.weight"].T, t["advantage.0.weight"].T], axis=1)
        self.bh = np.concatenate([t["value.0.bias"], t["advantage.0.bias"]])
        self.wadv, self.badv = t["advantage.1.weight"].T.copy(), t["advantage.1.bias"]
        # the dueling offset V(h) - mean_a A(h) in one product on both heads' hidden units: the mean over the
        # actions of a linear layer is the linear layer of its mean weights
        adv_w = t["advantage.1.weight"].reshape(actions, atoms, hidden).mean(0)  # (atoms, hidden)
        adv_b = t["advantage.1.bias"].reshape(actions, atoms).mean(0)
        self.woffset = np.concatenate([t["value.1.weight"].T, -adv_w.T], axis=0)  # (2 hidden, atoms)
        self.boffset = t["value.1.bias"] - adv_b
        # the expectation and the normalization in one product: columns (support, 1)
        self.support = np.stack([support.numpy().astype(np.float32), np.ones(atoms, dtype=np.float32)], axis=1)
        self.feature = np.empty(SELF_STATE_DIM + self.wm2.shape[1], dtype=np.float32)

    def greedy(self, state: np.ndarray, mask: np.ndarray) -> int:
        """The module's greedy action for one observation (``q_values``' arguments)."""
        q = self.q_values(state, mask)
        best = int(q.argmax())
        top = q[best]
        q[best] = -np.inf
        if q.max() < top - self.TIE:
            return best
        self.exact_decisions += 1  # a near tie: the float32 rounding of the fused layers could decide it
        with torch.inference_mode():
            exact = rainbow_q_values(self.weights, self.atoms, self.actions, self.support_tensor,
                                     torch.from_numpy(state[None]), torch.from_numpy(mask[None]))
        return int(exact.argmax())

    def q_values(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Expected return of every action (actions,) for one observation: ``state`` (N, 13) float32, ``mask`` (N,)
        with at least one human in view."""
        rows = state if mask.all() else state[mask]  # the module weighs and averages the present humans only
        e = _dense_relu(_dense_relu(rows, self.w1, self.b1), self.w2, self.b2)
        both = e @ self.we
        both += self.be
        both[:, :self.width] += (np.add.reduce(e, axis=0) @ self.wg) * (1.0 / len(e))
        np.maximum(both, 0, out=both)
        scores = _dense_relu(both[:, :self.width], self.wa2, self.ba2) @ self.wa4
        scores += self.ba4
        weights = np.exp(scores - scores.max())
        weights /= weights.sum()
        feature = self.feature
        feature[:SELF_STATE_DIM] = state[0, :SELF_STATE_DIM]
        feature[SELF_STATE_DIM:] = (weights @ both[:, self.width:]) @ self.wm2 + self.bm2
        heads = _dense_relu(_dense_relu(feature, self.wf, self.bf), self.wh, self.bh)
        logits = heads[self.hidden:] @ self.wadv
        logits += self.badv
        logits = logits.reshape(self.actions, self.atoms)
        logits += heads @ self.woffset + self.boffset
        # softmax over the atoms of each action, shifted by the largest logit of all (exp never overflows); an
        # action whose every logit lies some 70 below it would lose its precision, and is shifted by its own
        shifted = logits - logits.max()
        np.exp(shifted, out=shifted)
        moments = shifted @ self.support
        if moments[:, 1].min() < 1e-30:
            logits -= np.maximum.reduce(logits, axis=1, keepdims=True)
            np.exp(logits, out=logits)
            moments = logits @ self.support
        return moments[:, 0] / moments[:, 1]


def _dense_relu(x: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """relu(x @ weight + bias), in place on the fresh product."""
    out = x @ weight
    out += bias
    return np.maximum(out, 0, out=out)


def _linear_relu(w: Weights, name: str, x: torch.Tensor) -> torch.Tensor:
    return torch.relu_(w.linear(name, x))  # in place on the fresh product: the same values, no second tensor


def sarl_values(w: Weights, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``SarlValueNetwork.forward`` for inference (no autograd): (B, N, 13), (B, N) -> (B,), equal to the bit.

    The lookahead's value pass at every batch size, not only one observation: the ReLUs in place and, with
    everyone in view, the mask's operations left out (the same values)."""
    everyone = _everyone(mask)
    e = _linear_relu(w, "mlp1.2", _linear_relu(w, "mlp1.0", state))
    mean = _present_mean(e, mask, everyone)
    first_w, first_b = w.tensors["attention.0.weight"], w.tensors["attention.0.bias"]
    width = e.shape[-1]
    hidden = torch.relu_(w.product(e, first_w[:, :width], first_b) + w.product(mean, first_w[:, width:]).unsqueeze(1))
    scores = w.linear("attention.4", _linear_relu(w, "attention.2", hidden)).squeeze(-1)
    attended = (_masked_softmax(scores, mask, everyone).unsqueeze(-1) * w.linear("mlp2.2", _linear_relu(w, "mlp2.0", e))).sum(1)
    x = torch.cat([state[:, 0, :SELF_STATE_DIM], attended], dim=1)
    x = _linear_relu(w, "mlp3.4", _linear_relu(w, "mlp3.2", _linear_relu(w, "mlp3.0", x)))
    return w.linear("mlp3.6", x).squeeze(-1)
