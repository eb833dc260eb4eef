"""CVAE base (ACT's CVAE and chunking, with MLPs as encoder and decoder, as in the TAS paper).

Training encodes (observations, chunk) into a Gaussian posterior over a latent ``z`` and decodes
(observations, z) back into the chunk; loss = reconstruction + ``kl_weight`` · KL(q ‖ prior).
The prior is ACT's N(0, I), or with ``prior="learned"`` a Gaussian p(z | obs) predicted from
the observations (the conditional prior of Sohn et al.'s CVAE): the KL then charges ``z`` only
for what the observations do not already say about the chunk — which mode of a multimodal
demonstration it follows — so the latent need not collapse, and test-time samples come from
where the posteriors actually lie. At test time ``z`` is drawn from the prior, so two calls on
one input may differ (``is_stochastic``) — which Bidirectional Decoding needs;
``sample_prior=False`` uses the prior's mean (``z = 0`` for N(0, I), as ACT does).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from tas_sb3.chunking.base import MinMaxNormalizer
from tas_sb3.chunking.nets import build_mlp, check_hidden, regression_loss
from tas_sb3.chunking.policy import ChunkingConfig, TorchChunkingPolicy

__all__ = ["CVAEConfig", "CVAEPolicy"]


@dataclass
class CVAEConfig(ChunkingConfig):
    """ACT-style CVAE with MLP encoder and decoder (the TAS paper's CVAE base: l = 32)."""

    hidden_dims: tuple[int, ...] = (512, 512, 512)
    """Widths of the hidden layers of both encoder and decoder."""
    latent_dim: int = 32
    """Size of the latent ``z``."""
    kl_weight: float = 10.0
    """Weight of the KL term (ACT: 10 with an L1 reconstruction)."""
    dropout: float = 0.1
    """Dropout after each hidden layer."""
    loss: str = "l1"
    """Reconstruction loss on normalized actions: ``"l1"`` (ACT) or ``"mse"``."""
    sample_prior: bool = True
    """Draw ``z`` from the prior at test time (stochastic); ``False``: its mean (deterministic)."""
    prior: str = "standard"
    """``"standard"``: N(0, I), as ACT; ``"learned"``: p(z | obs), an MLP of ``hidden_dims``."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.hidden_dims = check_hidden(self, self.hidden_dims, self.dropout)
        if isinstance(self.latent_dim, bool) or not isinstance(self.latent_dim, int) \
                or self.latent_dim < 1:
            raise ValueError(f"CVAEConfig.latent_dim must be a positive int, "
                             f"got {self.latent_dim!r}")
        if not self.kl_weight >= 0:
            raise ValueError(f"CVAEConfig.kl_weight must be >= 0, got {self.kl_weight!r}")
        if self.loss not in ("mse", "l1"):
            raise ValueError(f"CVAEConfig.loss must be 'mse' or 'l1', got {self.loss!r}")
        if self.prior not in ("standard", "learned"):
            raise ValueError(f"CVAEConfig.prior must be 'standard' or 'learned', "
                             f"got {self.prior!r}")


class CVAEPolicy(TorchChunkingPolicy):
    """Encoder q(z | obs, chunk), decoder p(chunk | obs, z), prior N(0, I) or p(z | obs)."""

    arch = "cvae"
    config_class = CVAEConfig

    def __init__(self, config: CVAEConfig, obs_normalizer: MinMaxNormalizer,
                 action_normalizer: MinMaxNormalizer,
                 offset_normalizer: MinMaxNormalizer | None = None) -> None:
        super().__init__(config, obs_normalizer, action_normalizer, offset_normalizer)
        obs_in = self.feature_dim
        chunk = config.horizon * config.action_dim
        self.encoder = build_mlp(obs_in + chunk, config.hidden_dims, 2 * config.latent_dim,
                                 config.dropout)
        self.decoder = build_mlp(obs_in + config.latent_dim, config.hidden_dims, chunk,
                                 config.dropout)
        self.prior_net = (build_mlp(obs_in, config.hidden_dims, 2 * config.latent_dim,
                                    config.dropout) if config.prior == "learned" else None)

    @property
    def is_stochastic(self) -> bool:
        return self.config.sample_prior

    def decode(self, features: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The decoder on :meth:`features` of the observations and a latent."""
        out = self.decoder(torch.cat([features, z], dim=1))
        return out.view(features.shape[0], self.horizon, self.action_dim)

    def prior_stats(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance of the prior over ``z`` given :meth:`features`."""
        if self.prior_net is None:
            zeros = features.new_zeros(features.shape[0], self.config.latent_dim)
            return zeros, zeros
        mu, logvar = self.prior_net(features).chunk(2, dim=1)
        return mu, logvar

    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        features = self.features(obs)
        stats = self.encoder(torch.cat([features, actions.flatten(1)], dim=1))
        mu, logvar = stats.chunk(2, dim=1)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon = regression_loss(self.decode(features, z), actions, self.config.loss)
        if self.prior_net is None:  # KL(q || N(0, I)), ACT's (as computed before p(z | obs))
            kl = 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum(dim=1).mean()
        else:  # KL(N(mu, e^logvar) || N(mu_p, e^logvar_p))
            mu_p, logvar_p = self.prior_stats(features)
            kl = 0.5 * (logvar_p - logvar + (logvar.exp() + (mu - mu_p).pow(2))
                        / logvar_p.exp() - 1.0).sum(dim=1).mean()
        return {"loss": recon + self.config.kl_weight * kl, "recon": recon, "kl": kl}

    def mean_chunk(self, obs: torch.Tensor) -> torch.Tensor:
        """The decoder at the prior's mean (``z = 0`` for N(0, I))."""
        features = self.features(obs)
        return self.decode(features, self.prior_stats(features)[0])

    def sample(self, obs: torch.Tensor) -> torch.Tensor:
        features = self.features(obs)
        if self.prior_net is None:  # N(0, I): the draws exactly as before the learned prior
            z = torch.zeros(obs.shape[0], self.config.latent_dim)
            if self.config.sample_prior:
                z.normal_()
            return self.decode(features, z)
        mu, logvar = self.prior_stats(features)
        if self.config.sample_prior:
            mu = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        return self.decode(features, mu)
