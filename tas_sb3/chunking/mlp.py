"""MLP base: deterministic regression of a whole action chunk from the stacked observations.

With ``image_shape`` set (image PushT), each observation of the history is a flat image
observation: its image goes through an :class:`~tas_sb3.chunking.vision.ImageEncoder` trained
from scratch with the MLP (random crops in training, the centre crop at test time), and the
MLP reads the image features of every frame followed by their states.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from tas_sb3.chunking.base import MinMaxNormalizer
from tas_sb3.chunking.nets import build_mlp, check_hidden, regression_loss
from tas_sb3.chunking.policy import ChunkingConfig, TorchChunkingPolicy
from tas_sb3.chunking.vision import ImageEncoder, check_encoder, image_features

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
    encoder_channels: tuple[int, ...] = (32, 32, 64, 64)
    """With ``image_shape``: channels of the CNN's 3 × 3 convolutions (the first two stride 2)."""
    image_features: int = 64
    """With ``image_shape``: features per frame the CNN gives the MLP."""
    crop_size: int | None = 84
    """With ``image_shape``: side of the crop the CNN sees (random in training, centre at test
    time; Diffusion Policy crops 84 of 96); ``None``: the whole image."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.hidden_dims = check_hidden(self, self.hidden_dims, self.dropout)
        if self.loss not in ("mse", "l1"):
            raise ValueError(f"MLPConfig.loss must be 'mse' or 'l1', got {self.loss!r}")
        self.encoder_channels = check_encoder(self, self.encoder_channels, self.image_features,
                                              self.crop_size, self.image_shape)


class MLPPolicy(TorchChunkingPolicy):
    """``[B, c·obs_dim]`` -> MLP -> ``[B, l, action_dim]``, all in normalized units; image
    observations are encoded per frame first (see the module docstring)."""

    arch = "mlp"
    config_class = MLPConfig
    supports_images = True

    def __init__(self, config: MLPConfig, obs_normalizer: MinMaxNormalizer,
                 action_normalizer: MinMaxNormalizer,
                 offset_normalizer: MinMaxNormalizer | None = None) -> None:
        super().__init__(config, obs_normalizer, action_normalizer, offset_normalizer)
        self.layout = config.image_layout
        if self.layout is None:
            self.encoder: ImageEncoder | None = None
            in_dim = config.obs_dim
        else:
            self.encoder = ImageEncoder(self.layout.image_shape, config.encoder_channels,
                                        config.image_features, config.crop_size)
            in_dim = config.image_features + self.layout.state_dim
        self.net = build_mlp(config.obs_horizon * in_dim, config.hidden_dims,
                             config.horizon * config.action_dim, config.dropout)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalized ``[B, c, *obs_shape]`` -> the MLP's input ``[B, F]``: the flattened
        history, or each frame's image features followed by the frames' states."""
        if self.encoder is None:
            return obs.flatten(1)
        images, state = self.layout.split(obs)
        return torch.cat([image_features(self.encoder, images), state.flatten(1)], dim=1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.net(self.features(obs))
        return out.view(obs.shape[0], self.horizon, self.action_dim)

    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"loss": regression_loss(self(obs), actions, self.config.loss)}

    def sample(self, obs: torch.Tensor) -> torch.Tensor:
        return self(obs)

    @property
    def encode(self) -> Callable[[Any], np.ndarray]:
        """``encode(obs_history [B, c, *obs_shape]) -> [B, F]`` numpy: the MLP's input (the
        image features of each frame at the centre crop, then the normalized states), which TAS
        gives its selector instead of the raw images. Only image MLPs have it: TAS observes a
        low-dim base's raw observations (``hasattr(policy, "encode")`` is False for those)."""
        if self.encoder is None:
            raise AttributeError("encode: only MLPs with image observations (image_shape) "
                                 "encode their inputs")
        return lambda obs_history: self.run_frozen(self.features, obs_history)
