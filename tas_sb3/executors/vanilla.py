"""The two vanilla ways of running a chunking policy (the TAS paper's Vanilla-O and Vanilla-C)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tas_sb3.chunking.base import ChunkingPolicy
from tas_sb3.executors.base import Executor

__all__ = ["ClosedLoopExecutor", "OpenLoopExecutor"]


class OpenLoopExecutor(Executor):
    """Executes the first ``n_action_steps`` actions of each chunk, then predicts a new one.

    :param policy: the frozen chunking policy.
    :param n_action_steps: actions executed per chunk (Vanilla-O: 8); at most ``policy.horizon``.
    """

    name = "open-loop"

    def __init__(self, policy: ChunkingPolicy, n_action_steps: int = 8) -> None:
        super().__init__(policy)
        if not 1 <= n_action_steps <= policy.horizon:
            raise ValueError(f"n_action_steps must be in [1, horizon={policy.horizon}], "
                             f"got {n_action_steps}")
        self.n_action_steps = n_action_steps
        self.chunks = np.zeros((0, policy.horizon, policy.action_dim), dtype=np.float32)
        self.position = np.zeros(0, dtype=np.int64)

    def reset(self, n_envs: int) -> None:
        super().reset(n_envs)
        self.chunks = np.zeros((n_envs, self.policy.horizon, self.policy.action_dim),
                               dtype=np.float32)
        # Every env needs a chunk at its first step.
        self.position = np.full(n_envs, self.n_action_steps, dtype=np.int64)

    def plan(self, histories: np.ndarray, envs: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The chunks ``envs`` execute next, given their histories (``start``: a new episode).

        ``self.chunks[envs]`` and ``self.position[envs]`` still hold the previous decision and
        how many of its actions were executed; decoders such as BID read them.
        """
        return self.predict_chunks(histories)

    def act(self, obs: Any, episode_start: Any) -> np.ndarray:
        obs, start = self._check_batch(obs, episode_start)
        histories = self.history.push(obs, start)
        replan = start | (self.position >= self.n_action_steps)
        if replan.any():
            envs = np.flatnonzero(replan)
            self.chunks[envs] = self.plan(histories[envs], envs, start[envs])
            self.position[envs] = 0
        actions = self.chunks[np.arange(self.n_envs), self.position]
        self.position += 1
        return actions


class ClosedLoopExecutor(OpenLoopExecutor):
    """Executes the first action of each chunk and replans every step (Vanilla-C)."""

    name = "closed-loop"

    def __init__(self, policy: ChunkingPolicy) -> None:
        super().__init__(policy, n_action_steps=1)
