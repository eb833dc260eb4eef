"""tas-sb3: Temporal Action Selection for action-chunking policies, on Stable-Baselines3.

Importing the package registers its environments with gymnasium (``tas_sb3/PushT-v0``, ...).
"""

from tas_sb3 import envs as _envs  # noqa: F401  (gymnasium registrations)
from tas_sb3.chunking import ChunkingPolicy, MinMaxNormalizer
from tas_sb3.data import ReplayBuffer, load_pusht_demos

__version__ = "0.1.0"

__all__ = ["ChunkingPolicy", "MinMaxNormalizer", "ReplayBuffer", "__version__", "load_pusht_demos"]
