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

# MuJoCo peg insertion (the FurnitureBench one_leg analogue) and its noisy variant (paper
# Table I noise on the observation); 200 control steps at 10 Hz.
for _id, _entry in (("tas_sb3/PegInsertion-v0", "tas_sb3.envs.insertion:PegInsertionEnv"),
                    ("tas_sb3/PegInsertionNoisy-v0",
                     "tas_sb3.envs.insertion:make_noisy_peg_insertion")):
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry, max_episode_steps=200)
