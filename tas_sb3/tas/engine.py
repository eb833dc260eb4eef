"""One TAS step for a batch of envs, shared by :class:`TASWrapper` (a batch of one) and
:class:`TASVecEnvWrapper`: observation histories, one batched base-policy call, the candidate
cache, the selector's observation and the shaped reward.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from tas_sb3.chunking.base import (
    as_numpy,
    check_action_space,
    check_chunk,
    check_chunking_policy,
    sample_chunks,
)
from tas_sb3.tas.cache import PATTERN_NAMES, CandidateCache, Selection, SyncCandidateCache

__all__ = ["SuccessReward", "TASEngine"]


class SuccessReward:
    """The paper's sparse reward: 1 on the first step of an episode where ``info["is_success"]``
    is true, else 0 (or, with ``sparse=False``, the task reward unchanged).

    :param n_envs: batch size
    :param sparse: replace the task reward (False: pass it through, still reading success)
    """

    def __init__(self, n_envs: int, sparse: bool = True) -> None:
        self.sparse = sparse
        self._succeeded = np.zeros(n_envs, dtype=bool)

    def reset(self) -> None:
        self._succeeded[:] = False

    def __call__(self, task_reward: np.ndarray, infos: Sequence[dict[str, Any]],
                 dones: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rewards ``[n]`` (float64) and success flags ``[n]`` of one step."""
        success = np.array([bool(info.get("is_success", False)) for info in infos])
        if self.sparse:
            if any("is_success" not in info for info in infos):
                raise ValueError("sparse_reward=True needs an env that reports "
                                 "info['is_success'] at every step")
            task_reward = (success & ~self._succeeded).astype(np.float64)
        self._succeeded |= success
        self._succeeded[np.asarray(dones, dtype=bool)] = False
        return np.asarray(task_reward, dtype=np.float64), success


