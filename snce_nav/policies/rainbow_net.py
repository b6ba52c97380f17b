"""Rainbow's network for crowd navigation: noisy linear layers, SARL's interaction and pooling, the extra
linear layer whose output h is Social-NCE's representation, and dueling categorical (C51) heads.

It sits beside the other policies' networks so that the Rainbow policy loads it without the learner;
snce_nav/rl/rainbow.py trains it. Actions: CrowdNav's 81 holonomic actions, expressed in the goal frame the
network sees (heading 0 points to the goal) and rotated back to the world frame to be executed
(``world_actions``): stop, 5 speeds exponentially spaced in (0, v_pref] x 16 headings. docs/rainbow.md
states every choice and its reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from snce_nav.policies.layers import mlp
from snce_nav.policies.sarl import (JOINT_STATE_DIM, NUM_ACTIONS, SELF_STATE_DIM, SarlValueNetwork,
                                    from_goal_frame, goal_frame, holonomic_actions)


@dataclass(frozen=True)
class RainbowConfig:
    """The network's sizes and the distributional support (docs/rainbow.md gives each value's reason)."""

    feature_dim: int = 128  # h: the extra linear layer's width (Social-NCE's representation)
    head_hidden: int = 64  # hidden width of the value and advantage streams
    atoms: int = 51  # C51
    v_min: float = -2.0  # support of the return distribution
    v_max: float = 2.0
    noisy_sigma0: float = 0.5  # factorised Gaussian noise: sigma_0 / sqrt(fan_in) (Fortunato et al.)


# ---------------------------------------------------------------------------------------- noisy linear
class NoisyLinear(nn.Module):
    """y = (mu_w + sigma_w * eps_w) x + mu_b + sigma_b * eps_b with factorised Gaussian noise
    eps_w = f(eps_out) f(eps_in)^T, f(x) = sign(x) sqrt|x| (Fortunato et al., 2018).

    The noise is a buffer, drawn by ``reset_noise`` (once per acting step and per update); in eval mode
    the layer is its mean (mu) only, for greedy evaluation.
    """

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5) -> None:
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        bound = 1.0 / math.sqrt(in_features)
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full((out_features, in_features), sigma0 * bound))
        self.bias_mu = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), sigma0 * bound))
        self.register_buffer("eps_in", torch.zeros(in_features), persistent=False)
        self.register_buffer("eps_out", torch.zeros(out_features), persistent=False)

    @staticmethod
    def _scaled(x: torch.Tensor) -> torch.Tensor:
        return x.sign() * x.abs().sqrt()

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        self.eps_in = self._scaled(torch.randn(self.in_features, generator=generator))
        self.eps_out = self._scaled(torch.randn(self.out_features, generator=generator))

    def effective(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The weight and bias this layer applies now: (mu + sigma * eps_out eps_in^T, ...), or the means
        in evaluation."""
        if not self.training:
            return self.weight_mu, self.bias_mu
        return (self.weight_mu + self.weight_sigma * torch.outer(self.eps_out, self.eps_in),
                self.bias_mu + self.bias_sigma * self.eps_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        # (mu + sigma * eps_out eps_in^T) x = mu x + eps_out * (sigma (eps_in * x)): no outer product formed
        noise = F.linear(x * self.eps_in, self.weight_sigma) * self.eps_out
        return F.linear(x, self.weight_mu, self.bias_mu + self.bias_sigma * self.eps_out) + noise


# ---------------------------------------------------------------------------------------- network
class SarlInteraction(nn.Module):
    """SARL's interaction and pooling modules (``SarlValueNetwork`` without its value MLP):
    e_i = mlp1(s_i), attention over present humans from [e_i, mean e], attended sum of mlp2(e_i);
    returns [self state (6), attended feature (50)]. Same layer names and sizes as SARL's."""

    out_dim = SELF_STATE_DIM + 50

    def __init__(self) -> None:
        super().__init__()
        self.mlp1 = mlp(JOINT_STATE_DIM, [150, 100], last_relu=True)
        self.mlp2 = mlp(100, [100, 50])
        self.attention = mlp(2 * 100, [100, 100, 1])

    attention_weights = SarlValueNetwork.attention_weights  # the same masked softmax attention

    def forward(self, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        embedding = self.mlp1(state)
        weights = self.attention_weights(embedding, mask)
        attended = (weights.unsqueeze(-1) * self.mlp2(embedding)).sum(1)
        return torch.cat([state[:, 0, :SELF_STATE_DIM], attended], dim=1)


class RainbowNetwork(nn.Module):
    """(B, N, 13) rotated joint states + mask -> log-probabilities over atoms (B, 81, atoms) and h (B, F).

    h = relu(W [self, attended] + b) is the paper's extra linear layer; the dueling streams are noisy:
    logits = V(h) + A(h) - mean_a A(h), softmax over the atoms per action.
    """

    def __init__(self, config: RainbowConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or RainbowConfig()
        self.interaction = SarlInteraction()
        self.feature = nn.Linear(SarlInteraction.out_dim, c.feature_dim)
        self.value = nn.ModuleList([NoisyLinear(c.feature_dim, c.head_hidden, c.noisy_sigma0),
                                    NoisyLinear(c.head_hidden, c.atoms, c.noisy_sigma0)])
        self.advantage = nn.ModuleList([NoisyLinear(c.feature_dim, c.head_hidden, c.noisy_sigma0),
                                        NoisyLinear(c.head_hidden, NUM_ACTIONS * c.atoms, c.noisy_sigma0)])
        self.register_buffer("support", torch.linspace(c.v_min, c.v_max, c.atoms), persistent=False)

    def features(self, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """h (B, feature_dim): the representation the Social-NCE query is projected from."""
        return F.relu(self.feature(self.interaction(state, mask)))

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """log p(z | s, a): (B, 81, atoms) from h."""
        value = self.value[1](F.relu(self.value[0](h))).view(-1, 1, self.config.atoms)
        advantage = self.advantage[1](F.relu(self.advantage[0](h))).view(-1, NUM_ACTIONS, self.config.atoms)
        return F.log_softmax(value + advantage - advantage.mean(1, keepdim=True), dim=-1)

    def head_at(self, h: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log p(z | s, a) of one action per row (B, atoms): ``head(h)[rows, action]`` without the other
        80 actions' logits. The dueling mean is linear in the last layer, mean_a (W_a x + b_a) =
        (mean_a W_a) x + mean_a b_a, so only the taken action's rows of W and their mean are applied
        (the training loss and the target need no more; a third of an update's time on this head)."""
        c = self.config
        value = self.value[1](F.relu(self.value[0](h)))  # (B, atoms)
        x = F.relu(self.advantage[0](h))  # (B, hidden)
        weight, bias = self.advantage[1].effective()
        weight, bias = weight.view(NUM_ACTIONS, c.atoms, -1), bias.view(NUM_ACTIONS, c.atoms)
        taken = torch.einsum("bj,bkj->bk", x, weight[action]) + bias[action]
        mean = F.linear(x, weight.mean(0), bias.mean(0))
        return F.log_softmax(value + taken - mean, dim=-1)

    def forward(self, state: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.features(state, mask)
        return self.head(h), h

    def q_values(self, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Expected return of every action (B, 81)."""
        log_p, _ = self(state, mask)
        return (log_p.exp() * self.support).sum(-1)

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        for layer in (*self.value, *self.advantage):
            layer.reset_noise(generator)


def world_actions(index: np.ndarray, robot_pos: np.ndarray, robot_goal: np.ndarray, v_pref: np.ndarray) -> np.ndarray:
    """World-frame velocities (B, 2) of action indices (B,) of B robots: CrowdNav's holonomic set
    (``holonomic_actions``) read in the goal frame, so heading 0 points to the goal."""
    local = holonomic_actions(v_pref)[np.arange(len(index)), index]  # (B, 2)
    cos, sin = goal_frame(robot_pos, robot_goal)
    return from_goal_frame(local, cos, sin)
