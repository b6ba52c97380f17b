"""Small network pieces shared by the value network (SARL) and the imitation network."""
from __future__ import annotations

from torch import nn


def mlp(in_dim: int, dims: list[int], last_relu: bool = False) -> nn.Sequential:
    """Linear layers of the given widths with ReLU between them (and after the last when ``last_relu``)."""
    layers: list[nn.Module] = []
    for i, dim in enumerate(dims):
        layers.append(nn.Linear(in_dim, dim))
        if i < len(dims) - 1 or last_relu:
            layers.append(nn.ReLU())
        in_dim = dim
    return nn.Sequential(*layers)
