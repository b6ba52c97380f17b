"""The Social-NCE loss (paper, eq. 5-6) and a module tying sampler, projection head and event encoder."""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import torch
from torch import nn

from snce_nav.snce.key_loss import fused_info_nce
from snce_nav.snce.heads import EventEncoder, OfficialEventEncoder, ProjectionHead
from snce_nav.snce.sampling import positive_samples, random_negatives, social_negatives


class Sampling(str, Enum):
    SOCIAL = "social"  # negatives around the other agents' futures (Social-NCE)
    RANDOM = "random"  # negatives around the primary agent, ignoring the others (baseline)


def info_nce(
    query: torch.Tensor,
    key_pos: torch.Tensor,
    key_neg: torch.Tensor,
    pos_mask: torch.Tensor,
    neg_mask: torch.Tensor,
    temperature: float = 0.1,
    across_horizons: bool = True,
) -> torch.Tensor:
    """L = -log( exp(q.k+/tau) / (exp(q.k+/tau) + sum_n exp(q.k_n/tau)) ), averaged over valid positives.

    query: (B, D) unit; key_pos: (B, H, D); key_neg: (B, H, M, D); pos_mask: (B, H); neg_mask: (B, H, M).
    ``across_horizons``: each horizon's positive competes with the negatives of *all* valid horizons
    (the official code's pairing); otherwise only with its own horizon's. Masked keys are excluded (not
    zero-filled): a masked negative never enters a denominator, a masked positive adds no term.
    """
    B, H, M, _ = key_neg.shape
    sim_pos = (query[:, None, :] * key_pos).sum(-1) / temperature  # (B, H)
    sim_neg = (query[:, None, None, :] * key_neg).sum(-1) / temperature  # (B, H, M)
    neg_valid = neg_mask & pos_mask[:, :, None]  # a horizon past the episode end has no future to sample
    sim_neg = sim_neg.masked_fill(~neg_valid, float("-inf"))
    if across_horizons:
        negatives = sim_neg.reshape(B, 1, H * M).expand(B, H, H * M)
    else:
        negatives = sim_neg
    logits = torch.cat([sim_pos[..., None], negatives], dim=-1)  # (B, H, 1 + K)
    per_positive = torch.logsumexp(logits, dim=-1) - sim_pos  # -log softmax of the positive
    weight = pos_mask.to(per_positive)
    return (per_positive * weight).sum() / weight.sum().clamp(min=1.0)


@dataclass
class SocialNCEConfig:
    sampling: Sampling = Sampling.SOCIAL
    horizons: tuple[int, ...] = (1, 2, 3, 4)  # steps ahead, Lambda
    temperature: float = 0.1  # tau
    comfort_distance: float = 0.6  # rho, m: two body radii
    noise: float = 0.05  # c_eps, m
    num_random: int = 10  # random baseline: negatives per horizon
    across_horizons: bool = True
    embed_dim: int = 8  # dimension of queries and keys
    hidden_dim: int = 32  # projection head's hidden layer
    event_hidden_dim: int = 16  # event encoder's hidden layer: it embeds ~160 keys per sample, keep it small
    fused: bool = True  # CPU: compute the key side with the compiled kernel of snce/key_kernel.py (same numbers)
    noise_distribution: str = "gaussian"  # of eps: gaussian N(0, noise^2) | uniform U(-noise/2, noise/2) (official)
    event_encoder: str = "joint"  # joint: EventEncoder | official: OfficialEventEncoder (heads.py)
    random_noise: bool = False  # random baseline: eps on the negatives too (the official `local` sampling)


class SocialNCE(nn.Module):
    """Contrastive auxiliary task on any encoder's representation h (model-agnostic).

    ``forward(h, robot_future, human_future, future_mask, human_mask)`` returns the loss, where the
    futures are positions at t + dt for dt in ``config.horizons``, in the frame the encoder sees:
    robot_future (B, H, 2), human_future (B, H, N, 2), future_mask (B, H) (the horizon lies inside
    the episode), human_mask (B, N) or (B, H, N) (that agent is present).
    """

    def __init__(self, feature_dim: int, config: SocialNCEConfig | None = None) -> None:
        super().__init__()
        self.config = config or SocialNCEConfig()
        c = self.config
        self.projection_head = ProjectionHead(feature_dim, c.hidden_dim, c.embed_dim)
        if c.event_encoder == "joint":
            self.event_encoder = EventEncoder(c.event_hidden_dim, c.embed_dim, max(c.horizons))
        elif c.event_encoder == "official":  # the official code's: time branch only for several horizons
            self.event_encoder = OfficialEventEncoder(c.event_hidden_dim, c.embed_dim, c.horizons,
                                                      temporal=len(c.horizons) > 1)
        else:
            raise ValueError(f"event_encoder must be joint or official, got {c.event_encoder!r}")
        self.register_buffer("horizons", torch.tensor(c.horizons, dtype=torch.float32), persistent=False)

    def forward(
        self,
        h: torch.Tensor,
        robot_future: torch.Tensor,
        human_future: torch.Tensor,
        future_mask: torch.Tensor,
        human_mask: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        c = self.config
        positives = positive_samples(robot_future, c.noise, generator, c.noise_distribution)
        if Sampling(c.sampling) is Sampling.SOCIAL:
            negatives, neg_mask = social_negatives(human_future, human_mask, c.comfort_distance, c.noise, generator,
                                                   c.noise_distribution)
        else:
            negatives, neg_mask = random_negatives(robot_future, c.num_random, generator=generator,
                                                   noise=c.noise if c.random_noise else 0.0,
                                                   distribution=c.noise_distribution)
        query = self.projection_head(h)  # (B, D)
        hz = self.horizons.to(h)
        if c.fused and h.device.type == "cpu":  # both event encoders have a kernel (fused.py)
            return fused_info_nce(query, self.event_encoder, positives, negatives, future_mask, neg_mask, hz,
                                  c.temperature, c.across_horizons)
        key_pos = self.event_encoder(positives, hz[None, :])  # (B, H, D)
        key_neg = self.event_encoder(negatives, hz[None, :, None])  # (B, H, M, D)
        return info_nce(query, key_pos, key_neg, future_mask, neg_mask, c.temperature, c.across_horizons)
