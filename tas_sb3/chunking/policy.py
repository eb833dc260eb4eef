"""Our own chunking policies: a torch base class, their configs, and the checkpoint format.

Every architecture is a config dataclass (validated in ``__post_init__``) plus a subclass of
:class:`TorchChunkingPolicy` that implements two hooks:

- ``loss(obs, actions) -> dict`` — the training loss on normalized windows
  (``obs [B, c, *obs_shape]``, ``actions [B, l, action_dim]``, both in ``[-1, 1]`` units);
  key ``"loss"`` is minimized, the others are logged.
- ``sample(obs) -> [B, l, action_dim]`` — a normalized chunk at test time.

The base class turns these into the :class:`~tas_sb3.chunking.ChunkingPolicy` protocol
(shape checks, normalization, ``torch.inference_mode()``, numpy out) and into checkpoints.

A checkpoint is a folder with two files; loading it never unpickles:

- ``config.json`` — ``{"format": ..., "arch": ..., "config": {...}, "metadata": {...}}``
- ``model.safetensors`` — the weights, plus the normalization bounds under
  ``normalizer.obs.low`` / ``normalizer.obs.high`` / ``normalizer.action.low`` / ``...high``
  (and ``normalizer.offset.*`` for relative actions).

With ``relative_to_obs`` set (PushT: the agent's x, y), the network predicts each chunk as
offsets from those values of the newest observation, normalized per chunk position
(``offset_normalizer``, shape ``[l, action_dim]``): the first actions of a chunk then get the
fine resolution that absolute targets in ``[0, 512]`` lack. ``action_normalizer`` still holds
the bounds of absolute actions, which is what TAS measures candidates in.

With ``image_shape`` set, each observation is a flat image observation
(:class:`~tas_sb3.data.ImageObsLayout`: the image, then a low-dim state). Its normalizer maps
pixels from the fixed range [0, 255] and fits only the state's bounds: per-pixel bounds would
turn pixels that barely vary in the demonstrations into noise amplifiers. Every architecture
reads its observations through :meth:`TorchChunkingPolicy.features`: the flattened history, or,
with an image, each frame's :class:`~tas_sb3.chunking.vision.ImageEncoder` features (a CNN
trained from scratch with the policy, random crops in training) followed by the frames' states.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from tas_sb3.chunking.base import MinMaxNormalizer, as_numpy, check_chunk
from tas_sb3.chunking.vision import ImageEncoder, check_encoder, image_features
from tas_sb3.data.image_obs import ImageObsLayout, ImageObsStore

__all__ = [
    "ARCHITECTURES",
    "CHECKPOINT_FORMAT",
    "RENAMED",
    "ChunkingConfig",
    "TorchChunkingPolicy",
    "available_checkpoints",
    "fit_obs_normalizer",
    "load_chunking_policy",
    "renamed_hint",
]

CHECKPOINT_FORMAT = "tas_sb3.chunking/1"
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
_NORMALIZER_PREFIX = "normalizer."

#: ``arch`` name -> policy class; filled by :class:`TorchChunkingPolicy` subclasses.
ARCHITECTURES: dict[str, type[TorchChunkingPolicy]] = {}


def _positive_int(owner: object, name: str) -> None:
    value = getattr(owner, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{type(owner).__name__}.{name} must be a positive int, got {value!r}")


@dataclass
class ChunkingConfig:
    """Fields shared by every architecture."""

    obs_shape: tuple[int, ...] = (20,)
    """Shape of one observation (PushT keypoints: 9 × 2 keypoints + agent x, y = 20)."""
    action_dim: int = 2
    """Size of one action."""
    obs_horizon: int = 2
    """c: how many past observations a prediction reads."""
    horizon: int = 32
    """l: actions per predicted chunk."""
    relative_to_obs: tuple[int, ...] | None = None
    """Indices into the flattened observation that actions are predicted relative to, one per
    action dimension (PushT keypoints: ``(18, 19)``, the agent); ``None``: absolute actions."""
    image_shape: tuple[int, ...] | None = None
    """``(H, W, C)`` of the image at the front of each flat observation (PushT images:
    ``(96, 96, 3)``, see :class:`~tas_sb3.data.ImageObsLayout`); ``None``: no image."""
    encoder_channels: tuple[int, ...] = (32, 32, 64, 64)
    """With ``image_shape``: channels of the CNN's 3 × 3 convolutions (the first two stride 2)."""
    image_features: int = 64
    """With ``image_shape``: features per frame the CNN gives the network."""
    crop_size: int | None = 84
    """With ``image_shape``: side of the crop the CNN sees (random in training, centre at test
    time; Diffusion Policy crops 84 of 96); ``None``: the whole image."""

    def __post_init__(self) -> None:
        self.obs_shape = tuple(self.obs_shape)
        if not self.obs_shape or any(
            isinstance(d, bool) or not isinstance(d, int) or d < 1 for d in self.obs_shape
        ):
            raise ValueError(f"obs_shape must be a non-empty tuple of positive ints, "
                             f"got {self.obs_shape!r}")
        for name in ("action_dim", "obs_horizon", "horizon"):
            _positive_int(self, name)
        if self.relative_to_obs is not None:
            self.relative_to_obs = tuple(self.relative_to_obs)
            if len(self.relative_to_obs) != self.action_dim or not all(
                    isinstance(i, int) and 0 <= i < self.obs_dim for i in self.relative_to_obs):
                raise ValueError(f"relative_to_obs must hold action_dim={self.action_dim} "
                                 f"indices in [0, {self.obs_dim}), got {self.relative_to_obs!r}")
        if self.image_shape is not None:
            self.image_shape = tuple(self.image_shape)
            size = int(np.prod(self.image_shape)) if len(self.image_shape) == 3 else 0
            if len(self.obs_shape) != 1 or not size or size > self.obs_dim:
                raise ValueError(f"image_shape {self.image_shape} needs a flat obs_shape "
                                 f"(image, then state) of at least H·W·C entries, got "
                                 f"obs_shape {self.obs_shape}")
            ImageObsLayout(self.image_shape, self.obs_dim - size)  # validates the ints
            if self.relative_to_obs is not None and min(self.relative_to_obs) < size:
                raise ValueError(f"relative_to_obs {self.relative_to_obs} must index the state "
                                 f"after the image, i.e. be >= {size}")
        self.encoder_channels = check_encoder(self, self.encoder_channels, self.image_features,
                                              self.crop_size, self.image_shape)

    @property
    def obs_dim(self) -> int:
        return int(np.prod(self.obs_shape))

    @property
    def image_layout(self) -> ImageObsLayout | None:
        """How an observation splits into image and state; ``None`` without an image."""
        if self.image_shape is None:
            return None
        return ImageObsLayout(self.image_shape, self.obs_dim - int(np.prod(self.image_shape)))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ChunkingConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} fields {unknown}; known: {sorted(known)}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)


