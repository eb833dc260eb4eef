"""Bidirectional Decoding (BID, Liu et al. 2025): sample many chunks, keep the one that agrees
with the previous decision (backward coherence) and looks like the strong policy rather than a
weak one (forward contrast)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tas_sb3.chunking.base import ChunkingPolicy, sample_chunks
from tas_sb3.executors.vanilla import OpenLoopExecutor

__all__ = ["BIDExecutor", "BIDScores", "bid_scores"]


@dataclass(frozen=True)
class BIDScores:
    """The terms of one batch of BID decisions (kept strong samples only, ``[B, K]``).

    :param choice: index into the N strong samples of the chosen chunk, ``[B]``
    :param kept: indices of the K kept strong samples, ``[B, K]``
    :param coherence: backward coherence of the kept samples (0 without a previous decision)
    :param positive: mean distance to the K/2 nearest other kept strong samples
    :param negative: mean distance to the K/2 nearest kept weak samples
    """

    choice: np.ndarray
    kept: np.ndarray
    coherence: np.ndarray
    positive: np.ndarray
    negative: np.ndarray

    @property
    def score(self) -> np.ndarray:
        """``coherence + positive − negative``; BID picks its argmin."""
        return self.coherence + self.positive - self.negative


def chunk_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean over the steps of the per-step Euclidean distance of chunks ``[..., l, A]``."""
    return np.linalg.norm(a - b, axis=-1).mean(axis=-1)


