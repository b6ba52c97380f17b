"""Rainbow DQN (Hessel et al., AAAI 2018) for crowd navigation, with the Social-NCE auxiliary task.

The whole learner reads top to bottom: noisy linear layers, the network (SARL's interaction and pooling,
the extra linear layer whose output h is Social-NCE's representation, dueling categorical heads), the
categorical (C51) projection of the n-step double-Q target, and one update with its Social-NCE term:

    L = CE(Phi(R^(n) + gamma^n z, p_target(s_n, argmax_a Q_online(s_n, a))), p_online(s, a))
        + lambda * L_SocialNCE(h(s))

Actions: CrowdNav's 81 holonomic actions (stop, 5 speeds exponentially spaced in (0, v_pref] x 16
headings), expressed in the goal frame the network sees (heading 0 points to the goal) and rotated back
to the world frame to be executed. docs/rainbow.md states every choice and its reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from snce_nav.errors import SnceNavError
from snce_nav.policies.layers import mlp
from snce_nav.policies.sarl import (JOINT_STATE_DIM, NUM_ACTIONS, SELF_STATE_DIM, SarlValueNetwork,
                                    from_goal_frame, goal_frame, holonomic_actions)
from snce_nav.snce import SocialNCE


class TrainingError(SnceNavError):
    """A training run that cannot go on (a non-finite loss, a checkpoint that does not fit): one line."""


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


# ---------------------------------------------------------------------------------------- targets
def project_distribution(next_probs: torch.Tensor, returns: torch.Tensor, discounts: torch.Tensor,
                         support: torch.Tensor) -> torch.Tensor:
    """C51's projection of the distribution of R + discount * Z onto the fixed support.

    next_probs: (B, atoms) p(z_j) of the bootstrapped state-action; returns, discounts: (B,) (discount 0
    at a terminal: all mass on R, clipped). Each atom's mass is split between the two support points
    around Tz = clip(R + discount z_j, v_min, v_max), in proportion to closeness. Returns (B, atoms).
    """
    atoms = support.numel()
    v_min, v_max = float(support[0]), float(support[-1])
    dz = (v_max - v_min) / (atoms - 1)
    tz = (returns[:, None] + discounts[:, None] * support[None, :]).clamp(v_min, v_max)
    b = (tz - v_min) / dz  # (B, atoms) fractional index
    lower, upper = b.floor().long(), b.ceil().long()
    # b exactly on an atom: lower == upper, give it all the mass (the weights below would both be 0)
    lower_w = torch.where(lower == upper, torch.ones_like(b), upper.to(b) - b)
    upper_w = b - lower.to(b)
    out = torch.zeros_like(next_probs)
    out.scatter_add_(1, lower, next_probs * lower_w)
    out.scatter_add_(1, upper, next_probs * torch.where(lower == upper, torch.zeros_like(b), upper_w))
    return out


def double_q_actions(online: RainbowNetwork, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Double Q: the bootstrap action is the online network's greedy action (B,)."""
    return online.q_values(state, mask).argmax(1)


def categorical_targets(online: RainbowNetwork, target: RainbowNetwork, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """The projected n-step double-Q target distributions (B, atoms), without gradient."""
    with torch.no_grad():
        best = double_q_actions(online, batch["next_state"], batch["next_mask"])
        next_probs = target.head_at(target.features(batch["next_state"], batch["next_mask"]), best).exp()
        return project_distribution(next_probs, batch["reward"], batch["discount"], target.support)


@dataclass
class UpdateResult:
    loss: float  # total objective
    rl_loss: float  # importance-weighted cross-entropy
    nce_loss: float | None
    priorities: torch.Tensor  # (B,) new priorities: each transition's cross-entropy


def update(online: RainbowNetwork, target: RainbowNetwork, snce: SocialNCE | None, weight: float,
           optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor], is_weights: torch.Tensor,
           step: int, generator: torch.Generator | None = None, grad_clip: float = 10.0) -> UpdateResult:
    """One gradient step on a prioritized batch; a non-finite loss raises ``TrainingError`` naming ``step``."""
    online.reset_noise(generator)
    target.reset_noise(generator)
    targets = categorical_targets(online, target, batch)
    h = online.features(batch["state"], batch["mask"])
    log_p_a = online.head_at(h, batch["action"])
    cross_entropy = -(targets * log_p_a).sum(-1)  # (B,)
    rl_loss = (is_weights * cross_entropy).mean()
    loss = rl_loss
    nce = None
    if snce is not None:
        nce = snce(h, batch["robot_future"], batch["human_future"], batch["future_mask"], batch["mask"],
                   generator=generator)
        loss = loss + weight * nce
    if not torch.isfinite(loss):
        raise TrainingError(f"non-finite loss at update {step} (rl {rl_loss.item()}, "
                            f"nce {None if nce is None else nce.item()}); stopping the run")
    optimizer.zero_grad()
    loss.backward()
    params = [p for g in optimizer.param_groups for p in g["params"]]
    torch.nn.utils.clip_grad_norm_(params, grad_clip)
    optimizer.step()
    return UpdateResult(loss.item(), rl_loss.item(), None if nce is None else nce.item(),
                        cross_entropy.detach())
