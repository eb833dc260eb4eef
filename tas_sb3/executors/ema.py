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
    # ACT's index i of a valid candidate = how many valid ones are older (larger age).
    older = np.cumsum(mask[:, ::-1], axis=1)[:, ::-1] - mask
    w = np.where(mask, np.exp(-m * older), 0.0)
    return w / w.sum(axis=1, keepdims=True)


class EMAExecutor(Executor):
    """Replans every step and executes the weighted mean of every action predicted for it.

    At step ``t`` the chunks of steps ``t − l + 1 … t`` each hold an action for ``t`` — the TAS
    candidate set with ``k = l``, built by the same :class:`~tas_sb3.tas.CandidateCache`.

    With ``replan_every = n > 1`` a chunk is predicted only every ``n`` steps and the ensemble
    runs over those (the overlapping parts of consecutive chunks); ACT's ensemble is ``n = 1``.
    With ``window = w < l`` only the chunks of the last ``w`` steps are averaged: with ``w = k``
    the ensemble averages exactly the candidates TAS selects among.

    :param policy: the frozen chunking policy
    :param m: ACT's ensemble coefficient (0.01 in ACT; 0 averages uniformly)
    :param replan_every: steps between predictions (1: every step, as ACT)
    :param window: how many of the latest steps' chunks are averaged (``None``: all ``l``, as
        ACT)
    """

    name = "ema"

    def __init__(self, policy: ChunkingPolicy, m: float = 0.01, replan_every: int = 1,
                 window: int | None = None) -> None:
        super().__init__(policy)
        if not np.isfinite(m):
            raise ValueError(f"m must be a finite number, got {m!r}")
        window = policy.horizon if window is None else window
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) \
                or not 1 <= window <= policy.horizon:
            raise ValueError(f"window must be an int in [1, horizon={policy.horizon}], "
                             f"got {window!r}")
        if not 1 <= replan_every <= window:
            raise ValueError(f"replan_every must lie in [1, window={window}] (the ensemble "
                             f"window, the horizon by default: it needs a prediction inside "
                             f"it), got {replan_every}")
        self.m = float(m)
        self.replan_every = replan_every
        self.window = window
        self.cache: CandidateCache | None = None
        self._step = np.zeros(0, dtype=np.int64)

    def reset(self, n_envs: int) -> None:
        super().reset(n_envs)
        self.cache = CandidateCache(n_envs, self.window, self.policy.horizon,
                                    self.policy.action_dim)
        self._step = np.zeros(n_envs, dtype=np.int64)

    def act(self, obs: Any, episode_start: Any) -> np.ndarray:
        obs, start = self._check_batch(obs, episode_start)
        assert self.cache is not None
        histories = self.history.push(obs, start)
        self.cache.reset(np.flatnonzero(start))
        self._step[start] = 0
        # Every env pushes a chunk each step so that cache age = steps since prediction; on
        # steps without a prediction the pushed chunk is a placeholder, masked out below.
        chunks = np.zeros((self.n_envs, self.policy.horizon, self.policy.action_dim),
                          dtype=np.float32)
        plan = self._step % self.replan_every == 0
        if plan.any():
            chunks[plan] = self.predict_chunks(histories[plan])
        self.cache.push(chunks)
        ages = np.arange(self.window)
        predicted = (self._step[:, None] - ages) % self.replan_every == 0
        self._step += 1
        weights = ensemble_weights(self.cache.mask() & predicted, self.m)
        return np.einsum("nk,nka->na", weights, self.cache.candidates()).astype(np.float32)
