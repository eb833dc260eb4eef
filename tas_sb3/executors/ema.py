"""ACT's temporal ensemble (the TAS paper's EMA baseline)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tas_sb3.chunking.base import ChunkingPolicy
from tas_sb3.executors.base import Executor
from tas_sb3.tas.cache import CandidateCache

__all__ = ["EMAExecutor", "ensemble_weights"]


def ensemble_weights(mask: np.ndarray, m: float) -> np.ndarray:
    """Normalized weights of the candidates ``mask [n, k]`` (index = age, 0 newest).

    ACT weighs the chunks predicted for the current step by ``exp(−m·i)`` with ``i = 0`` the
    **oldest** one, so a positive ``m`` favours old predictions; masked candidates get 0.
    """
    mask = np.asarray(mask, dtype=bool)
    n_valid = mask.sum(axis=1, keepdims=True)
    # Age a (0 newest) of n valid candidates is ACT's index i = n - 1 - a.
    i = n_valid - 1 - np.arange(mask.shape[1])
    w = np.where(mask, np.exp(-m * np.maximum(i, 0)), 0.0)
    return w / w.sum(axis=1, keepdims=True)


class EMAExecutor(Executor):
    """Replans every step and executes the weighted mean of every action predicted for it.

    At step ``t`` the chunks of steps ``t − l + 1 … t`` each hold an action for ``t`` — the TAS
    candidate set with ``k = l``, built by the same :class:`~tas_sb3.tas.CandidateCache`.

    :param policy: the frozen chunking policy
    :param m: ACT's ensemble coefficient (0.01 in ACT; 0 averages uniformly)
    """

    name = "ema"

    def __init__(self, policy: ChunkingPolicy, m: float = 0.01) -> None:
        super().__init__(policy)
        if not np.isfinite(m):
            raise ValueError(f"m must be a finite number, got {m!r}")
        self.m = float(m)
        self.cache: CandidateCache | None = None

    def reset(self, n_envs: int) -> None:
        super().reset(n_envs)
        self.cache = CandidateCache(n_envs, self.policy.horizon, self.policy.horizon,
                                    self.policy.action_dim)

    def act(self, obs: Any, episode_start: Any) -> np.ndarray:
        obs, start = self._check_batch(obs, episode_start)
        assert self.cache is not None
        histories = self.history.push(obs, start)
        self.cache.reset(np.flatnonzero(start))
        self.cache.push(self.predict_chunks(histories))
        weights = ensemble_weights(self.cache.mask(), self.m)
        return np.einsum("nk,nka->na", weights, self.cache.candidates()).astype(np.float32)
