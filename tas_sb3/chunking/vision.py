"""A small CNN image encoder trained from scratch, with random-crop augmentation.

Diffusion Policy's image PushT encoder is a ResNet-18 with GroupNorm and spatial softmax; on
two CPU cores a 4-layer version of the same idea is what trains in minutes: 3 × 3 convolutions
(the first two with stride 2), GroupNorm and GELU after each, a spatial softmax that turns
every channel of the last map into the expected (x, y) of its activation (a keypoint), and a
linear layer over those keypoints. Random crops of the input (Diffusion Policy: 84 of 96) are
the augmentation at train time; at eval time the centre crop is taken, so that a policy sees
images of one size in both modes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["ImageEncoder", "SpatialSoftmax", "check_encoder", "crop_images", "image_features"]


def crop_images(images: torch.Tensor, size: int, random: bool,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """``size × size`` crops of ``images [N, H, W, C]``: one random offset per image, or the
    centre (offset ``(H − size) // 2``) for all."""
    n, h, w = images.shape[:3]
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds the {h} × {w} images")
    if size == h == w:
        return images
    if not random:
        top, left = (h - size) // 2, (w - size) // 2
        return images[:, top:top + size, left:left + size]
    top = torch.randint(h - size + 1, (n, 1, 1), generator=generator)
    left = torch.randint(w - size + 1, (n, 1, 1), generator=generator)
    offsets = torch.arange(size)
    rows, cols = top + offsets[None, :, None], left + offsets[None, None, :]
    return images[torch.arange(n)[:, None, None], rows, cols]


class SpatialSoftmax(nn.Module):
    """``[N, C, H, W]`` -> ``[N, 2C]``: per channel, the softmax-weighted mean (x, y) in [-1, 1]."""

    def __init__(self, height: int, width: int) -> None:
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width),
                                indexing="ij")
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], 1),
                             persistent=False)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        n, c = features.shape[:2]
        attention = torch.softmax(features.reshape(n, c, -1), dim=-1)
        return (attention @ self.grid).reshape(n, 2 * c)


class ImageEncoder(nn.Module):
    """``[N, H, W, C]`` images in [-1, 1] -> ``[N, out_dim]`` features.

    :param image_shape: ``(H, W, C)`` of the input.
    :param channels: output channels of each 3 × 3 convolution (the first two have stride 2).
    :param out_dim: size of the features.
    :param crop_size: side of the square crop (random in training, centre in eval); ``None``
        keeps the whole image.
    """

    def __init__(self, image_shape: Sequence[int], channels: Sequence[int], out_dim: int,
                 crop_size: int | None = None) -> None:
        super().__init__()
        h, w, c_in = image_shape
        self.crop_size = crop_size
        side_h, side_w = (crop_size, crop_size) if crop_size is not None else (h, w)
        layers: list[nn.Module] = []
        for i, c_out in enumerate(channels):
            stride = 2 if i < 2 else 1
            layers += [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1),
                       nn.GroupNorm(math.gcd(8, c_out), c_out), nn.GELU()]
            c_in = c_out
            if stride == 2:
                side_h, side_w = (side_h + 1) // 2, (side_w + 1) // 2
        self.convs = nn.Sequential(*layers)
        self.keypoints = SpatialSoftmax(side_h, side_w)
        self.out = nn.Linear(2 * c_in, out_dim)

    def forward(self, images: torch.Tensor,
                generator: torch.Generator | None = None) -> torch.Tensor:
        """Features of ``images``; ``generator`` draws the random crops of training mode."""
        if self.crop_size is not None:
            images = crop_images(images, self.crop_size, random=self.training,
                                 generator=generator)
        x = self.convs(images.permute(0, 3, 1, 2).contiguous())
        return self.out(self.keypoints(x))


def check_encoder(owner: object, channels: Sequence[int], out_dim: int,
                  crop_size: int | None, image_shape: Sequence[int] | None) -> tuple[int, ...]:
    """Validate the encoder fields of a config (the crop against ``image_shape`` when there is
    one); returns ``channels`` as a tuple."""
    name = type(owner).__name__
    channels = tuple(channels)
    if len(channels) < 2 or any(isinstance(c, bool) or not isinstance(c, int) or c < 1
                                for c in channels):
        raise ValueError(f"{name}.encoder_channels must be at least two positive ints, "
                         f"got {channels!r}")
    if isinstance(out_dim, bool) or not isinstance(out_dim, int) or out_dim < 1:
        raise ValueError(f"{name}.image_features must be a positive int, got {out_dim!r}")
    largest = min(image_shape[:2]) if image_shape is not None else crop_size
    if crop_size is not None and (isinstance(crop_size, bool) or not isinstance(crop_size, int)
                                  or not 1 <= crop_size <= largest):
        images = f" for {tuple(image_shape)} images" if image_shape is not None else ""
        raise ValueError(f"{name}.crop_size must be None or a positive int no larger than the "
                         f"images{images}, got {crop_size!r}")
    return channels


def image_features(encoder: ImageEncoder, images: torch.Tensor) -> torch.Tensor:
    """``[B, c, H, W, C]`` -> ``[B, c·out_dim]``: each frame of a history encoded alike."""
    b, c = images.shape[:2]
    return encoder(images.reshape(b * c, *images.shape[2:])).reshape(b, -1)
