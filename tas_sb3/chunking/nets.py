"""Small network pieces shared by the architectures."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["build_mlp", "regression_loss"]


def build_mlp(in_dim: int, hidden_dims: Sequence[int], out_dim: int, dropout: float = 0.0,
              ) -> nn.Sequential:
    """Linear -> GELU (-> Dropout) per hidden layer, then a linear output layer."""
    layers: list[nn.Module] = []
    for width in hidden_dims:
        layers += [nn.Linear(in_dim, width), nn.GELU()]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def regression_loss(pred: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """Mean ``"mse"`` or ``"l1"`` error."""
    if kind == "mse":
        return F.mse_loss(pred, target)
    if kind == "l1":
        return F.l1_loss(pred, target)
    raise ValueError(f"unknown regression loss {kind!r}; use 'mse' or 'l1'")


def check_hidden(owner: object, hidden_dims: Sequence[int], dropout: float) -> tuple[int, ...]:
    """Validate ``hidden_dims`` (non-empty positive ints) and ``dropout`` (in [0, 1))."""
    dims = tuple(hidden_dims)
    if not dims or any(isinstance(d, bool) or not isinstance(d, int) or d < 1 for d in dims):
        raise ValueError(f"{type(owner).__name__}.hidden_dims must be positive ints, got {dims!r}")
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"{type(owner).__name__}.dropout must be in [0, 1), got {dropout!r}")
    return dims
