"""MLP base: deterministic regression of a whole action chunk from the stacked observations.

With ``image_shape`` set (image PushT), the MLP reads each frame's CNN features followed by
the frames' states (:meth:`~tas_sb3.chunking.policy.TorchChunkingPolicy.features`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from tas_sb3.chunking.base import MinMaxNormalizer
from tas_sb3.chunking.nets import build_mlp, check_hidden, regression_loss
from tas_sb3.chunking.policy import ChunkingConfig, TorchChunkingPolicy

__all__ = ["MLPConfig", "MLPPolicy"]


@dataclass
class MLPConfig(ChunkingConfig):
    """MLP chunk regressor (the TAS paper's MLP base: l = 32)."""

    hidden_dims: tuple[int, ...] = (512, 512, 512)
    """Widths of the hidden layers."""
    dropout: float = 0.1
    """Dropout after each hidden layer (206 demonstrations overfit quickly)."""
    loss: str = "mse"
    """Regression loss on normalized actions: ``"mse"`` or ``"l1"``."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.hidden_dims = check_hidden(self, self.hidden_dims, self.dropout)
        if self.loss not in ("mse", "l1"):
            raise ValueError(f"MLPConfig.loss must be 'mse' or 'l1', got {self.loss!r}")


class MLPPolicy(TorchChunkingPolicy):
    """``features(obs) [B, F]`` -> MLP -> ``[B, l, action_dim]``, all in normalized units."""

    arch = "mlp"
    config_class = MLPConfig

    def __init__(self, config: MLPConfig, obs_normalizer: MinMaxNormalizer,
                 action_normalizer: MinMaxNormalizer,
                 offset_normalizer: MinMaxNormalizer | None = None) -> None:
        super().__init__(config, obs_normalizer, action_normalizer, offset_normalizer)
        self.net = build_mlp(self.feature_dim, config.hidden_dims,
                             config.horizon * config.action_dim, config.dropout)

    @classmethod
    def upgrade_state_dict(cls, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        # Image MLPs saved before every architecture read images named their CNN "encoder".
        return {("image_" + k if k.startswith("encoder.") else k): v for k, v in tensors.items()}

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.net(self.features(obs))
        return out.view(obs.shape[0], self.horizon, self.action_dim)

    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"loss": regression_loss(self(obs), actions, self.config.loss)}

    def sample(self, obs: torch.Tensor) -> torch.Tensor:
        return self(obs)
