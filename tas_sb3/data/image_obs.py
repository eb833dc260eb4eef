"""Flat image observations: one ``Box`` per step holding an image and a low-dim state.

TAS keeps a history of env observations and gives them to the base policy, so it needs one
``gymnasium.spaces.Box`` per step. An image observation is laid out as one float32 vector::

    [0, H·W·C)          the image, HWC row-major, values 0–255 (integers for rendered frames)
    [H·W·C, H·W·C + S)  the low-dim state (PushT: agent x, y in px)

Rendered and recorded images are uint8. Where many of them are stored — demonstrations —
:class:`ImageObsStore` keeps them as uint8 (PushT's 25,650 frames: 709 MB instead of 2.8 GB)
and builds the float32 layout only for the rows a batch asks for. Policies decode the layout
with :meth:`ImageObsLayout.split` (see ``ChunkingConfig.image_shape``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces

__all__ = ["PUSHT_IMAGE_LAYOUT", "ImageObsLayout", "ImageObsStore"]


@dataclass(frozen=True)
class ImageObsLayout:
    """Where the image and the state lie in a flat observation (see the module docstring).

    :param image_shape: ``(H, W, C)`` of the image.
    :param state_dim: number of low-dim entries after the image.
    """

    image_shape: tuple[int, int, int]
    state_dim: int

    def __post_init__(self) -> None:
        shape = tuple(self.image_shape)
        if len(shape) != 3 or any(isinstance(d, bool) or not isinstance(d, int) or d < 1
                                  for d in shape):
            raise ValueError(f"image_shape must be three positive ints (H, W, C), got {shape!r}")
        if isinstance(self.state_dim, bool) or not isinstance(self.state_dim, int) \
                or self.state_dim < 0:
            raise ValueError(f"state_dim must be an int >= 0, got {self.state_dim!r}")
        object.__setattr__(self, "image_shape", shape)

    @property
    def image_size(self) -> int:
        """Entries of the image part, ``H·W·C``."""
        return int(np.prod(self.image_shape))

    @property
    def size(self) -> int:
        """Entries of one flat observation."""
        return self.image_size + self.state_dim

    def space(self) -> spaces.Box:
        """The env's observation space: 0–255 for the image, unbounded for the state."""
        low = np.concatenate([np.zeros(self.image_size), np.full(self.state_dim, -np.inf)])
        high = np.concatenate([np.full(self.image_size, 255.0), np.full(self.state_dim, np.inf)])
        return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    def join(self, images: np.ndarray, state: np.ndarray) -> np.ndarray:
        """``images [..., H, W, C]`` (any dtype), ``state [..., S]`` -> float32 ``[..., size]``."""
        images, state = np.asarray(images), np.asarray(state)
        lead = images.shape[:-3]
        if images.shape[-3:] != self.image_shape or state.shape != (*lead, self.state_dim):
            raise ValueError(f"images {images.shape} and state {state.shape} do not fit the "
                             f"layout [..., {self.image_shape}] + [..., {self.state_dim}]")
        out = np.empty((*lead, self.size), dtype=np.float32)
        out[..., :self.image_size] = images.reshape(*lead, self.image_size)
        out[..., self.image_size:] = state
        return out

    def split(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Views of a flat ``[..., size]`` tensor: ``images [..., H, W, C]``, ``state [..., S]``."""
        if flat.shape[-1] != self.size:
            raise ValueError(f"observations have {flat.shape[-1]} entries, the image layout "
                             f"{self.image_shape} + {self.state_dim} needs {self.size}")
        lead = flat.shape[:-1]
        return (flat[..., :self.image_size].reshape(*lead, *self.image_shape),
                flat[..., self.image_size:])


#: PushT's image observation (``obs_type="pixels_agent_pos_flat"``): 96 × 96 RGB, agent x, y.
PUSHT_IMAGE_LAYOUT = ImageObsLayout((96, 96, 3), 2)


class ImageObsStore:
    """``N`` flat image observations kept as uint8 images plus float32 states.

    It stands in for the ``[N, layout.size]`` float32 array of those observations wherever
    demonstrations are read (``BCWindows``, normalizer fitting): :meth:`take` converts only the
    rows asked for.

    :param images: ``[N, H, W, C]`` uint8.
    :param state: ``[N, S]`` low-dim state.
    """

    def __init__(self, images: np.ndarray, state: np.ndarray) -> None:
        if not isinstance(images, np.ndarray) or images.dtype != np.uint8 or images.ndim != 4:
            raise TypeError("images must be a uint8 numpy array [N, H, W, C], got "
                            f"{getattr(images, 'dtype', type(images))} "
                            f"{getattr(images, 'shape', '')}")
        state = np.ascontiguousarray(state, dtype=np.float32)
        if state.ndim != 2 or len(state) != len(images):
            raise ValueError(f"state must be [N={len(images)}, S], got {state.shape}")
        self.images, self.state = images, state
        self.layout = ImageObsLayout(tuple(int(d) for d in images.shape[1:]), state.shape[1])

    def __len__(self) -> int:
        return len(self.images)

    @property
    def shape(self) -> tuple[int, int]:
        """The shape of the float32 array this store stands for."""
        return len(self), self.layout.size

    def take(self, index: np.ndarray) -> np.ndarray:
        """Rows ``index`` (an int array of any shape) as float32 ``[*index.shape, size]``."""
        index = np.asarray(index)
        return self.layout.join(self.images[index], self.state[index])