def bid_scores(strong: np.ndarray, weak: np.ndarray, prior: np.ndarray | None,
               prior_valid: np.ndarray, decay: float = 0.5,
               n_keep: int | None = None) -> BIDScores:
    """Score ``strong [B, N, l, A]`` samples against ``weak [B, N, l, A]`` ones.

    :param prior: the unexecuted remainder of the previous decision, ``[B, h, A]`` (``h < l``
        steps, aligned with the samples' first ``h``), or None when ``h = 0``
    :param prior_valid: ``[B]``; false where an env has no previous decision (coherence 0)
    :param decay: β of the coherence weights ``w_i ∝ β^i`` (normalized to sum to 1)
    :param n_keep: K samples kept of each policy by coherence (default ``N // 3``)
    """
    batch, n = strong.shape[:2]
    if weak.shape != strong.shape:
        raise ValueError(f"strong and weak samples differ in shape: {strong.shape} vs "
                         f"{weak.shape}")
    k = n_keep if n_keep is not None else max(2, n // 3)
    if not 2 <= k <= n:
        raise ValueError(f"n_keep must lie in [2, n_samples={n}], got {k}")

    def coherence(samples: np.ndarray) -> np.ndarray:
        if prior is None or prior.shape[1] == 0:
            return np.zeros((batch, n))
        h = prior.shape[1]
        w = decay ** np.arange(h)
        w = w / w.sum()
        dist = np.linalg.norm(samples[:, :, :h] - prior[:, None], axis=-1)  # [B, N, h]
        return np.where(np.asarray(prior_valid)[:, None], dist @ w, 0.0)

    rows = np.arange(batch)[:, None]
    # A stable sort keeps the first K samples when every coherence is 0 (no prior).
    strong_coh, weak_coh = coherence(strong), coherence(weak)
    kept = np.argsort(strong_coh, axis=1, kind="stable")[:, :k]
    kept_weak = np.argsort(weak_coh, axis=1, kind="stable")[:, :k]
    s, w = strong[rows, kept], weak[rows, kept_weak]  # [B, K, l, A]

    half = max(1, k // 2)
    d_ss = chunk_distance(s[:, :, None], s[:, None, :])  # [B, K, K]
    d_ss[:, np.arange(k), np.arange(k)] = np.inf  # not its own neighbour
    d_sw = chunk_distance(s[:, :, None], w[:, None, :])
    positive = np.sort(d_ss, axis=2)[:, :, :half].mean(axis=2)
    negative = np.sort(d_sw, axis=2)[:, :, :half].mean(axis=2)
    coh = strong_coh[rows, kept]
    best = np.argmin(coh + positive - negative, axis=1)
    return BIDScores(kept[np.arange(batch), best], kept, coh, positive, negative)


class BIDExecutor(OpenLoopExecutor):
    """Bidirectional Decoding over a strong and a weak checkpoint of the same stochastic base.

    Each decision samples ``n_samples`` chunks from both policies for every env that replans
    (one batched call per policy), scores them with :func:`bid_scores` in the base's normalized
    action units, and executes the chosen chunk's first ``n_action_steps`` actions: BID-O with
    8 (decide every 8 steps), BID-C with 1 (decide every step).

    :param policy: the strong (final) policy; must be stochastic
    :param weak_policy: an early checkpoint of the same training run
    :param n_action_steps: actions executed per decision (8: BID-O, 1: BID-C)
    :param n_samples: N samples per policy and decision (the paper: 20)
    :param decay: β of the backward-coherence weights (0.5 as BID's PushT scripts)
    :param n_keep: K kept by coherence (default ``N // 3``)
    """

    name = "bid"

    def __init__(self, policy: ChunkingPolicy, weak_policy: ChunkingPolicy,
                 n_action_steps: int = 8, n_samples: int = 20, decay: float = 0.5,
                 n_keep: int | None = None) -> None:
        for role, p in (("policy", policy), ("weak_policy", weak_policy)):
            if not getattr(p, "is_stochastic", False):
                raise ValueError(f"BID samples many chunks per decision: its {role} must be "
                                 f"stochastic, but {type(p).__name__} is deterministic (the "
                                 "paper omits BID for deterministic bases such as the MLP)")
        super().__init__(policy, n_action_steps)
        for attr in ("obs_horizon", "horizon", "action_dim"):
            if getattr(policy, attr) != getattr(weak_policy, attr):
                raise ValueError(f"weak_policy.{attr} = {getattr(weak_policy, attr)} differs "
                                 f"from policy.{attr} = {getattr(policy, attr)}: the weak "
                                 "policy must be a checkpoint of the same model")
        if n_samples < 2:
            raise ValueError(f"n_samples must be >= 2, got {n_samples}")
        if not 0 < decay <= 1:
            raise ValueError(f"decay must lie in (0, 1], got {decay}")
        self.weak_policy = weak_policy
        self.n_samples, self.decay, self.n_keep = n_samples, decay, n_keep
        self.has_prior = np.zeros(0, dtype=bool)
        self.normalizer = getattr(policy, "action_normalizer", None)
        self.name = "bid-o" if n_action_steps > 1 else "bid-c"

    def reset(self, n_envs: int) -> None:
        super().reset(n_envs)
        self.has_prior = np.zeros(n_envs, dtype=bool)

    def _normalized(self, x: np.ndarray) -> np.ndarray:
        return x if self.normalizer is None else self.normalizer.normalize(x)

    def plan(self, histories: np.ndarray, envs: np.ndarray, start: np.ndarray) -> np.ndarray:
        strong = sample_chunks(self.policy, histories, self.n_samples)
        weak = sample_chunks(self.weak_policy, histories, self.n_samples)
        executed = self.position[envs]
        h = self.policy.horizon - self.n_action_steps
        prior = None
        if h > 0:
            # The previous decision's unexecuted actions, aligned with the new samples' first h.
            steps = np.minimum(executed[:, None] + np.arange(h), self.policy.horizon - 1)
            prior = self._normalized(self.chunks[envs[:, None], steps])
        valid = self.has_prior[envs] & ~start
        scores = bid_scores(self._normalized(strong), self._normalized(weak), prior, valid,
                            self.decay, self.n_keep)
        self.has_prior[envs] = True
        return strong[np.arange(len(envs)), scores.choice]
