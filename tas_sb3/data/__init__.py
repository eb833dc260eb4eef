"""Episode datasets: the Diffusion-Policy zarr reader and the bundled PushT demonstrations."""

from tas_sb3.data.pusht import EpisodeDataset, export_pusht_lowdim, load_pusht_demos
from tas_sb3.data.zarr_replay import ReplayBuffer

__all__ = ["EpisodeDataset", "ReplayBuffer", "export_pusht_lowdim", "load_pusht_demos"]
