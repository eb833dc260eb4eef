"""``TASWrapper``: a gymnasium env whose action is the choice of one cached candidate."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from tas_sb3.tas.engine import TASEngine
from tas_sb3.tas.policies import CandidateFrame

__all__ = ["TASWrapper"]


class TASWrapper(gym.Wrapper[dict[str, np.ndarray], np.int64, Any, Any]):
    """Temporal Action Selection over a frozen chunking policy (TAS paper, §IV).

    Every step the base policy predicts a chunk from the last ``c`` observations; the selector
    picks one of ``k`` candidates ``A_t = {a_t^0, a_{t-1}^1, …, a_{t-k+1}^{k-1}}`` (candidate
    ``i`` = the action predicted ``i`` steps ago for this step), which the env executes.

    Space changes:

    * action space: ``Box(A)`` -> ``Discrete(k)``
    * observation space: ``Box`` -> ``Dict`` with ``"obs"`` (the env observation, or the base's
      ``encode()`` features), ``"candidates"`` (``k × A``, in the base's normalized action
      units if it has an ``action_normalizer``, else env units; masked rows are zero),
      ``"mask"`` (``k``, 1 = valid) and, with ``prev_index=True``, ``"prev_index"`` (one-hot of
      the index executed at the previous step; zeros on an episode's first step)

    Reward: the task reward (or, with ``sparse_reward``, 1 on the first step of an episode where
    ``info["is_success"]`` is true) minus ``λ ‖a*_t − succ(a*_{t−1})‖²``, measured in normalized
    units; ``succ`` is the next action of the chunk the previous selection came from. ``info``
    gains ``tas_index`` (the index executed: a masked request is clamped to the oldest valid
    candidate), ``tas_pattern`` (``"SAME"``/``"NEWER"``/``"OLDER"``, ``"NONE"`` on an
    episode's first step), ``tas_coherence_penalty`` (the amount subtracted) and ``is_success``.

    Example::

        >>> from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy
        >>> env = ChunkPositionEnv()
        >>> env.action_space.shape, env.observation_space.shape
        ((2,), (2,))
        >>> tas = TASWrapper(env, StepStampChunkPolicy(horizon=10), k=4)
        >>> tas.action_space
        Discrete(4)
        >>> obs, info = tas.reset(seed=0)
        >>> sorted(obs), obs["candidates"].shape
        (['candidates', 'mask', 'obs', 'prev_index'], (4, 2))
        >>> obs["mask"]  # one chunk so far: only a_0^0 exists
        array([1., 0., 0., 0.], dtype=float32)

    :param env: env with a 1-D ``Box`` action space and a ``Box`` observation space
    :param base_policy: frozen chunking policy (:class:`tas_sb3.chunking.ChunkingPolicy`)
    :param k: number of candidates (``k <= base_policy.horizon``)
    :param coherence_coef: λ of the coherence penalty (paper §IV-B)
    :param sparse_reward: train on success only, as the paper does
    :param prev_index: add the ``"prev_index"`` key (what the selector executed last)
    :param synchronous: the synchronous-candidates ablation (``k`` chunks sampled from one
        observation every ``k`` steps) instead of TAS's multi-timestep cache
    :param obs_history: ``"obs"`` holds the base's last ``c`` observations, newest first,
        flattened (see :class:`~tas_sb3.tas.engine.TASEngine`)
    """

    def __init__(
        self,
        env: gym.Env,
        base_policy: Any,
        k: int = 8,
        coherence_coef: float = 0.0,
        sparse_reward: bool = False,
        prev_index: bool = True,
        synchronous: bool = False,
        obs_history: bool = False,
    ) -> None:
        super().__init__(env)
        self.engine = TASEngine(base_policy, 1, env.observation_space, env.action_space, k,
                                coherence_coef, sparse_reward, prev_index, synchronous,
                                obs_history)
        self.base_policy = base_policy
        self.k = self.engine.k
        self.action_space = gym.spaces.Discrete(self.k)
        self.observation_space = self.engine.observation_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return _first(self.engine.reset(np.asarray(obs)[None])), info

    def step(self, action: np.int64 | int
             ) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        env_action = self.engine.select(np.asarray(action).reshape(1))[0]
        obs, reward, terminated, truncated, info = self.env.step(env_action)
        info = dict(info)
        shaped = self.engine.reward(np.array([reward], dtype=np.float64), [info],
                                    np.array([terminated or truncated]))
        next_obs, _ = self.engine.step(np.asarray(obs)[None], {})
        return _first(next_obs), float(shaped[0]), terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """Valid candidates, ``[k]`` bool (sb3-contrib's ``MaskablePPO`` reads this)."""
        return self.engine.cache.mask()[0]

    def candidate_frame(self, reference_indices: Sequence[int] | None,
                        scale: float | Sequence[float]) -> CandidateFrame:
        """A selector input frame matching this wrapper's candidate units; see
        :meth:`CandidateFrame.for_base`."""
        return CandidateFrame.for_base(self.base_policy, reference_indices, scale)


def _first(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {key: value[0] for key, value in batch.items()}
