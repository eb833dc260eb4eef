"""The candidate cache: the last k action chunks of every env and the TAS candidate set.

At step ``t`` of an episode, candidate ``i`` is the action predicted ``i`` steps ago for step
``t``: position ``i`` of the chunk made at ``t - i`` (paper §IV-A),
``A_t = {a_t^0, a_{t-1}^1, …, a_{t-k+1}^{k-1}}``. Early in an episode fewer than ``k`` chunks
exist; the missing candidates are masked, never invented.

One :class:`CandidateCache` serves a batch of envs: the single-env wrapper is a batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NEWER", "NO_PATTERN", "OLDER", "PATTERN_NAMES", "SAME", "CandidateCache", "Selection",
           "SyncCandidateCache"]

SAME, NEWER, OLDER = 0, 1, 2
NO_PATTERN = -1
"""Pattern of an episode's first selection, which has no previous one."""
PATTERN_NAMES = {SAME: "SAME", NEWER: "NEWER", OLDER: "OLDER", NO_PATTERN: "NONE"}


@dataclass(frozen=True)
class Selection:
    """What :meth:`CandidateCache.select` did, one row per env.

    :param index: executed candidate index (a masked request clamped to the oldest valid one)
    :param action: the executed action, ``[n_envs, action_dim]``
    :param pattern: ``SAME``/``NEWER``/``OLDER`` relative to the previous selection,
        ``NO_PATTERN`` on an episode's first step
    :param successor: ``succ(a*_{t-1})``, the action after the previous selection in its chunk
        (zeros where ``has_successor`` is false)
    :param has_successor: false on an episode's first step, and when the previous selection was
        the last action of its chunk (possible only with ``k == horizon``)
    """

    index: np.ndarray
    action: np.ndarray
    pattern: np.ndarray
    successor: np.ndarray
    has_successor: np.ndarray


class CandidateCache:
    """Ring buffer of the last ``k`` full chunks of ``n_envs`` envs, with per-env step counts.

    Per env and episode: :meth:`reset`, then :meth:`push` one chunk per step and :meth:`select`
    one candidate between pushes.

    :param n_envs: number of envs in the batch
    :param k: candidates per step (``k <= horizon``)
    :param horizon: actions per chunk ``l``
    :param action_dim: size of one action
    """

    def __init__(self, n_envs: int, k: int, horizon: int, action_dim: int) -> None:
        for name, value in (("n_envs", n_envs), ("k", k), ("horizon", horizon),
                            ("action_dim", action_dim)):
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if k > horizon:
            raise ValueError(f"k={k} candidates need chunks of at least k actions, "
                             f"but the horizon is {horizon}")
        self.n_envs, self.k, self.horizon, self.action_dim = n_envs, k, horizon, action_dim
        self._chunks = np.zeros((n_envs, k, horizon, action_dim), dtype=np.float32)
        self._count = np.zeros(n_envs, dtype=np.int64)
        # The chunk of the previous selection is copied out: with index k-1 it is the oldest
        # cached chunk, overwritten by the next push, yet its successor is still needed.
        self._prev_chunk = np.zeros((n_envs, horizon, action_dim), dtype=np.float32)
        self._prev_index = np.full(n_envs, -1, dtype=np.int64)
        self._ages = np.arange(k)

    def _envs(self, envs: np.ndarray | None) -> np.ndarray:
        return np.arange(self.n_envs) if envs is None else np.asarray(envs, dtype=np.int64)

    @property
    def step_counts(self) -> np.ndarray:
        """Chunks pushed since each env's last reset, ``[n_envs]``."""
        return self._count.copy()

    @property
    def prev_index(self) -> np.ndarray:
        """Index selected at the previous step of each env, -1 before its first selection."""
        return self._prev_index.copy()

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget the chunks and the previous selection of ``envs`` (default: all)."""
        envs = self._envs(envs)
        self._count[envs] = 0
        self._prev_index[envs] = -1

    def push(self, chunks: np.ndarray, envs: np.ndarray | None = None) -> None:
        """Add one chunk to each of ``envs`` (default: all): ``[len(envs), l, action_dim]``."""
        envs = self._envs(envs)
        chunks = np.asarray(chunks, dtype=np.float32)
        if chunks.shape != (len(envs), self.horizon, self.action_dim):
            raise ValueError(f"chunks of shape {chunks.shape}, expected "
                             f"{(len(envs), self.horizon, self.action_dim)}")
        self._chunks[envs, self._count[envs] % self.k] = chunks
        self._count[envs] += 1

    def mask(self, envs: np.ndarray | None = None) -> np.ndarray:
        """Validity, ``[len(envs), k]`` bool: candidate i exists once i+1 chunks do."""
        return self._ages < self._count[self._envs(envs), None]

    def candidates(self, envs: np.ndarray | None = None) -> np.ndarray:
        """The candidate sets ``A_t``, ``[len(envs), k, action_dim]``; masked ones are zero."""
        envs = self._envs(envs)
        slots = (self._count[envs, None] - 1 - self._ages) % self.k
        cands = self._chunks[envs[:, None], slots, self._ages]
        cands[~self.mask(envs)] = 0.0
        return cands

    def clamp(self, indices: np.ndarray) -> np.ndarray:
        """``indices`` with each masked one replaced by its env's oldest valid candidate."""
        indices = np.asarray(indices, dtype=np.int64).reshape(self.n_envs)
        if np.any(self._count == 0):
            raise RuntimeError("select() before the first push() of an episode")
        if np.any((indices < 0) | (indices >= self.k)):
            raise ValueError(f"candidate indices must lie in [0, {self.k}), got {indices}")
        return np.minimum(indices, self._oldest_valid())

    def _oldest_valid(self) -> np.ndarray:
        """Index of each env's oldest valid candidate."""
        return np.minimum(self._count, self.k) - 1

    def select(self, indices: np.ndarray) -> Selection:
        """Execute candidate ``indices[e]`` in every env ``e`` and remember it for the next step."""
        index = self.clamp(indices)
        rows = np.arange(self.n_envs)
        chunk = self._chunks[rows, (self._count - 1 - index) % self.k]
        action = chunk[rows, index]

        prev = self._prev_index
        has_prev = prev >= 0
        has_successor = has_prev & (prev + 1 < self.horizon)
        successor = self._prev_chunk[rows, np.minimum(prev + 1, self.horizon - 1)]
        successor[~has_successor] = 0.0
        # SAME continues the previous chunk (index j+1); after j = k-1 that chunk has left the
        # cache and every choice counts as SAME (paper §V-E).
        same = (index == prev + 1) | (prev == self.k - 1)
        pattern = np.where(same, SAME, np.where(index < prev + 1, NEWER, OLDER))
        pattern = np.where(has_prev, pattern, NO_PATTERN)

        self._prev_chunk[:] = chunk
        self._prev_index[:] = index
        return Selection(index, action, pattern, successor, has_successor)


