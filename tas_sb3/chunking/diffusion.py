"""Diffusion Policy base (Chi et al. 2023): a 1-D temporal conv UNet with FiLM conditioning.

Training is DDPM (epsilon prediction, squared-cosine schedule); sampling is deterministic DDIM
(eta = 0) over ``num_inference_steps`` steps from Gaussian noise, so the policy is stochastic
through its initial noise. Predicted clean samples are clipped to the normalized range [-1, 1].
The UNet follows Diffusion Policy's ``ConditionalUnet1D``: residual blocks of two
Conv1d-GroupNorm-Mish layers whose first output is modulated (scale and bias) by the diffusion
step embedding concatenated with the observation features (the flattened history, or the CNN
features of image frames and their states).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from tas_sb3.chunking.base import MinMaxNormalizer
from tas_sb3.chunking.policy import ChunkingConfig, TorchChunkingPolicy

__all__ = ["DiffusionConfig", "DiffusionPolicy", "squared_cosine_betas"]


@dataclass
class DiffusionConfig(ChunkingConfig):
    """A small Diffusion Policy (the paper's settings use l = 32; DP itself used 16)."""

    down_dims: tuple[int, ...] = (64, 128, 256)
    """Channels of the UNet levels (DP: 256, 512, 1024; smaller fits a CPU budget)."""
    kernel_size: int = 5
    """Temporal kernel of the convolutions."""
    n_groups: int = 8
    """GroupNorm groups."""
    step_embed_dim: int = 64
    """Size of the diffusion-step embedding."""
    num_train_timesteps: int = 100
    """DDPM steps during training."""
    num_inference_steps: int = 10
    """DDIM steps at test time (a divisor of ``num_train_timesteps``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.down_dims = tuple(self.down_dims)
        if not self.down_dims or any(not isinstance(d, int) or d < 1 or d % self.n_groups
                                     for d in self.down_dims):
            raise ValueError(f"DiffusionConfig.down_dims must be positive multiples of n_groups "
                             f"({self.n_groups}), got {self.down_dims!r}")
        for name in ("kernel_size", "n_groups", "step_embed_dim", "num_train_timesteps",
                     "num_inference_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DiffusionConfig.{name} must be a positive int, got {value!r}")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"DiffusionConfig.kernel_size must be odd, got {self.kernel_size}")
        if self.num_train_timesteps % self.num_inference_steps:
            raise ValueError(f"num_inference_steps ({self.num_inference_steps}) must divide "
                             f"num_train_timesteps ({self.num_train_timesteps})")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ValueError(f"horizon {self.horizon} must be divisible by "
                             f"2^(len(down_dims) - 1) = {2 ** (len(self.down_dims) - 1)}")


def squared_cosine_betas(n: int, max_beta: float = 0.999) -> torch.Tensor:
    """The squared-cosine (``squaredcos_cap_v2``) noise schedule of Nichol & Dhariwal."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    return torch.tensor([min(1 - alpha_bar((i + 1) / n) / alpha_bar(i / n), max_beta)
                         for i in range(n)], dtype=torch.float32)


class _SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000) * torch.arange(half, dtype=torch.float32) / (half - 1))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class _ConvBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int) -> None:
        super().__init__(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
                         nn.GroupNorm(groups, c_out), nn.Mish())


