"""A toy env and a scripted chunking policy for testing and demonstrating TAS.

:class:`StepStampChunkPolicy` writes into each chunk the step it was made at: position ``p`` of
the chunk made at step ``t`` is ``[t, p]``. Under TAS, candidate ``i`` at step ``t`` is then
``[t − i, i]``, so every candidate says where it came from, and :class:`ChunkPositionEnv`,
which rewards one chunk position, rewards exactly one candidate index.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from tas_sb3.chunking.base import MinMaxNormalizer, as_numpy

__all__ = ["ChunkPositionEnv", "StepStampChunkPolicy"]


class ChunkPositionEnv(gym.Env[np.ndarray, np.ndarray]):
    """Rewards actions whose second coordinate is one chunk position.

    * observation ``[t, u]``: ``t`` the step of the episode, ``u ~ U(0, 1)`` drawn at reset
    * action ``Box([0, 0], [max_steps, max_position])``: ``[step stamp, chunk position]``
    * reward 1 when ``round(action[1]) == target_position``, else 0
    * ``info["is_success"]`` once ``success_hits`` steps were rewarded in the episode
    * the episode terminates after a length drawn at reset from ``[min_steps, max_steps]``

    :param target_position: the rewarded chunk position
    :param min_steps: shortest episode
    :param max_steps: longest episode
    :param success_hits: rewarded steps that make an episode a success
    :param max_position: largest chunk position the action space admits
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, target_position: int = 3, min_steps: int = 10, max_steps: int = 20,
                 success_hits: int = 3, max_position: int = 63) -> None:
        if not 1 <= min_steps <= max_steps:
            raise ValueError(f"need 1 <= min_steps <= max_steps, got {min_steps}, {max_steps}")
        self.target_position = target_position
        self.min_steps, self.max_steps = min_steps, max_steps
        self.success_hits = success_hits
        self.observation_space = gym.spaces.Box(np.zeros(2, np.float32),
                                                np.array([max_steps, 1], np.float32))
        self.action_space = gym.spaces.Box(np.zeros(2, np.float32),
                                           np.array([max_steps, max_position], np.float32))
        self._t = 0
        self._length = max_steps
        self._hits = 0
        self._u = 0.0

    def _obs(self) -> np.ndarray:
        return np.array([self._t, self._u], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t, self._hits = 0, 0
        self._length = int(self.np_random.integers(self.min_steps, self.max_steps + 1))
        self._u = float(self.np_random.random())
        return self._obs(), {"is_success": False}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        hit = round(float(np.asarray(action)[1])) == self.target_position
        self._hits += hit
        self._t += 1
        info = {"is_success": self._hits >= self.success_hits}
        return self._obs(), float(hit), self._t >= self._length, False, info


class StepStampChunkPolicy:
    """Deterministic chunking policy: the chunk made at step ``t`` (``obs[0]`` of the newest
    observation) holds ``[t, p]`` at position ``p``.

    :param horizon: actions per chunk ``l``
    :param obs_horizon: observations per prediction ``c`` (only the newest is read)
    :param action_normalizer: optional normalization statistics, as a trained base carries
    """

    action_dim = 2
    is_stochastic = False

    def __init__(self, horizon: int = 10, obs_horizon: int = 2,
                 action_normalizer: MinMaxNormalizer | None = None) -> None:
        self.horizon = horizon
        self.obs_horizon = obs_horizon
        self.action_normalizer = action_normalizer

    def predict_chunk(self, obs_history: Any) -> np.ndarray:
        obs_history = as_numpy(obs_history)
        chunk = np.empty((len(obs_history), self.horizon, 2), dtype=np.float32)
        chunk[:, :, 0] = obs_history[:, -1, :1]
        chunk[:, :, 1] = np.arange(self.horizon)
        return chunk
