"""The replay-buffer reader and the bundled PushT demonstrations."""

from pathlib import Path

import numpy as np
import pytest

from tas_sb3.data import ReplayBuffer, load_pusht_demos

ZARR = Path(__file__).resolve().parents[1].parent / "shared/data/pusht/pusht_cchi_v7_replay.zarr"
needs_zarr = pytest.mark.skipif(not ZARR.exists(), reason=f"{ZARR} not present")


def test_bundled_demos_shape():
    ds = load_pusht_demos()
    assert ds.n_episodes == 206
    assert ds["state"].shape == (25650, 5)
    assert ds["keypoint"].shape == (25650, 9, 2)
    assert ds["action"].shape == (25650, 2)
    assert ds.episode_ends[-1] == 25650
    lengths = np.diff(np.concatenate([[0], ds.episode_ends]))
    assert lengths.min() == 49 and lengths.max() == 246 and np.median(lengths) == 122


@needs_zarr
def test_bundled_equals_zarr():
    ds = load_pusht_demos()
    buf = ReplayBuffer(ZARR)
    assert buf.n_episodes == 206
    np.testing.assert_array_equal(buf.episode_ends, ds.episode_ends)
    for key in ("state", "keypoint", "action", "n_contacts"):
        np.testing.assert_array_equal(buf[key], ds[key])
    ep = buf.episode(3, keys=("state",))
    np.testing.assert_array_equal(ep["state"], ds.episode(3)["state"])


@needs_zarr
def test_images_stream_as_uint8():
    buf = ReplayBuffer(ZARR)
    start, block = next(buf.iter_chunks("img"))
    assert start == 0 and block.dtype == np.uint8 and block.shape[1:] == (96, 96, 3)
    raw = np.asarray(buf.array("img")[: len(block)])
    assert np.abs(block.astype(np.float32) - raw).max() <= 0.5
    rows = buf.read_rows("img", np.array([5, 2]), dtype=np.uint8)
    np.testing.assert_array_equal(rows[1], block[2])


def test_bad_paths_and_keys(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        ReplayBuffer(tmp_path / "missing.zarr")
    with pytest.raises(FileNotFoundError, match="not found"):
        load_pusht_demos(tmp_path / "missing.zarr")
    import zarr

    root = zarr.open_group(str(tmp_path / "bad.zarr"), mode="w")
    root.create_group("data")
    with pytest.raises(KeyError, match="meta"):
        ReplayBuffer(tmp_path / "bad.zarr")
    np.savez(tmp_path / "bad.npz", state=np.zeros((3, 5)))
    with pytest.raises(KeyError, match="keypoint"):
        load_pusht_demos(tmp_path / "bad.npz")


@needs_zarr
def test_missing_key_is_named():
    buf = ReplayBuffer(ZARR)
    with pytest.raises(KeyError, match="no data/velocity"):
        buf.array("velocity")