class SyncCandidateCache(CandidateCache):
    """The synchronous-candidates ablation (paper §V-E): every ``k`` steps, ``k`` chunks
    predicted at once from the same observation; at block offset ``j`` the candidates are
    position ``j`` of each.

    Same interface as :class:`CandidateCache` (all candidates valid), plus :meth:`needs_block`
    and :meth:`tick`. The chunks of a block are exchangeable samples, so they are shown rotated
    by the offset — candidate ``i`` at offset ``j`` is chunk ``(i − j) mod k`` — which makes
    continuing the previous chunk candidate ``prev + 1``, as in TAS: the selector's SAME flag
    and the SAME/NEWER/OLDER codes keep their meaning (NEWER/OLDER here: another chunk of the
    block).
    """

    def __init__(self, n_envs: int, k: int, horizon: int, action_dim: int) -> None:
        super().__init__(n_envs, k, horizon, action_dim)
        self._prev_offset = np.zeros(n_envs, dtype=np.int64)

    def needs_block(self, envs: np.ndarray | None = None) -> np.ndarray:
        """Which of ``envs`` start a new block with their next :meth:`push`, ``[len(envs)]``."""
        return self._count[self._envs(envs)] % self.k == 0

    def push(self, chunks: np.ndarray, envs: np.ndarray | None = None) -> None:
        """A new block for each of ``envs``: ``[len(envs), k, l, action_dim]``."""
        envs = self._envs(envs)
        chunks = np.asarray(chunks, dtype=np.float32)
        if chunks.shape != (len(envs), self.k, self.horizon, self.action_dim):
            raise ValueError(f"blocks of shape {chunks.shape}, expected "
                             f"{(len(envs), self.k, self.horizon, self.action_dim)}")
        if not np.all(self.needs_block(envs)):
            raise RuntimeError("push() of a block before the current one is used up")
        self._chunks[envs] = chunks
        self._count[envs] += 1

    def tick(self, envs: np.ndarray | None = None) -> None:
        """Advance ``envs`` one step within their block."""
        envs = self._envs(envs)
        if np.any(self.needs_block(envs)):
            raise RuntimeError("tick() where a new block is due: push() one")
        self._count[envs] += 1

    def _oldest_valid(self) -> np.ndarray:
        return np.full(self.n_envs, self.k - 1)  # a block's candidates all exist

    def _offset(self, envs: np.ndarray) -> np.ndarray:
        return (self._count[envs] - 1) % self.k

    def mask(self, envs: np.ndarray | None = None) -> np.ndarray:
        envs = self._envs(envs)
        return np.broadcast_to(self._count[envs, None] > 0, (len(envs), self.k)).copy()

    def _chunk_of(self, envs: np.ndarray, indices: np.ndarray) -> np.ndarray:
        return (indices - self._offset(envs)[:, None] if indices.ndim == 2
                else indices - self._offset(envs)) % self.k

    def candidates(self, envs: np.ndarray | None = None) -> np.ndarray:
        envs = self._envs(envs)
        chunk = self._chunk_of(envs, np.broadcast_to(self._ages, (len(envs), self.k)))
        return self._chunks[envs[:, None], chunk, self._offset(envs)[:, None]].copy()

    def select(self, indices: np.ndarray) -> Selection:
        index = self.clamp(indices)
        rows = np.arange(self.n_envs)
        offset = self._offset(rows)
        chunk = self._chunks[rows, self._chunk_of(rows, index)]
        action = chunk[rows, offset]

        prev = self._prev_index
        has_prev = prev >= 0
        nxt = self._prev_offset + 1
        has_successor = has_prev & (nxt < self.horizon)
        successor = self._prev_chunk[rows, np.minimum(nxt, self.horizon - 1)]
        successor[~has_successor] = 0.0
        # A new block holds only newer chunks; within one, SAME continues the previous chunk.
        same = index == (prev + 1) % self.k
        pattern = np.where(same, SAME, np.where(index < prev + 1, NEWER, OLDER))
        pattern = np.where(offset == 0, NEWER, pattern)
        pattern = np.where(has_prev, pattern, NO_PATTERN)

        self._prev_chunk[:] = chunk
        self._prev_index[:] = index
        self._prev_offset[:] = offset
        return Selection(index, action, pattern, successor, has_successor)
