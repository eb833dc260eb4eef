"""The PushT human demonstrations (Diffusion Policy's release, MIT licence).

The low-dimensional part — states, keypoints, actions, contact counts and episode ends of all 206
demonstrations — ships inside the package (``assets/pusht_demos_lowdim.npz``), so that training a
keypoint base policy works offline. The images stay in the original zarr store:
:func:`load_pusht_image_demos` streams them from a path into uint8.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from tas_sb3.data.image_obs import PUSHT_IMAGE_LAYOUT, ImageObsStore
from tas_sb3.data.zarr_replay import ReplayBuffer

__all__ = ["LOWDIM_KEYS", "EpisodeDataset", "export_pusht_lowdim", "load_pusht_demos",
           "load_pusht_image_demos"]

LOWDIM_KEYS = ("state", "keypoint", "action", "n_contacts")
_ASSET = "pusht_demos_lowdim.npz"


@dataclass(frozen=True)
class EpisodeDataset:
    """Concatenated episodes: ``arrays[key]`` has one row per step, ``episode_ends`` exclusive."""

    arrays: dict[str, np.ndarray]
    episode_ends: np.ndarray

    def __post_init__(self) -> None:
        n = int(self.episode_ends[-1])
        for key, value in self.arrays.items():
            if value.shape[0] != n:
                raise ValueError(f"array '{key}' has {value.shape[0]} rows, episode_ends says {n}")

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self.arrays:
            raise KeyError(f"dataset has no '{key}'; available: {sorted(self.arrays)}")
        return self.arrays[key]

    def episode(self, index: int) -> dict[str, np.ndarray]:
        start, end = self.episode_starts[index], self.episode_ends[index]
        return {k: v[start:end] for k, v in self.arrays.items()}


def load_pusht_demos(path: str | Path | None = None) -> EpisodeDataset:
    """The 206 PushT demonstrations, low-dimensional keys only.

    :param path: ``None`` for the bundled copy; a ``.zarr`` replay buffer or an ``.npz`` written
        by :func:`export_pusht_lowdim` to read another copy.
    :return: an :class:`EpisodeDataset` with ``state (N,5)``, ``keypoint (N,9,2)``,
        ``action (N,2)`` and ``n_contacts (N,1)``, all float32.
    """
    if path is None:
        with resources.files("tas_sb3.data").joinpath("assets", _ASSET).open("rb") as f:
            return _from_npz(np.load(f))
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"PushT demonstrations not found: {path}")
    if path.suffix == ".npz":
        return _from_npz(np.load(path))
    buf = ReplayBuffer(path)
    missing = [k for k in LOWDIM_KEYS if k not in buf.keys]
    if missing:
        raise KeyError(f"{path} lacks data/{missing}; PushT demos need {list(LOWDIM_KEYS)}")
    return EpisodeDataset({k: buf[k].astype(np.float32) for k in LOWDIM_KEYS}, buf.episode_ends)


def load_pusht_image_demos(path: str | Path) -> tuple[ImageObsStore, EpisodeDataset]:
    """The PushT demonstrations with their images, read from Diffusion Policy's zarr store.

    :param path: the ``.zarr`` replay buffer (``pusht_cchi_v7_replay.zarr``).
    :return: the image observations (``PUSHT_IMAGE_LAYOUT``: the 96 × 96 RGB frame, streamed
        block by block into uint8, and the agent x, y) and the low-dim keys as
        :func:`load_pusht_demos` gives them.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"PushT image demonstrations not found: {path} (Diffusion "
                                "Policy's pusht_cchi_v7_replay.zarr)")
    buf = ReplayBuffer(path)
    missing = [k for k in ("img", *LOWDIM_KEYS) if k not in buf.keys]
    if missing:
        raise KeyError(f"{path} lacks data/{missing}; PushT image demos need "
                       f"{['img', *LOWDIM_KEYS]}")
    shape = tuple(buf.array("img").shape[1:])
    if shape != PUSHT_IMAGE_LAYOUT.image_shape:
        raise ValueError(f"{path}: data/img holds {shape} frames, PushT's are "
                         f"{PUSHT_IMAGE_LAYOUT.image_shape}")
    lowdim = EpisodeDataset({k: buf[k].astype(np.float32) for k in LOWDIM_KEYS},
                            buf.episode_ends)
    return ImageObsStore(buf.read_uint8("img"), lowdim["state"][:, :2]), lowdim


def export_pusht_lowdim(zarr_path: str | Path, out_path: str | Path) -> Path:
    """Write the low-dim keys of a PushT replay buffer to a compressed ``.npz`` (the asset)."""
    ds = load_pusht_demos(zarr_path)
    out_path = Path(out_path)
    np.savez_compressed(out_path, episode_ends=ds.episode_ends, **ds.arrays)
    return out_path


def _from_npz(npz) -> EpisodeDataset:
    missing = [k for k in (*LOWDIM_KEYS, "episode_ends") if k not in npz.files]
    if missing:
        raise KeyError(f"npz lacks {missing}; PushT demos need {[*LOWDIM_KEYS, 'episode_ends']}")
    return EpisodeDataset({k: npz[k] for k in LOWDIM_KEYS}, npz["episode_ends"].astype(np.int64))
