"""The chunking-policy protocol: what TAS and every executor need from a frozen base policy.

Anything with these five members works as a base, whether it is one of ours or a user's own::

    class MyPolicy:
        obs_horizon = 2          # c: how many past observations predict_chunk reads
        horizon = 16             # l: actions per chunk
        action_dim = 2
        is_stochastic = False    # True if two calls on the same input may differ

        def predict_chunk(self, obs_history):
            # obs_history: [B, c, *obs_shape], oldest first (numpy or torch)
            # return:      [B, l, action_dim] numpy, env action units, index 0 = current step
            ...

Optional members: ``action_normalizer`` (a :class:`MinMaxNormalizer`; TAS then measures
candidates and coherence in its normalized units), ``encode(obs_history) -> [B, F]`` features
(TAS then gives the selector those instead of raw observations, e.g. for images) and, with
``encode``, ``predict_chunk_and_encode(obs_history) -> (chunk, features)`` (both in one pass;
TAS uses it when present, so that an image encoder runs once per step), and
``predict_chunks(obs_history, n) -> [B, n, l, action_dim]``, ``n`` draws per history for the
callers that need many (:func:`sample_chunks`: BID, synchronous TAS), e.g. with an image
encoder run once per history instead of ``n`` times.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

__all__ = [
    "ChunkingPolicy",
    "MinMaxNormalizer",
    "as_numpy",
    "check_action_space",
    "check_chunk",
    "check_chunking_policy",
    "sample_chunks",
]


@runtime_checkable
class ChunkingPolicy(Protocol):
    """A frozen policy predicting ``horizon`` future actions from ``obs_horizon`` observations."""

    obs_horizon: int
    horizon: int
    action_dim: int
    is_stochastic: bool

    def predict_chunk(self, obs_history: Any) -> np.ndarray: ...


@dataclass(frozen=True)
class MinMaxNormalizer:
    """Affine map of each dimension from ``[low, high]`` to ``[-1, 1]`` (and back).

    Dimensions with ``high == low`` map to 0 and back to ``low``.
    """

    low: np.ndarray
    high: np.ndarray

    def __post_init__(self) -> None:
        low = np.asarray(self.low, dtype=np.float32)
        high = np.asarray(self.high, dtype=np.float32)
        if low.shape != high.shape:
            raise ValueError(f"low {low.shape} and high {high.shape} must have the same shape")
        if np.any(high < low) or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError("normalizer bounds must be finite with high >= low")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        # Computed once: normalize() runs several times per env step inside TAS.
        span = high - low
        scale = np.where(span > 0, 2.0 / np.where(span > 0, span, 1.0), 0.0).astype(np.float32)
        scale.flags.writeable = False
        object.__setattr__(self, "_scale", scale)
        object.__setattr__(self, "_live", scale > 0)

    @classmethod
    def fit(cls, data: np.ndarray, min_span: float = 0.0) -> MinMaxNormalizer:
        """Bounds from data of shape ``[N, *shape]``; a dimension that varies by less than
        ``min_span`` gets bounds that wide around its centre (so that noise on an entry that
        was nearly constant in the data, e.g. an upright part's tilt, is not blown up)."""
        data = np.asarray(data, dtype=np.float32)
        low, high = data.min(axis=0), data.max(axis=0)
        if min_span > 0:
            centre, half = (low + high) / 2, np.maximum(high - low, min_span) / 2
            low, high = np.minimum(low, centre - half), np.maximum(high, centre + half)
        return cls(low, high)

    @property
    def scale(self) -> np.ndarray:
        """``2 / (high − low)`` per dimension (0 where ``high == low``), read-only."""
        return self._scale

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return ((np.asarray(x, dtype=np.float32) - self.low) * self._scale - 1.0).astype(
            np.float32
        ) * self._live

    def unnormalize(self, y: np.ndarray) -> np.ndarray:
        span = self.high - self.low
        return ((np.asarray(y, dtype=np.float32) + 1.0) * 0.5 * span + self.low).astype(np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"low": self.low, "high": self.high}


def as_numpy(x: Any) -> np.ndarray:
    """A numpy view of a numpy array, torch tensor or nested sequence."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def check_chunk(chunk: Any, batch: int, horizon: int, action_dim: int) -> np.ndarray:
    """Validate a ``predict_chunk`` result: shape ``[batch, horizon, action_dim]``, finite."""
    chunk = as_numpy(chunk)
    expected = (batch, horizon, action_dim)
    if chunk.shape != expected:
        raise ValueError(f"predict_chunk returned shape {chunk.shape}, expected {expected} "
                         "([batch, horizon, action_dim])")
    if not np.all(np.isfinite(chunk)):
        raise ValueError("predict_chunk returned NaN or infinite actions")
    return chunk.astype(np.float32, copy=False)


def sample_chunks(policy: ChunkingPolicy, obs_history: Any, n: int) -> np.ndarray:
    """``n`` chunks for each history, ``[B, n, l, action_dim]``, checked as :func:`check_chunk`.

    The policy's own ``predict_chunks(obs_history, n)`` when it has one (ours: the observation
    encoder runs once per history), otherwise one ``predict_chunk`` call on every history
    repeated ``n`` times. Either way one batched call, under ``torch.inference_mode()``.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive int, got {n!r}")
    obs_history = as_numpy(obs_history)
    batch, shape = len(obs_history), (policy.horizon, policy.action_dim)
    with torch.inference_mode():
        if hasattr(policy, "predict_chunks"):
            chunks = as_numpy(policy.predict_chunks(obs_history, n))
            if chunks.shape != (batch, n, *shape):
                raise ValueError(f"predict_chunks returned shape {chunks.shape}, expected "
                                 f"{(batch, n, *shape)} ([batch, n, horizon, action_dim])")
            chunks = chunks.reshape(batch * n, *shape)
        else:
            chunks = policy.predict_chunk(np.repeat(obs_history, n, axis=0))
    return check_chunk(chunks, batch * n, *shape).reshape(batch, n, *shape)


def check_chunking_policy(policy: Any) -> None:
    """Raise ``TypeError``/``ValueError`` naming what a would-be base policy lacks."""
    missing = [
        name
        for name in ("obs_horizon", "horizon", "action_dim", "is_stochastic", "predict_chunk")
        if not hasattr(policy, name)
    ]
    if missing:
        raise TypeError(f"{type(policy).__name__} is not a chunking policy: it lacks {missing} "
                        "(see tas_sb3.chunking.ChunkingPolicy)")
    for name in ("obs_horizon", "horizon", "action_dim"):
        value = getattr(policy, name)
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{type(policy).__name__}.{name} "
                             f"must be a positive int, got {value!r}")
    if not callable(policy.predict_chunk):
        raise TypeError(f"{type(policy).__name__}.predict_chunk must be callable")


def check_action_space(policy: Any, action_space: Any, purpose: str) -> None:
    """Raise if ``action_space`` is not a 1-D ``Box`` of ``policy.action_dim`` entries;
    ``purpose`` starts the message (e.g. ``"TAS selects among continuous actions"``)."""
    from gymnasium import spaces

    if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
        raise TypeError(f"{purpose}: the env's action space must be a 1-D "
                        f"gymnasium.spaces.Box, got {action_space}")
    if action_space.shape[0] != policy.action_dim:
        raise ValueError(f"the base policy predicts {policy.action_dim}-D actions but the env's "
                         f"action space is {action_space.shape[0]}-D")
