"""tas-sb3: Temporal Action Selection for action-chunking policies, on Stable-Baselines3.

Importing the package registers its environments with gymnasium (``tas_sb3/PushT-v0``,
``tas_sb3/PegInsertion-v0``, ...) and its policy names with SB3 (``PPO("TASPolicy", env)``,
``"ResidualPolicy"``, ``"TASResidualPolicy"``, ``"FineTunePolicy"``).
"""

from tas_sb3 import envs as _envs  # noqa: F401  (gymnasium registrations)
from tas_sb3.chunking import ChunkingPolicy, MinMaxNormalizer, load_chunking_policy
from tas_sb3.data import (
    PUSHT_IMAGE_LAYOUT,
    ImageObsLayout,
    ImageObsStore,
    ReplayBuffer,
    load_pusht_demos,
    load_pusht_image_demos,
)
from tas_sb3.envs.sharded import ShardedVecEnv
from tas_sb3.finetune import register_finetune_policy
from tas_sb3.tas import (
    CandidateCache,
    CandidateFrame,
    ExplicitMLPSelectorPolicy,
    ImplicitMLPSelectorPolicy,
    ResidualPolicy,
    ResidualVecEnvWrapper,
    ResidualWrapper,
    TASPolicy,
    TASResidualPolicy,
    TASResidualVecEnvWrapper,
    TASVecEnvWrapper,
    TASWrapper,
    register_policies,
    register_residual_policies,
)
from tas_sb3.tas.agent import TASAgent, load_selector

__version__ = "0.1.0"

# "TASPolicy" & co. as policy names of PPO, A2C and MaskablePPO, as the envs are registered.
register_policies()
register_residual_policies()  # "ResidualPolicy", "TASResidualPolicy"
register_finetune_policy()  # "FineTunePolicy"

__all__ = ["PUSHT_IMAGE_LAYOUT", "CandidateCache", "CandidateFrame", "ChunkingPolicy",
           "ExplicitMLPSelectorPolicy", "ImageObsLayout", "ImageObsStore",
           "ImplicitMLPSelectorPolicy", "MinMaxNormalizer", "ReplayBuffer", "ResidualPolicy",
           "ResidualVecEnvWrapper", "ResidualWrapper", "ShardedVecEnv", "TASAgent", "TASPolicy",
           "TASResidualPolicy", "TASResidualVecEnvWrapper", "TASVecEnvWrapper", "TASWrapper",
           "__version__", "load_chunking_policy", "load_pusht_demos", "load_pusht_image_demos",
           "load_selector", "register_policies", "register_residual_policies"]
