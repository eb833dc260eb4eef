"""VQ-BeT base (Lee et al. 2024): residual VQ over action chunks, a code prior and an offset head.

Training has two phases inside the one BC loop, switched by a step counter that is part of the
checkpoint (so resuming lands in the right phase):

1. ``vq_steps`` steps: a residual VQ-VAE learns to encode each action chunk into one code per
   layer (``n_codebooks`` layers of ``codebook_size`` codes; straight-through gradients, codebook
   and commitment losses, codebooks initialized from the first batch's encodings).
2. then, with the VQ-VAE frozen: from the stacked observations an MLP predicts the codes layer by
   layer (each layer conditioned on the codes before it, cross-entropy with teacher forcing) and a
   continuous offset added to the decoded chunk (L1).

At test time codes are sampled from the predicted distributions (``is_stochastic``), decoded and
offset; ``sample_codes=False`` takes the most likely code of each layer instead (a deterministic
base, with the same weights). The paper's VQ-BeT uses l = 8; the original conditions with a
GPT, here an MLP does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from tas_sb3.chunking.base import MinMaxNormalizer
from tas_sb3.chunking.nets import build_mlp, check_hidden
from tas_sb3.chunking.policy import ChunkingConfig, TorchChunkingPolicy

__all__ = ["VQBeTConfig", "VQBeTPolicy"]


@dataclass
class VQBeTConfig(ChunkingConfig):
    """Residual-VQ behaviour transformer, with MLPs (the TAS paper's VQ-BeT base: l = 8)."""

    horizon: int = 8
    """l: actions per chunk (VQ-BeT's setting in the TAS paper)."""
    hidden_dims: tuple[int, ...] = (512, 512, 512)
    """Widths of the observation trunk of the code prior."""
    vq_hidden_dims: tuple[int, ...] = (256, 256)
    """Widths of the VQ-VAE encoder and decoder."""
    latent_dim: int = 64
    """Size of a code vector."""
    codebook_size: int = 16
    """Codes per residual layer."""
    n_codebooks: int = 2
    """Residual VQ layers."""
    commitment: float = 0.25
    """Weight of the commitment loss."""
    vq_steps: int = 5_000
    """Steps of phase 1 (VQ-VAE); the rest of training fits the prior and the offset head."""
    offset_weight: float = 10.0
    """Weight of the offset (L1) loss against the code cross-entropies."""
    dropout: float = 0.1
    """Dropout in the prior trunk."""
    sample_codes: bool = True
    """Sample each layer's code from the prior (VQ-BeT); false: take the most likely one."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.hidden_dims = check_hidden(self, self.hidden_dims, self.dropout)
        self.vq_hidden_dims = check_hidden(self, self.vq_hidden_dims, 0.0)
        for name in ("latent_dim", "codebook_size", "n_codebooks", "vq_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"VQBeTConfig.{name} must be a positive int, got {value!r}")
        if not (self.commitment >= 0 and self.offset_weight >= 0):
            raise ValueError("VQBeTConfig.commitment and offset_weight must be >= 0")


class VQBeTPolicy(TorchChunkingPolicy):
    """Residual VQ-VAE over chunks + autoregressive code prior + offset head, all MLPs."""

    arch = "vqbet"
    config_class = VQBeTConfig

    def __init__(self, config: VQBeTConfig, obs_normalizer: MinMaxNormalizer,
                 action_normalizer: MinMaxNormalizer,
                 offset_normalizer: MinMaxNormalizer | None = None) -> None:
        super().__init__(config, obs_normalizer, action_normalizer, offset_normalizer)
        chunk = config.horizon * config.action_dim
        k, g, d = config.codebook_size, config.n_codebooks, config.latent_dim
        self.vq_encoder = build_mlp(chunk, config.vq_hidden_dims, d)
        self.vq_decoder = build_mlp(d, config.vq_hidden_dims, chunk)
        self.codebooks = nn.Parameter(torch.zeros(g, k, d))
        trunk_out = config.hidden_dims[-1]
        self.trunk = build_mlp(self.feature_dim, config.hidden_dims[:-1],
                               trunk_out, config.dropout)
        # Layer i's code head sees the trunk features and the one-hot codes of layers < i.
        self.code_heads = nn.ModuleList(nn.Linear(trunk_out + i * k, k) for i in range(g))
        self.offset_head = build_mlp(trunk_out + g * k, (trunk_out,), chunk)
        self.register_buffer("train_step", torch.zeros((), dtype=torch.long))

    @property
    def is_stochastic(self) -> bool:
        return self.config.sample_codes

    def _quantize(self, latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Residual VQ: (codes [B, G], quantized [B, D] (straight-through), codebook loss)."""
        residual, quantized, loss = latent, torch.zeros_like(latent), latent.new_zeros(())
        codes = []
        for book in self.codebooks:
            index = torch.cdist(residual, book).argmin(dim=1)
            q = book[index]
            loss = loss + F.mse_loss(q, residual.detach()) + self.config.commitment * F.mse_loss(
                residual, q.detach())
            quantized = quantized + q
            residual = residual - q.detach()
            codes.append(index)
        return torch.stack(codes, dim=1), latent + (quantized - latent).detach(), loss

    def _init_codebooks(self, latent: torch.Tensor) -> None:
        # Codes drawn from the data's encodings (residuals for deeper layers) never start dead.
        with torch.no_grad():
            residual = latent.detach()
            for book in self.codebooks:
                pick = torch.randint(0, len(residual), (book.shape[0],))
                book.copy_(residual[pick])
                residual = residual - book[torch.cdist(residual, book).argmin(dim=1)]

    def _decode(self, codes: torch.Tensor) -> torch.Tensor:
        quantized = sum(book[codes[:, i]] for i, book in enumerate(self.codebooks))
        return self.vq_decoder(quantized)

    def _one_hot(self, codes: torch.Tensor) -> torch.Tensor:
        return F.one_hot(codes, self.config.codebook_size).float().flatten(1)

    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        chunk = actions.flatten(1)
        step = int(self.train_step)
        if self.training:
            self.train_step += 1
        if step < self.config.vq_steps:
            latent = self.vq_encoder(chunk)
            if step == 0 and self.training:
                self._init_codebooks(latent)
            _, quantized, vq_loss = self._quantize(latent)
            recon = F.l1_loss(self.vq_decoder(quantized), chunk)
            return {"loss": recon + vq_loss, "vq_recon": recon}
        with torch.no_grad():
            codes, _, _ = self._quantize(self.vq_encoder(chunk))
            decoded = self._decode(codes)
        features = self.trunk(self.features(obs))
        code_loss = features.new_zeros(())
        for i, head in enumerate(self.code_heads):
            logits = head(torch.cat([features, self._one_hot(codes[:, :i])], dim=1))
            code_loss = code_loss + F.cross_entropy(logits, codes[:, i])
        offset = self.offset_head(torch.cat([features, self._one_hot(codes)], dim=1))
        offset_loss = F.l1_loss(decoded + offset, chunk)
        return {"loss": code_loss + self.config.offset_weight * offset_loss,
                "code_ce": code_loss, "offset_l1": offset_loss}

    def sample(self, obs: torch.Tensor) -> torch.Tensor:
        features = self.trunk(self.features(obs))
        codes = torch.zeros(len(obs), 0, dtype=torch.long)
        for head in self.code_heads:
            logits = head(torch.cat([features, self._one_hot(codes)], dim=1))
            code = (torch.multinomial(logits.softmax(dim=1), 1) if self.config.sample_codes
                    else logits.argmax(dim=1, keepdim=True))
            codes = torch.cat([codes, code], dim=1)
        offset = self.offset_head(torch.cat([features, self._one_hot(codes)], dim=1))
        return (self._decode(codes) + offset).view(len(obs), self.horizon, self.action_dim)
