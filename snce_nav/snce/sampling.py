"""Where the keys of Social-NCE come from: the positive and the negatives of each horizon.

All functions are batched and frame-agnostic (give them positions in the encoder's frame).
Shapes: B samples, H horizons, N other agents.
"""
from __future__ import annotations

import math

import torch

# Eight directions theta_p = p * pi / 4, p = 0..7 (paper, section 3.3).
SOCIAL_DIRECTIONS = torch.tensor([[math.cos(p * math.pi / 4), math.sin(p * math.pi / 4)] for p in range(8)])


NOISE_DISTRIBUTIONS = ("gaussian", "uniform")


def sample_noise(shape: torch.Size | tuple[int, ...], noise: float, distribution: str = "gaussian",
                 generator: torch.Generator | None = None, device: torch.device | None = None) -> torch.Tensor:
    """The noise eps added to every key location, per axis.

    gaussian: N(0, noise^2) (the paper's eq. 7, read as a standard deviation). uniform: U(-noise/2, noise/2),
    what the official code draws (``torch.rand(...).sub(0.5) * noise_local`` with ``noise_local = 0.05``).
    """
    if distribution == "gaussian":
        return torch.randn(shape, generator=generator, device=device) * noise
    if distribution == "uniform":
        return torch.rand(shape, generator=generator, device=device).sub_(0.5).mul_(noise)
    raise ValueError(f"noise distribution must be one of {', '.join(NOISE_DISTRIBUTIONS)}, got {distribution!r}")


def positive_samples(robot_future: torch.Tensor, noise: float = 0.05,
                     generator: torch.Generator | None = None, distribution: str = "gaussian") -> torch.Tensor:
    """The primary agent's true future position plus noise eps (``sample_noise``: std ``noise`` m by default).

    robot_future: (B, H, 2) -> (B, H, 2).
    """
    if distribution != "gaussian":
        return robot_future + sample_noise(robot_future.shape, noise, distribution, generator, robot_future.device)
    eps = torch.randn(robot_future.shape, generator=generator, device=robot_future.device) * noise
    return robot_future + eps


def social_negatives(
    human_future: torch.Tensor,
    human_mask: torch.Tensor,
    comfort_distance: float = 0.6,
    noise: float = 0.05,
    generator: torch.Generator | None = None,
    distribution: str = "gaussian",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Social sampling: around every other agent j's future position, 8 points at comfort distance rho.

    s_neg = p_j(t + dt) + rho * (cos theta_p, sin theta_p) + eps  (paper, eq. 7)

    human_future: (B, H, N, 2); human_mask: (B, H, N) or (B, N) bool (agent present at that horizon).
    Returns negatives (B, H, 8N, 2) and their mask (B, H, 8N): 8 rows per agent, agent-major.
    """
    B, H, N, _ = human_future.shape
    offsets = (comfort_distance * SOCIAL_DIRECTIONS.to(human_future)).reshape(16)  # (8 directions x 2)
    # p_j + rho * d_p for all 8 p at once, as one small matrix product: [x, y] @ [[1, 0] * 8, [0, 1] * 8]
    # copies x and y exactly into the 16 columns (the same numbers as broadcasting, at a fraction of the
    # cost of a broadcast whose last dimension is 2)
    copy = torch.eye(2, dtype=human_future.dtype, device=human_future.device).repeat(1, 8)
    neg = torch.addmm(offsets, human_future.reshape(-1, 2), copy).view(B, H, N, 8, 2)
    if distribution == "gaussian":
        neg += torch.randn(neg.shape, generator=generator, device=neg.device).mul_(noise)
    else:
        neg += sample_noise(neg.shape, noise, distribution, generator, neg.device)
    if human_mask.dim() == 2:
        human_mask = human_mask[:, None, :].expand(B, H, N)
    mask = human_mask[:, :, :, None].expand(B, H, N, 8)
    return neg.reshape(B, H, N * 8, 2), mask.reshape(B, H, N * 8)


def random_negatives(
    robot_future: torch.Tensor,
    num: int = 10,
    min_radius: float = 0.6,
    max_radius: float = 2.6,
    generator: torch.Generator | None = None,
    noise: float = 0.0,
    distribution: str = "gaussian",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Conventional negatives: ``num`` points around the primary agent's future position, at radius
    U[min_radius, max_radius] and a uniform angle, regardless of where the other agents are; with
    ``noise`` > 0 each point also gets ``sample_noise`` (the official code's ``local`` sampling does).

    robot_future: (B, H, 2) -> negatives (B, H, num, 2), mask (B, H, num) all True.
    """
    B, H, _ = robot_future.shape
    dev = robot_future.device
    radius = min_radius + (max_radius - min_radius) * torch.rand((B, H, num), generator=generator, device=dev)
    angle = 2 * math.pi * torch.rand((B, H, num), generator=generator, device=dev)
    offset = torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1) * radius[..., None]
    neg = robot_future[:, :, None, :] + offset.to(robot_future)
    if noise > 0:
        neg = neg + sample_noise(neg.shape, noise, distribution, generator, dev).to(neg)
    return neg, torch.ones((B, H, num), dtype=torch.bool, device=dev)
