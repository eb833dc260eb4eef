"""Environments shipped with tas-sb3, registered with gymnasium on ``import tas_sb3``."""

import gymnasium

# A toy for tests and examples of TAS: a scripted chunking policy and an env that rewards one
# candidate index (see tas_sb3.envs.toy).
gymnasium.register(id="tas_sb3/ChunkPositionToy-v0",
                   entry_point="tas_sb3.envs.toy:ChunkPositionEnv")
