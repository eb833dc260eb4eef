"""Reader for Diffusion Policy's replay-buffer zarr format.

A replay buffer is a zarr group with ``data/<key>`` arrays that concatenate all episodes along
axis 0 and ``meta/episode_ends`` holding the exclusive end index of each episode. Arrays are read
lazily: nothing is loaded until a slice is asked for, and images can be streamed chunk by chunk
as ``uint8`` instead of materialising gigabytes of float32.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

__all__ = ["ReplayBuffer"]


class ReplayBuffer:
    """Lazy view of a Diffusion-Policy replay-buffer zarr store.

    :param path: path to the ``.zarr`` directory.

    >>> buf = ReplayBuffer("pusht_cchi_v7_replay.zarr")      # doctest: +SKIP
    >>> buf.n_episodes, buf.keys                              # doctest: +SKIP
    (206, ('action', 'img', 'keypoint', 'n_contacts', 'state'))
    >>> buf.episode(0, keys=("state", "action"))["state"].shape  # doctest: +SKIP
    (161, 5)
    """

    def __init__(self, path: str | Path) -> None:
        import zarr

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"replay buffer not found: {self.path}")
        try:
            root = zarr.open_group(str(self.path), mode="r")
        except Exception as exc:  # zarr raises several types for a non-group path
            raise ValueError(f"{self.path} is not a zarr group: {exc}") from exc
        for group in ("data", "meta"):
            if group not in root:
                raise KeyError(f"{self.path} has no '{group}' group; a replay buffer needs "
                               "'data/<key>' arrays and 'meta/episode_ends'")
        if "episode_ends" not in root["meta"]:
            raise KeyError(f"{self.path} has no 'meta/episode_ends' array")
        self._data = root["data"]
        self.episode_ends = np.asarray(root["meta"]["episode_ends"][:], dtype=np.int64)
        if self.episode_ends.ndim != 1 or np.any(np.diff(self.episode_ends) <= 0):
            raise ValueError(f"{self.path}: meta/episode_ends must be strictly increasing")
        self.keys: tuple[str, ...] = tuple(sorted(self._data.array_keys()))
        n = int(self.episode_ends[-1]) if len(self.episode_ends) else 0
        for key in self.keys:
            if self._data[key].shape[0] != n:
                raise ValueError(f"{self.path}: data/{key} has {self._data[key].shape[0]} rows, "
                                 f"but episode_ends says {n}")

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_steps(self) -> int:
        return int(self.episode_ends[-1]) if self.n_episodes else 0

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]])

    def array(self, key: str):
        """The lazy zarr array ``data/<key>``."""
        if key not in self.keys:
            raise KeyError(f"{self.path} has no data/{key}; available keys: {list(self.keys)}")
        return self._data[key]

    def __getitem__(self, key: str) -> np.ndarray:
        """All rows of ``data/<key>`` as a numpy array (use :meth:`iter_chunks` for images)."""
        return np.asarray(self.array(key)[:])

    def episode_slice(self, index: int) -> slice:
        if not -self.n_episodes <= index < self.n_episodes:
            raise IndexError(f"episode {index} out of range for {self.n_episodes} episodes")
        index %= self.n_episodes
        start = 0 if index == 0 else int(self.episode_ends[index - 1])
        return slice(start, int(self.episode_ends[index]))

    def episode(self, index: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The rows of one episode for ``keys`` (all keys by default)."""
        sl = self.episode_slice(index)
        return {k: np.asarray(self.array(k)[sl]) for k in (keys or self.keys)}

    def iter_chunks(
        self, key: str, rows: int | None = None, dtype: np.dtype | type = np.uint8
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(start_row, block)`` over ``data/<key>``, each block converted to ``dtype``.

        Blocks follow the store's own chunking (or ``rows`` rows) so that peak memory stays at one
        block; a float 0–255 image array becomes ``uint8`` by rounding.
        """
        arr = self.array(key)
        rows = rows or arr.chunks[0]
        for start in range(0, arr.shape[0], rows):
            block = np.asarray(arr[start : start + rows])
            yield start, _convert(block, np.dtype(dtype))

    def read_uint8(self, key: str) -> np.ndarray:
        """All of ``data/<key>`` as one ``uint8`` array, filled block by block (see
        :meth:`iter_chunks`): a float32 image array is never held whole, so the peak is the
        uint8 result plus one block (PushT's images: 709 MB instead of 2.8 GB)."""
        arr = self.array(key)
        out = np.empty(arr.shape, dtype=np.uint8)
        for start, block in self.iter_chunks(key, dtype=np.uint8):
            out[start : start + len(block)] = block
        return out

    def read_rows(self, key: str, index: np.ndarray, dtype: np.dtype | type | None = None):
        """Rows ``index`` (any order) of ``data/<key>``, optionally converted to ``dtype``."""
        block = np.asarray(self.array(key).get_orthogonal_selection((np.asarray(index),)))
        return block if dtype is None else _convert(block, np.dtype(dtype))


def _convert(block: np.ndarray, dtype: np.dtype) -> np.ndarray:
    if dtype == np.uint8 and block.dtype != np.uint8:
        return np.clip(np.rint(block), 0, 255).astype(np.uint8)
    return block.astype(dtype, copy=False)