class _FiLMResBlock(nn.Module):
    """Two conv blocks; the first one's output is scaled and shifted by the condition."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.block0 = _ConvBlock(c_in, c_out, kernel, groups)
        self.block1 = _ConvBlock(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond)[:, :, None].chunk(2, dim=1)
        return self.block1(scale * self.block0(x) + bias) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Noise predictor ``eps(x_t [B, T, A], t [B], cond [B, C]) -> [B, T, A]``."""

    def __init__(self, action_dim: int, cond_dim: int, cfg: DiffusionConfig) -> None:
        super().__init__()
        k, g, e = cfg.kernel_size, cfg.n_groups, cfg.step_embed_dim
        self.step_encoder = nn.Sequential(_SinusoidalEmbedding(e), nn.Linear(e, 4 * e), nn.Mish(),
                                          nn.Linear(4 * e, e))
        cond_dim += e
        dims = (action_dim, *cfg.down_dims)
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(itertools.pairwise(dims)):
            last = i == len(cfg.down_dims) - 1
            self.down.append(nn.ModuleList([
                _FiLMResBlock(c_in, c_out, cond_dim, k, g),
                _FiLMResBlock(c_out, c_out, cond_dim, k, g),
                nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)]))
        mid = cfg.down_dims[-1]
        self.mid = nn.ModuleList([_FiLMResBlock(mid, mid, cond_dim, k, g) for _ in range(2)])
        # As in Diffusion Policy, every up level upsamples and the first level's skip goes unused.
        self.up = nn.ModuleList()
        for c_out, c_in in reversed(list(itertools.pairwise(dims[1:]))):
            self.up.append(nn.ModuleList([
                _FiLMResBlock(2 * c_in, c_out, cond_dim, k, g),
                _FiLMResBlock(c_out, c_out, cond_dim, k, g),
                nn.ConvTranspose1d(c_out, c_out, 4, stride=2, padding=1)]))
        first = cfg.down_dims[0]
        self.final = nn.Sequential(_ConvBlock(first, first, k, g), nn.Conv1d(first, action_dim, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        cond = torch.cat([self.step_encoder(t), cond], dim=-1)
        h = x.transpose(1, 2)
        skips = []
        for res0, res1, downsample in self.down:
            h = res1(res0(h, cond), cond)
            skips.append(h)
            h = downsample(h)
        for res in self.mid:
            h = res(h, cond)
        for res0, res1, upsample in self.up:
            h = res1(res0(torch.cat([h, skips.pop()], dim=1), cond), cond)
            h = upsample(h)
        return self.final(h).transpose(1, 2)


class DiffusionPolicy(TorchChunkingPolicy):
    """DDPM-trained, DDIM-sampled chunk generator conditioned on the stacked observations."""

    arch = "diffusion"
    config_class = DiffusionConfig

    def __init__(self, config: DiffusionConfig, obs_normalizer: MinMaxNormalizer,
                 action_normalizer: MinMaxNormalizer,
                 offset_normalizer: MinMaxNormalizer | None = None) -> None:
        super().__init__(config, obs_normalizer, action_normalizer, offset_normalizer)
        self.unet = ConditionalUnet1D(config.action_dim, self.feature_dim, config)
        # The schedule is derived from the config, so it is not part of the checkpoint.
        alphas_cumprod = torch.cumprod(1.0 - squared_cosine_betas(config.num_train_timesteps), 0)
        self.register_buffer("alphas_cumprod", alphas_cumprod, persistent=False)

    @property
    def is_stochastic(self) -> bool:
        return True

    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        t = torch.randint(0, self.config.num_train_timesteps, (len(actions),))
        noise = torch.randn_like(actions)
        ab = self.alphas_cumprod[t][:, None, None]
        noisy = ab.sqrt() * actions + (1 - ab).sqrt() * noise
        return {"loss": F.mse_loss(self.unet(noisy, t, self.features(obs)), noise)}

    def sample(self, obs: torch.Tensor) -> torch.Tensor:
        cond = self.features(obs)
        x = torch.randn(len(obs), self.horizon, self.action_dim)
        ratio = self.config.num_train_timesteps // self.config.num_inference_steps
        for t in reversed(range(0, self.config.num_train_timesteps, ratio)):
            ab = self.alphas_cumprod[t]
            ab_prev = self.alphas_cumprod[t - ratio] if t >= ratio else torch.tensor(1.0)
            eps = self.unet(x, torch.full((len(obs),), t), cond)
            x0 = ((x - (1 - ab).sqrt() * eps) / ab.sqrt()).clamp(-1.0, 1.0)
            eps = (x - ab.sqrt() * x0) / (1 - ab).sqrt()
            x = ab_prev.sqrt() * x0 + (1 - ab_prev).sqrt() * eps
        return x