class TorchChunkingPolicy(nn.Module, abc.ABC):
    """Base class of our chunking policies (see the module docstring for the two hooks).

    :param config: the architecture's config dataclass.
    :param obs_normalizer: bounds of one observation (shape ``obs_shape``).
    :param action_normalizer: bounds of one action (shape ``(action_dim,)``).
    :param offset_normalizer: with ``relative_to_obs``: bounds of the predicted offsets, shape
        ``(horizon, action_dim)`` (default: ± the action span, until :meth:`fit_normalizers`).
    """

    arch: ClassVar[str]
    config_class: ClassVar[type[ChunkingConfig]]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "arch" in cls.__dict__:
            ARCHITECTURES[cls.arch] = cls

    def __init__(self, config: ChunkingConfig, obs_normalizer: MinMaxNormalizer,
                 action_normalizer: MinMaxNormalizer,
                 offset_normalizer: MinMaxNormalizer | None = None) -> None:
        super().__init__()
        if not isinstance(config, self.config_class):
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, "
                            f"got {type(config).__name__}")
        if obs_normalizer.low.shape != config.obs_shape:
            raise ValueError(f"obs_normalizer has shape {obs_normalizer.low.shape}, "
                             f"config.obs_shape is {config.obs_shape}")
        if action_normalizer.low.shape != (config.action_dim,):
            raise ValueError(f"action_normalizer has shape {action_normalizer.low.shape}, "
                             f"config.action_dim is {config.action_dim}")
        self.config = config
        self.obs_normalizer = obs_normalizer
        self.action_normalizer = action_normalizer
        self.offset_normalizer: MinMaxNormalizer | None = None
        if config.relative_to_obs is not None:
            if offset_normalizer is None:
                span = np.broadcast_to(action_normalizer.high - action_normalizer.low,
                                       (config.horizon, config.action_dim))
                offset_normalizer = MinMaxNormalizer(-span, span)
            if offset_normalizer.low.shape != (config.horizon, config.action_dim):
                raise ValueError(f"offset_normalizer has shape {offset_normalizer.low.shape}, "
                                 f"expected {(config.horizon, config.action_dim)}")
            self.offset_normalizer = offset_normalizer
        self.layout = config.image_layout
        self._pinned: tuple[torch.Tensor, torch.Tensor] | None = None
        self.image_encoder: ImageEncoder | None = None
        if self.layout is not None:
            self.image_encoder = ImageEncoder(self.layout.image_shape, config.encoder_channels,
                                              config.image_features, config.crop_size)
        #: what the checkpoint recorded (training step, task, command, ...); empty when built
        self.metadata: dict[str, Any] = {}

    # --- observations -----------------------------------------------------------------------

    @property
    def feature_dim(self) -> int:
        """Size of :meth:`features`: what the architecture's networks read of a history."""
        c = self.config
        if self.layout is None:
            return c.obs_horizon * c.obs_dim
        return c.obs_horizon * (c.image_features + self.layout.state_dim)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalized ``[B, c, *obs_shape]`` -> ``[B, feature_dim]``: the flattened history, or
        each frame's image features followed by the frames' states."""
        if self._pinned is not None and self._pinned[0] is obs:
            return self._pinned[1]   # computed once elsewhere (see pinned_features)
        if self.image_encoder is None:
            return obs.flatten(1)
        images, state = self.layout.split(obs)
        return torch.cat([image_features(self.image_encoder, images), state.flatten(1)], dim=1)

    @contextlib.contextmanager
    def pinned_features(self, obs: torch.Tensor, features: torch.Tensor) -> Iterator[None]:
        """Within it, :meth:`features` of this very ``obs`` tensor returns ``features``
        without running the encoder: features computed once for several uses (one history
        sampled ``n`` times, the chunk and ``encode`` of one step) or a frozen encoder's
        features computed before training (``BCConfig.freeze_encoder``)."""
        if len(features) != len(obs):
            raise ValueError(f"pinned features have batch {len(features)}, obs {len(obs)}")
        self._pinned = (obs, features)
        try:
            yield
        finally:
            self._pinned = None

    @property
    def encode(self) -> Callable[[Any], np.ndarray]:
        """``encode(obs_history [B, c, *obs_shape]) -> [B, feature_dim]`` numpy: the
        :meth:`features` of image bases (image features at the centre crop, then the normalized
        states), which TAS gives its selector instead of raw images. Low-dim bases have none
        (``hasattr(policy, "encode")`` is False): TAS observes their raw observations."""
        if self.image_encoder is None:
            raise AttributeError("encode: only policies with image observations (image_shape) "
                                 "encode their inputs")
        return lambda obs_history: self.run_frozen(self.features, obs_history)

    @property
    def predict_chunk_and_encode(self) -> Callable[[Any], tuple[np.ndarray, np.ndarray]]:
        """``(predict_chunk(h), encode(h))`` of one history ``h`` with the CNN run once, as TAS
        needs both at every step of an image base. Only image bases have it (as ``encode``)."""
        if self.image_encoder is None:
            raise AttributeError("predict_chunk_and_encode: only policies with image "
                                 "observations (image_shape) encode their inputs")
        return self._predict_chunk_and_encode

    def _predict_chunk_and_encode(self, obs_history: Any) -> tuple[np.ndarray, np.ndarray]:
        obs = self._check_obs(as_numpy(obs_history))
        kept: list[torch.Tensor] = []

        def sample_once(obs_n: torch.Tensor) -> torch.Tensor:
            kept.append(self.features(obs_n))
            with self.pinned_features(obs_n, kept[0]):
                return self.sample(obs_n)

        chunk_n = self._run_frozen(sample_once, obs)
        chunk = check_chunk(self.unnormalize_chunk(obs, chunk_n), obs.shape[0], self.horizon,
                            self.action_dim)
        return chunk, kept[0].numpy()

    # --- protocol ---------------------------------------------------------------------------

    @property
    def obs_horizon(self) -> int:
        return self.config.obs_horizon

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def action_dim(self) -> int:
        return self.config.action_dim

    @property
    def is_stochastic(self) -> bool:
        return False

    def predict_chunk(self, obs_history: Any) -> np.ndarray:
        """``[B, c, *obs_shape]`` observations (oldest first) -> ``[B, l, action_dim]`` actions.

        Inputs may be numpy or torch; the result is numpy float32 in env action units.
        """
        obs = self._check_obs(as_numpy(obs_history))
        chunk_n = self._run_frozen(self.sample, obs)
        return check_chunk(self.unnormalize_chunk(obs, chunk_n), obs.shape[0], self.horizon,
                           self.action_dim)

    def predict_chunks(self, obs_history: Any, n: int) -> np.ndarray:
        """``n`` chunks per history, ``[B, n, l, action_dim]``: :meth:`predict_chunk` of each
        history repeated ``n`` times (the same draws under the same torch seed), with
        :meth:`features` computed once per history, so that an image encoder runs ``B`` times,
        not ``B · n`` (see :func:`~tas_sb3.chunking.sample_chunks`)."""
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive int, got {n!r}")
        obs = self._check_obs(as_numpy(obs_history))

        def sample_n(obs_n: torch.Tensor) -> torch.Tensor:
            repeated = obs_n.repeat_interleave(n, dim=0)
            with self.pinned_features(repeated, self.features(obs_n).repeat_interleave(n, dim=0)):
                return self.sample(repeated)

        chunk_n = self._run_frozen(sample_n, obs)
        reference = None
        if self.offset_normalizer is not None:
            reference = np.repeat(self._reference(obs), n, axis=0)
        chunk = check_chunk(self._unnormalize(chunk_n, reference), len(obs) * n, self.horizon,
                            self.action_dim)
        return chunk.reshape(len(obs), n, self.horizon, self.action_dim)

    def run_frozen(self, fn: Callable[[torch.Tensor], torch.Tensor],
                   obs_history: Any) -> np.ndarray:
        """``fn`` of the normalized ``[B, c, *obs_shape]`` observations, run as
        :meth:`predict_chunk` runs :meth:`sample` (eval mode, inference mode, numpy out)."""
        return self._run_frozen(fn, self._check_obs(as_numpy(obs_history)))

    def _run_frozen(self, fn: Callable[[torch.Tensor], torch.Tensor],
                    obs: np.ndarray) -> np.ndarray:
        obs_n = torch.from_numpy(self.obs_normalizer.normalize(obs))
        was_training = self.training
        if was_training:  # eval() walks every submodule: only when there is something to switch
            self.eval()
        try:
            with torch.inference_mode():
                return fn(obs_n).numpy()
        finally:
            if was_training:
                self.train()

    # --- normalization ----------------------------------------------------------------------

    def _reference(self, obs_history: np.ndarray) -> np.ndarray:
        """``[B, 1, action_dim]`` values of the newest observation that actions are relative to."""
        newest = obs_history[:, -1].reshape(len(obs_history), -1)
        return newest[:, list(self.config.relative_to_obs)][:, None, :]

    def normalize_chunk(self, obs_history: np.ndarray, chunk: np.ndarray) -> np.ndarray:
        """Env-unit chunks ``[B, l, A]`` -> the network's targets, given raw histories."""
        reference = None if self.offset_normalizer is None else self._reference(obs_history)
        return self.normalize_chunk_to(chunk, reference)

    def normalize_chunk_to(self, chunk: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
        """:meth:`normalize_chunk` given the histories' references ``[B, 1, A]`` (the newest
        ``relative_to_obs`` entries; ``None`` without ``relative_to_obs``) instead of them."""
        if self.offset_normalizer is None:
            return self.action_normalizer.normalize(chunk)
        return self.offset_normalizer.normalize(chunk - reference)

    def unnormalize_chunk(self, obs_history: np.ndarray, chunk_n: np.ndarray) -> np.ndarray:
        """The network's output -> env-unit chunks ``[B, l, A]``, given raw histories."""
        reference = None if self.offset_normalizer is None else self._reference(obs_history)
        return self._unnormalize(chunk_n, reference)

    def _unnormalize(self, chunk_n: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
        """:meth:`unnormalize_chunk` given the histories' :meth:`_reference` (``None``
        without ``relative_to_obs``)."""
        if self.offset_normalizer is None:
            return self.action_normalizer.unnormalize(chunk_n)
        return self.offset_normalizer.unnormalize(chunk_n) + reference

    def fit_normalizers(self, obs: np.ndarray, actions: np.ndarray, obs_windows: np.ndarray,
                        action_windows: np.ndarray, obs_min_span: float = 0.0) -> None:
        """Refit all bounds: per step (``obs``, ``actions``) and per window (the offsets, from
        the windows' histories ``obs_windows``); ``obs_min_span``: see
        :meth:`MinMaxNormalizer.fit`."""
        self.fit_normalizers_to_references(obs, actions, self._reference(obs_windows),
                                           action_windows, obs_min_span)

    def fit_normalizers_to_references(self, obs: np.ndarray | ImageObsStore,
                                      actions: np.ndarray, references: np.ndarray | None,
                                      action_windows: np.ndarray,
                                      obs_min_span: float = 0.0) -> None:
        """:meth:`fit_normalizers` given only what the offsets need of each window's history,
        ``references [B, 1, action_dim]`` (the newest ``relative_to_obs`` entries; ``None``
        without ``relative_to_obs``): image windows are too large to gather all at once."""
        self.obs_normalizer = fit_obs_normalizer(obs, self.config.image_shape, obs_min_span)
        self.action_normalizer = MinMaxNormalizer.fit(actions)
        if self.offset_normalizer is not None:
            self.offset_normalizer = MinMaxNormalizer.fit(action_windows - references)

    def _check_obs(self, obs: np.ndarray) -> np.ndarray:
        expected = (self.obs_horizon, *self.config.obs_shape)
        if obs.ndim != len(expected) + 1 or obs.shape[1:] != expected:
            raise ValueError(f"obs_history has shape {obs.shape}, expected [B, {expected[0]}, "
                             f"{', '.join(map(str, expected[1:]))}] ([batch, obs_horizon, "
                             "*obs_shape], oldest first)")
        if obs.shape[0] == 0:
            raise ValueError("obs_history has an empty batch")
        if not np.issubdtype(obs.dtype, np.number) or not np.all(np.isfinite(obs)):
            raise ValueError("obs_history must hold finite numbers")
        return obs.astype(np.float32, copy=False)

    # --- hooks ------------------------------------------------------------------------------

    @abc.abstractmethod
    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """Training loss on normalized windows; ``"loss"`` is minimized, the rest logged."""

    @abc.abstractmethod
    def sample(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalized ``[B, c, *obs_shape]`` -> normalized ``[B, l, action_dim]`` chunk."""

    def mean_chunk(self, obs: torch.Tensor) -> torch.Tensor:
        """A differentiable, deterministic chunk for normalized ``obs`` (RL fine-tuning acts
        around it); the deterministic bases' :meth:`sample`."""
        return self.sample(obs)

    # --- checkpoints ------------------------------------------------------------------------

    def save(self, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        """Write ``config.json`` and ``model.safetensors`` into the folder ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        norms = {"obs": self.obs_normalizer, "action": self.action_normalizer,
                 "offset": self.offset_normalizer}
        for name, norm in norms.items():
            if norm is None:
                continue
            for key, value in norm.state_dict().items():
                tensors[f"{_NORMALIZER_PREFIX}{name}.{key}"] = torch.from_numpy(value.copy())
        save_file(tensors, str(path / WEIGHTS_FILE))
        header = {"format": CHECKPOINT_FORMAT, "arch": self.arch, "config": self.config.to_dict(),
                  "metadata": metadata or {}}
        (path / CONFIG_FILE).write_text(json.dumps(header, indent=2) + "\n")
        return path

    @classmethod
    def upgrade_state_dict(cls, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Weights of an older checkpoint of this architecture under today's names."""
        return tensors

    @classmethod
    def load(cls, path: str | Path) -> TorchChunkingPolicy:
        """Load a checkpoint folder written by :meth:`save` (this class or, on the base, any)."""
        policy = _load_checkpoint(Path(path))
        if not isinstance(policy, cls):
            raise ValueError(f"{path} holds a {policy.arch!r} policy, not a {cls.__name__}")
        return policy


def fit_obs_normalizer(obs: np.ndarray | ImageObsStore, image_shape: tuple[int, ...] | None,
                       min_span: float = 0.0) -> MinMaxNormalizer:
    """Bounds of ``[N, *obs_shape]`` observations (see :meth:`MinMaxNormalizer.fit`); with
    ``image_shape`` the image entries get [0, 255] and only the state after them is fitted."""
    if image_shape is None:
        if isinstance(obs, ImageObsStore):
            raise ValueError("image observations (an ImageObsStore) need a config with "
                             "image_shape set")
        return MinMaxNormalizer.fit(obs, min_span)
    size = int(np.prod(image_shape))
    if isinstance(obs, ImageObsStore) and obs.layout.image_shape != tuple(image_shape):
        raise ValueError(f"the observations hold {obs.layout.image_shape} images, the config's "
                         f"image_shape is {tuple(image_shape)}")
    state = obs.state if isinstance(obs, ImageObsStore) else np.asarray(obs)[:, size:]
    fitted = MinMaxNormalizer.fit(state, min_span)
    return MinMaxNormalizer(np.concatenate([np.zeros(size, np.float32), fitted.low]),
                            np.concatenate([np.full(size, 255.0, np.float32), fitted.high]))


def state_dict_mismatch(expected: dict[str, torch.Tensor],
                        tensors: dict[str, torch.Tensor]) -> str | None:
    """What keeps ``tensors`` from loading where ``expected`` is the state dict (``None``: it
    loads): missing, unexpected and wrongly shaped weights."""
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    wrong = sorted(k for k in set(expected) & set(tensors)
                   if expected[k].shape != tensors[k].shape)
    if missing or unexpected or wrong:
        return f"missing {missing}, unexpected {unexpected}, wrong shape {wrong}"
    return None


def _load_checkpoint(path: Path) -> TorchChunkingPolicy:
    if path.is_file():
        path = path.parent
    config_path, weights_path = path / CONFIG_FILE, path / WEIGHTS_FILE
    for file in (config_path, weights_path):
        if not file.is_file():
            raise FileNotFoundError(f"{path} is not a chunking-policy checkpoint: {file.name} "
                                    "is missing")
    try:
        header = json.loads(config_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{config_path} is corrupt (not JSON): {exc}") from exc
    if not isinstance(header, dict) or header.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{config_path} is not a {CHECKPOINT_FORMAT} checkpoint config")
    arch = header.get("arch")
    if arch not in ARCHITECTURES:
        raise ValueError(f"{config_path}: unknown architecture {arch!r}; "
                         f"known: {sorted(ARCHITECTURES)}")
    policy_cls = ARCHITECTURES[arch]
    config = policy_cls.config_class.from_dict(header.get("config", {}))
    try:
        tensors = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ValueError(f"{weights_path} is corrupt: {exc}") from exc
    norms = {}
    for name in ("obs", "action", "offset") if config.relative_to_obs else ("obs", "action"):
        keys = (f"{_NORMALIZER_PREFIX}{name}.low", f"{_NORMALIZER_PREFIX}{name}.high")
        if not all(k in tensors for k in keys):
            raise ValueError(f"{weights_path} lacks the {name} normalization bounds {keys}")
        norms[name] = MinMaxNormalizer(*(tensors.pop(k).numpy() for k in keys))
    policy = policy_cls(config, norms["obs"], norms["action"], norms.get("offset"))
    tensors = policy_cls.upgrade_state_dict(tensors)
    mismatch = state_dict_mismatch(policy.state_dict(), tensors)
    if mismatch:
        raise ValueError(f"{weights_path} does not match its {arch} config: {mismatch}")
    policy.load_state_dict(tensors)
    policy.eval()
    policy.metadata = header.get("metadata", {})
    return policy


RENAMED: dict[str, str] = {
    f"{old}{suffix}": f"{new}{suffix}"
    for old, new in (("pusht-keypoints-cvae-learned-prior", "pusht-keypoints-cvae"),
                     ("pusht-image-vqbet-frozen", "pusht-image-vqbet"))
    for suffix in ("", "-early", "-tas")}
"""Retired shipped names (bases and selectors) -> the current ones (docs/models.md, "Names")."""


def renamed_hint(name: str | Path) -> str:
    """The clause a not-found error adds for a retired shipped name, else ``""``."""
    new = RENAMED.get(str(name))
    return f" ({str(name)!r} was renamed {new!r}: docs/models.md, 'Names')" if new else ""


def _shipped_root() -> Path:
    return Path(str(resources.files("tas_sb3").joinpath("assets", "checkpoints")))


def available_checkpoints() -> list[str]:
    """Names of the checkpoints shipped with the package."""
    root = _shipped_root()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / CONFIG_FILE).is_file())


def load_chunking_policy(name_or_path: str | Path) -> TorchChunkingPolicy:
    """A shipped checkpoint by name (e.g. ``"pusht-keypoints-mlp"``) or a checkpoint folder.

    The returned policy is in eval mode; it implements :class:`~tas_sb3.chunking.ChunkingPolicy`.
    """
    path = Path(name_or_path)
    if path.exists():
        return _load_checkpoint(path)
    shipped = _shipped_root() / str(name_or_path)
    if isinstance(name_or_path, str) and (shipped / CONFIG_FILE).is_file():
        return _load_checkpoint(shipped)
    raise FileNotFoundError(f"no checkpoint folder {str(name_or_path)!r} and no shipped "
                            f"checkpoint of that name{renamed_hint(name_or_path)}; shipped: "
                            f"{available_checkpoints()}")
