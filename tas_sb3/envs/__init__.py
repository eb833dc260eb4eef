"""Environments shipped with tas-sb3, registered with gymnasium on ``import tas_sb3``."""

import gymnasium

from tas_sb3.envs.pusht import PushTEnv

__all__ = ["PushTEnv"]

if "tas_sb3/PushT-v0" not in gymnasium.registry:
    gymnasium.register(
        id="tas_sb3/PushT-v0",
        entry_point="tas_sb3.envs.pusht:PushTEnv",
        max_episode_steps=300,
    )

# A toy for tests and examples of TAS: a scripted chunking policy and an env that rewards one
# candidate index (see tas_sb3.envs.toy).
if "tas_sb3/ChunkPositionToy-v0" not in gymnasium.registry:
    gymnasium.register(id="tas_sb3/ChunkPositionToy-v0",
                       entry_point="tas_sb3.envs.toy:ChunkPositionEnv")