class TASEngine:
    """Candidates, observations and rewards of TAS for ``n_envs`` envs.

    :param base: frozen chunking policy (see :class:`tas_sb3.chunking.ChunkingPolicy`)
    :param n_envs: batch size
    :param observation_space: the env's observation space (a ``Box``)
    :param action_space: the env's action space (a 1-D ``Box``)
    :param k: candidates per step
    :param coherence_coef: λ of the coherence penalty ``λ ‖a*_t − succ(a*_{t−1})‖²``, measured in
        the base's normalized action units when it has an ``action_normalizer``
    :param sparse_reward: replace the task reward by 1 on the first step of an episode where
        ``info["is_success"]`` is true, else 0
    :param prev_index: add a ``"prev_index"`` key: one-hot of the index executed at the previous
        step (all zeros on an episode's first step)
    :param synchronous: the paper's synchronous-candidates ablation instead of TAS's cache: every
        ``k`` steps, ``k`` chunks sampled from the same observation (see
        :class:`~tas_sb3.tas.cache.SyncCandidateCache`)
    :param obs_history: ``"obs"`` holds the base's last ``c`` observations, newest first,
        flattened (``c × obs_dim``), rather than the current one: the selector then sees
        motion (PushT's keypoints hold positions only). Newest first keeps the first
        ``obs_dim`` entries the current observation, which a candidate frame's reference reads.
    """

    def __init__(
        self,
        base: Any,
        n_envs: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        k: int = 8,
        coherence_coef: float = 0.0,
        sparse_reward: bool = False,
        prev_index: bool = True,
        synchronous: bool = False,
        obs_history: bool = False,
    ) -> None:
        check_chunking_policy(base)
        check_action_space(base, action_space, "TAS selects among continuous actions")
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(f"the base policy reads a stack of array observations: the env's "
                            f"observation space must be a gymnasium.spaces.Box, got "
                            f"{observation_space} (flatten it, e.g. with "
                            "gymnasium.wrappers.FlattenObservation)")
        if not isinstance(k, (int, np.integer)) or not 1 <= k <= base.horizon:
            raise ValueError(f"k must be an int in [1, horizon={base.horizon}] (candidate i comes "
                             f"from position i of a chunk), got {k!r}")
        if not coherence_coef >= 0:
            raise ValueError(f"coherence_coef must be >= 0, got {coherence_coef!r}")

        self.base = base
        self.n_envs, self.k = n_envs, int(k)
        self.coherence_coef = float(coherence_coef)
        self.sparse_reward = sparse_reward
        self.prev_index = prev_index
        self.normalizer = getattr(base, "action_normalizer", None)
        self._encode = getattr(base, "encode", None)
        self._predict_and_encode = (getattr(base, "predict_chunk_and_encode", None)
                                    if self._encode is not None and not synchronous else None)
        self.synchronous = synchronous
        if obs_history and self._encode is not None:
            raise ValueError("obs_history stacks raw observations; this base has encode(), "
                             "and the selector observes its features instead")
        self.obs_history = obs_history
        cache_class = SyncCandidateCache if synchronous else CandidateCache
        self.cache = cache_class(n_envs, self.k, base.horizon, base.action_dim)
        self._history = np.zeros((n_envs, base.obs_horizon, *observation_space.shape),
                                 dtype=observation_space.dtype)
        self.success_reward = SuccessReward(n_envs, sparse_reward)
        self._selection: Selection | None = None
        self._penalty = np.zeros(n_envs, dtype=np.float32)

        if self._encode is None:
            self._features = None
            obs_space = observation_space
            if obs_history:
                c = base.obs_horizon
                obs_space = spaces.Box(np.tile(observation_space.low.reshape(-1), c),
                                       np.tile(observation_space.high.reshape(-1), c),
                                       dtype=observation_space.dtype)
        else:
            # The feature size is only known by asking the encoder once.
            probe = self._encode_batch(self._history[:1])
            self._features = np.zeros((n_envs, probe.shape[1]), dtype=np.float32)
            obs_space = spaces.Box(-np.inf, np.inf, probe.shape[1:], np.float32)
        unit = spaces.Box(0.0, 1.0, (self.k,), np.float32)
        keys: dict[str, spaces.Space] = {
            "obs": obs_space,
            "candidates": spaces.Box(-np.inf, np.inf, (self.k, base.action_dim), np.float32),
            "mask": unit,
        }
        if prev_index:
            keys["prev_index"] = unit
        self.observation_space = spaces.Dict(keys)

    def _encode_batch(self, histories: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self._check_features(as_numpy(self._encode(histories)), len(histories))

    @staticmethod
    def _check_features(features: np.ndarray, n: int) -> np.ndarray:
        if features.ndim != 2 or features.shape[0] != n:
            raise ValueError(f"encode() returned shape {features.shape}, expected "
                             f"[{n}, n_features]")
        return features.astype(np.float32)

    def _predict(self, histories: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Chunks (and features) for a batch of histories: the one base call of a step.

        Rows ``0 … n_envs − 1`` are the envs' histories, any further rows fresh episodes. With
        ``synchronous``, only rows starting a block are predicted, ``k`` samples each:
        ``[rows, k, l, A]``, zeros elsewhere.
        """
        horizon, a = self.base.horizon, self.base.action_dim
        if self._predict_and_encode is not None:
            with torch.inference_mode():
                chunks, features = self._predict_and_encode(histories)
            features = self._check_features(as_numpy(features), len(histories))
            return check_chunk(chunks, len(histories), horizon, a), features
        if not self.synchronous:
            with torch.inference_mode():
                chunks = self.base.predict_chunk(histories)
            chunks = check_chunk(chunks, len(histories), horizon, a)
        else:
            need = np.ones(len(histories), dtype=bool)
            need[:self.n_envs] = self.cache.needs_block()
            chunks = np.zeros((len(histories), self.k, horizon, a), dtype=np.float32)
            if need.any():
                chunks[need] = sample_chunks(self.base, histories[need], self.k)
        features = None if self._encode is None else self._encode_batch(histories)
        return chunks, features

    def _store(self, chunks: np.ndarray, features: np.ndarray | None, envs: np.ndarray) -> None:
        if not self.synchronous:
            self.cache.push(chunks, envs)
        else:
            need = self.cache.needs_block(envs)
            if need.any():
                self.cache.push(chunks[need], envs[need])
            if not need.all():
                self.cache.tick(envs[~need])
        if features is not None:
            self._features[envs] = features

    def to_selector_units(self, actions: np.ndarray) -> np.ndarray:
        """Actions in the units the selector sees: the base's normalized units, else env units."""
        return actions if self.normalizer is None else self.normalizer.normalize(actions)

    def observation(self, envs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The selector's observation of ``envs`` (default: all), batched."""
        envs = np.arange(self.n_envs) if envs is None else envs
        mask = self.cache.mask(envs)
        cands = self.to_selector_units(self.cache.candidates(envs))
        cands[~mask] = 0.0
        if self._features is not None:
            obs = self._features[envs]
        elif self.obs_history:
            obs = self._history[envs, ::-1].reshape(len(envs), -1)
        else:
            obs = self._history[envs, -1]
        out = {"obs": obs, "candidates": cands.astype(np.float32),
               "mask": mask.astype(np.float32)}
        if self.prev_index:
            prev = self.cache.prev_index[envs]
            onehot = np.zeros((len(envs), self.k), dtype=np.float32)
            onehot[np.flatnonzero(prev >= 0), prev[prev >= 0]] = 1.0
            out["prev_index"] = onehot
        return out

    def reset(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Start an episode in every env from its first observations ``[n_envs, *obs_shape]``."""
        # The usual convention: a history shorter than c is padded with the first observation.
        self._history[:] = np.asarray(obs)[:, None]
        self.cache.reset()
        self.success_reward.reset()
        self._store(*self._predict(self._history), np.arange(self.n_envs))
        return self.observation()

    @property
    def last_selection(self) -> Selection | None:
        """What the last :meth:`select` executed (None before the first)."""
        return self._selection

    def select(self, indices: np.ndarray) -> np.ndarray:
        """Pick candidate ``indices`` (one per env); returns the env actions ``[n_envs, A]``."""
        try:
            sel = self.cache.select(indices)
        except RuntimeError as err:  # the cache holds no chunk: no reset() yet
            raise RuntimeError("step() before reset(): the TAS wrapper has no candidates until "
                               "reset() has given it a first observation") from err
        if self.coherence_coef > 0:
            diff = self.to_selector_units(sel.action) - self.to_selector_units(sel.successor)
            self._penalty = np.where(sel.has_successor,
                                     self.coherence_coef * np.sum(diff**2, axis=-1), 0.0)
        else:
            self._penalty = np.zeros(self.n_envs)
        self._selection = sel
        return sel.action.copy()

    def reward(self, task_reward: np.ndarray, infos: Sequence[dict[str, Any]],
               dones: np.ndarray) -> np.ndarray:
        """Shaped rewards of the step that :meth:`select` began; adds the ``tas_*`` and
        ``is_success`` keys to ``infos``."""
        if self._selection is None:
            raise RuntimeError("reward() before select()")
        task_reward, success = self.success_reward(task_reward, infos, dones)
        # Python scalars, converted once for the whole batch.
        for info, index, pattern, penalty, succeeded in zip(
                infos, self._selection.index.tolist(), self._selection.pattern.tolist(),
                self._penalty.tolist(), success.tolist(), strict=True):
            info["tas_index"] = index
            info["tas_pattern"] = PATTERN_NAMES[pattern]
            info["tas_coherence_penalty"] = penalty
            info["is_success"] = succeeded
        return (task_reward - self._penalty).astype(np.float32)

    def step(self, obs: np.ndarray, terminal_obs: dict[int, np.ndarray]
             ) -> tuple[dict[str, np.ndarray], dict[int, dict[str, np.ndarray]]]:
        """Advance every env by one observation.

        :param obs: next observations ``[n_envs, *obs_shape]``; for an env in ``terminal_obs``
            the first observation of its new episode
        :param terminal_obs: env index -> last observation of the episode that just ended
        :return: the selector's observations, and a full one for each ended episode
        """
        self._history[:, :-1] = self._history[:, 1:]
        self._history[:, -1] = obs
        done = np.array(sorted(terminal_obs), dtype=np.int64)
        histories = self._history
        if len(done):
            self._history[done, -1] = np.stack([terminal_obs[e] for e in done])
            fresh = np.repeat(np.asarray(obs)[done, None], self.base.obs_horizon, axis=1)
            histories = np.concatenate([self._history, fresh])
        chunks, features = self._predict(histories)
        n = self.n_envs
        self._store(chunks[:n], None if features is None else features[:n], np.arange(n))
        if not len(done):
            return self.observation(), {}

        # The terminal observation keeps its own candidates: SB3 bootstraps truncation from it.
        ended = self.observation(done)
        ended_by_env = {int(e): {key: v[row] for key, v in ended.items()}
                        for row, e in enumerate(done)}
        self._history[done] = fresh
        self.cache.reset(done)
        self._store(chunks[n:], None if features is None else features[n:], done)
        return self.observation(), ended_by_env
