"""Episode datasets: the Diffusion-Policy zarr reader, the bundled PushT demonstrations and
flat image observations."""

from tas_sb3.data.image_obs import PUSHT_IMAGE_LAYOUT, ImageObsLayout, ImageObsStore
from tas_sb3.data.pusht import (
    EpisodeDataset,
    export_pusht_lowdim,
    load_pusht_demos,
    load_pusht_image_demos,
)
from tas_sb3.data.zarr_replay import ReplayBuffer

__all__ = ["PUSHT_IMAGE_LAYOUT", "EpisodeDataset", "ImageObsLayout", "ImageObsStore",
           "ReplayBuffer", "export_pusht_lowdim", "load_pusht_demos", "load_pusht_image_demos"]
