"""Small network pieces shared by the value network (SARL) and the imitation network."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import torch
from torch import nn

JOINT_STATE_DIM = 13  # the rotated joint state's row: [dg, v_pref, theta, r, vx, vy, px1, py1, vx1, vy1, r1, da, r + r1]
SELF_STATE_DIM = 6  # the robot's part: the first 6 entries


def mlp(in_dim: int, dims: list[int], last_relu: bool = False) -> nn.Sequential:
    """Linear layers of the given widths with ReLU between them (and after the last when ``last_relu``)."""
    layers: list[nn.Module] = []
    for i, dim in enumerate(dims):
        layers.append(nn.Linear(in_dim, dim))
        if i < len(dims) - 1 or last_relu:
            layers.append(nn.ReLU())
        in_dim = dim
    return nn.Sequential(*layers)


def load_checked_state_dict(path: Path | str, model: nn.Module | Callable[[dict], nn.Module],
                            error: type[Exception], kind: str, hint: str = "") -> nn.Module:
    """Load ``path`` into ``model`` with ``weights_only=True`` after checking it is exactly its state_dict.

    ``model`` is the network, or a function that builds it from the loaded dict (for files that say
    which variant they hold). Every failure raises ``error`` naming the file: missing file, unreadable
    or pickled content, not a dict, missing or unexpected keys, a tensor of the wrong shape. ``kind``
    names the network with its article ("a SARL value network"); ``hint`` is appended to the not-found
    message.
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: checkpoint not found{hint}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors come in many types; name the file in every case
        raise error(f"{path}: cannot be read as a torch state_dict ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(state, dict):
        raise error(f"{path}: expected a state_dict (dict of tensors), got {type(state).__name__}")
    if not isinstance(model, nn.Module):
        model = model(state)
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise error(f"{path}: not {kind} checkpoint; missing keys {missing[:5]}, unexpected keys {unexpected[:5]}")
    for key, shape in expected.items():
        value = state[key]
        got = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
        if got != shape:
            raise error(f"{path}: {key} has shape {got}, expected {shape}")
    model.load_state_dict(state)
    return model


# ---------------------------------------------------------------------------------------- oneDNN products
# torch's fp32 F.linear multiplies through MKL's BLAS, which on this project's AMD machine runs its generic code
# path; oneDNN's matmul (the op torch's own compiler emits for a linear layer on CPU) dispatches by instruction
# set and is 1.5-2.2x as fast on products of thousands of rows (benchmarks/onednn_products.py), with a higher
# fixed cost per call, so it only takes products of at least ONEDNN_MIN_ROWS rows: the batched lookahead, the
# training's updates and target passes, not one observation's decision (405 rows). F.linear's bits are not
# promised (its sums may run in another order), only float32 rounding. No autograd through it.
_ONEDNN_LINEAR = getattr(torch.ops.mkldnn, "_linear_pointwise", None) if torch.backends.mkldnn.is_available() else None
ONEDNN_MIN_ROWS = 500
ONEDNN_MIN_WIDTH = 8


def onednn_available() -> bool:
    return _ONEDNN_LINEAR is not None


def _onednn_takes(rows: int, inner: int, out: int) -> bool:
    return _ONEDNN_LINEAR is not None and rows >= ONEDNN_MIN_ROWS and min(inner, out) >= ONEDNN_MIN_WIDTH


def _dense(t: torch.Tensor) -> torch.Tensor:
    """``t``, or a contiguous copy where it is neither contiguous nor a contiguous matrix transposed: oneDNN
    multiplies such a slice (a block of columns, say) on a reference path some thousand times slower."""
    if t.is_contiguous() or (t.dim() == 2 and t.t().is_contiguous()):
        return t
    return t.contiguous()


def onednn_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``F.linear(x, weight, bias)`` through oneDNN when the product is large enough, else F.linear itself."""
    rows = x.numel() // x.shape[-1] if x.numel() else 0
    if not _onednn_takes(rows, weight.shape[1], weight.shape[0]):
        return torch.nn.functional.linear(x, weight, bias)
    return _ONEDNN_LINEAR(x.contiguous(), _dense(weight), bias, "none", [], "")


def onednn_mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` of two matrices through oneDNN when the product is large enough, else torch.mm."""
    if not _onednn_takes(a.shape[0], a.shape[1], b.shape[1]):
        return torch.mm(a, b)
    return _ONEDNN_LINEAR(_dense(a), _dense(b.t()), None, "none", [], "")
