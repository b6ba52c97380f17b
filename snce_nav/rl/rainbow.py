"""Rainbow DQN (Hessel et al., AAAI 2018) for crowd navigation, with the Social-NCE auxiliary task.

The learner reads top to bottom: the categorical (C51) projection of the n-step double-Q target, and one
update of the network (snce_nav/policies/rainbow_net.py) with its Social-NCE term:

    L = CE(Phi(R^(n) + gamma^n z, p_target(s_n, argmax_a Q_online(s_n, a))), p_online(s, a))
        + lambda * L_SocialNCE(h(s))

docs/rainbow.md states every choice and its reason.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from snce_nav.errors import SnceNavError
from snce_nav.policies.rainbow_net import RainbowNetwork
from snce_nav.snce import SocialNCE


class TrainingError(SnceNavError):
    """A training run that cannot go on (a non-finite loss, a checkpoint that does not fit): one line."""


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
