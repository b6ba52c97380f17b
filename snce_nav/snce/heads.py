"""The two small networks of Social-NCE: the projection head psi (query) and the event encoder phi (keys)."""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class ProjectionHead(nn.Module):
    """psi: a 2-layer MLP from the encoder's representation h to the unit sphere (query q)."""

    def __init__(self, in_dim: int, hidden_dim: int = 64, embed_dim: int = 8) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, embed_dim))

    def forward(self, h: torch.Tensor) -> torch.Tensor:  # (B, in_dim) -> (B, embed_dim), unit norm
        return F.normalize(self.net(h), dim=-1)


class EventEncoder(nn.Module):
    """phi(s, dt): a 2-layer MLP on a location and its horizon -> a key on the unit sphere.

    The horizon enters as dt / max_horizon so that one encoder embeds several horizons at once
    (Lambda = {1..4}); with a single horizon it acts as the paper's location encoder. The first layer
    on [x, y, dt] is computed as W_xy [x, y] + (w_t dt + b): the horizon term is one row per horizon,
    broadcast over the ~160 keys of each sample instead of concatenated to every one of them.
    """

    def __init__(self, hidden_dim: int = 16, embed_dim: int = 8, max_horizon: int = 4) -> None:
        super().__init__()
        self.max_horizon = float(max_horizon)
        self.spatial = nn.Linear(2, hidden_dim, bias=False)
        self.temporal = nn.Linear(1, hidden_dim)
        self.out = nn.Linear(hidden_dim, embed_dim)

    def forward(self, location: torch.Tensor, horizon: torch.Tensor) -> torch.Tensor:
        """location: (..., 2) m; horizon: broadcastable to location[..., 0] (steps) -> (..., embed_dim)."""
        dt = horizon.to(location).unsqueeze(-1) / self.max_horizon  # (..., 1), broadcast below
        hidden = torch.relu(self.spatial(location) + self.temporal(dt))
        return F.normalize(self.out(hidden), dim=-1)


class OfficialEventEncoder(nn.Module):
    """The official code's key encoders (``crowd_nav/snce/model.py``), as one module.

    With ``temporal`` (its ``EventEncoder``, used for multi-horizon social sampling): the time input
    goes through Linear(1, E) + ReLU and the location through Linear(2, E) + ReLU, separately, then
    [time, location] through Linear(2E, E) + ReLU + Linear(E, D). The time input of horizon k (k = 0
    for the first of H horizons) is k - (H - 1) / 2 (``contrastive.py``: ``arange(H) - (H - 1) * 0.5``).
    Without (its ``SpatialEncoder``, used for single-horizon sampling): Linear(2, E) + ReLU + Linear(E, D)
    on the location only. Keys are normalized, as ``contrastive.py`` does after the encoder.
    """

    def __init__(self, hidden_dim: int = 8, embed_dim: int = 8, horizons: tuple[int, ...] = (1, 2, 3, 4),
                 temporal: bool = True) -> None:
        super().__init__()
        self.horizons = tuple(int(h) for h in horizons)
        self.temporal = nn.Sequential(nn.Linear(1, hidden_dim), nn.ReLU()) if temporal else None
        self.spatial = nn.Sequential(nn.Linear(2, hidden_dim), nn.ReLU())
        width = 2 * hidden_dim if temporal else hidden_dim
        layers = [nn.Linear(width, hidden_dim), nn.ReLU()] if temporal else []
        self.encoder = nn.Sequential(*layers, nn.Linear(hidden_dim, embed_dim))

    def time_input(self, horizon: torch.Tensor) -> torch.Tensor:
        """k - (H - 1) / 2 for the k-th of the encoder's H horizons (horizon given in steps)."""
        index = torch.zeros_like(horizon)
        for k, h in enumerate(self.horizons):
            index = torch.where(horizon == h, torch.full_like(horizon, float(k)), index)
        return index - (len(self.horizons) - 1) / 2

    def forward(self, location: torch.Tensor, horizon: torch.Tensor) -> torch.Tensor:
        """location: (..., 2) m; horizon: broadcastable to location[..., 0] (steps) -> (..., embed_dim)."""
        space = self.spatial(location)
        if self.temporal is None:
            return F.normalize(self.encoder(space), dim=-1)
        t = self.time_input(horizon.to(location)).expand(location.shape[:-1]).unsqueeze(-1)
        return F.normalize(self.encoder(torch.cat([self.temporal(t), space], dim=-1)), dim=-1)
