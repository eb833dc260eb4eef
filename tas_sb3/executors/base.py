"""The executor interface: how a chunking policy is turned into one action per env step.

An executor serves a batch of ``n_envs`` envs stepped in lockstep::

    executor.reset(n_envs)
    actions = executor.act(obs, episode_start)   # obs [n_envs, *obs_shape] -> [n_envs, A]

``episode_start[i]`` is true when ``obs[i]`` is the first observation of a new episode (as in
SB3's recurrent ``predict``): the executor then forgets env ``i``'s history and chunks. Calls to
the base policy are batched over the envs that need a new chunk. Subclasses implement ``act``
and, if they keep more state, extend ``reset``.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from tas_sb3.chunking.base import ChunkingPolicy, as_numpy, check_chunk, check_chunking_policy

__all__ = ["Executor", "ObsHistory"]


class ObsHistory:
    """Each env's last ``obs_horizon`` observations, oldest first.

    At an episode start the history is filled with copies of the first observation, matching the
    padding of the training windows.
    """

    def __init__(self, obs_horizon: int) -> None:
        self.obs_horizon = obs_horizon
        self.buffer: np.ndarray | None = None

    def reset(self) -> None:
        self.buffer = None

    def push(self, obs: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        """Append ``obs [n, *shape]``; returns the histories ``[n, obs_horizon, *shape]``."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.buffer is None:
            self.buffer = np.repeat(obs[:, None], self.obs_horizon, axis=1)
            return self.buffer.copy()
        self.buffer = np.concatenate([self.buffer[:, 1:], obs[:, None]], axis=1)
        start = np.asarray(episode_start, dtype=bool)
        self.buffer[start] = obs[start, None]
        return self.buffer.copy()


class Executor(abc.ABC):
    """Runs a frozen chunking policy on ``n_envs`` envs at once.

    :param policy: anything implementing :class:`~tas_sb3.chunking.ChunkingPolicy`.
    """

    name: str = "executor"

    def __init__(self, policy: ChunkingPolicy) -> None:
        check_chunking_policy(policy)
        self.policy = policy
        self.history = ObsHistory(policy.obs_horizon)
        self.n_envs = 0

    def reset(self, n_envs: int) -> None:
        """Forget everything and serve ``n_envs`` envs from now on."""
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.n_envs = n_envs
        self.history.reset()

    def predict_chunks(self, obs_history: np.ndarray) -> np.ndarray:
        """The policy's chunks for ``[B, c, *obs_shape]`` histories, validated."""
        chunk = self.policy.predict_chunk(obs_history)
        return check_chunk(chunk, len(obs_history), self.policy.horizon, self.policy.action_dim)

    def _check_batch(self, obs: Any, episode_start: Any) -> tuple[np.ndarray, np.ndarray]:
        obs = as_numpy(obs)
        start = np.asarray(episode_start, dtype=bool).reshape(-1)
        if self.n_envs == 0:
            raise RuntimeError(f"call {type(self).__name__}.reset(n_envs) before act()")
        if len(obs) != self.n_envs or len(start) != self.n_envs:
            raise ValueError(f"act() got {len(obs)} observations and {len(start)} episode_start "
                             f"flags; reset() was told n_envs={self.n_envs}")
        return obs, start

    def step_trace(self) -> dict[str, np.ndarray]:
        """Per-env values of the last :meth:`act` worth keeping per step (``[n_envs]`` each;
        e.g. TAS's selected index); the evaluation runner stores them in each episode's
        ``trace``. None by default."""
        return {}

    @abc.abstractmethod
    def act(self, obs: Any, episode_start: Any) -> np.ndarray:
        """``obs [n_envs, *obs_shape]``, ``episode_start [n_envs]`` -> actions ``[n_envs, A]``."""
