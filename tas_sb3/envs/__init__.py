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

# MuJoCo assembly tasks (FurnitureBench analogues: one_leg, lamp, round_table) and their noisy
# variants (paper Table I noise on the observation); 10 Hz control.
# The time limits are the specs' max_episode_steps (a test checks they agree).
ASSEMBLY_IDS = {"PegInsertion": ("peg-insertion", 200), "PegAndCap": ("peg-and-cap", 400),
                "TwoPegs": ("two-pegs", 400)}
for _name, (_task, _steps) in ASSEMBLY_IDS.items():
    for _id, _entry in ((f"tas_sb3/{_name}-v0", "tas_sb3.envs.assembly:AssemblyEnv"),
                        (f"tas_sb3/{_name}Noisy-v0", "tas_sb3.envs.assembly:make_noisy")):
        if _id not in gymnasium.registry:
            gymnasium.register(id=_id, entry_point=_entry, max_episode_steps=_steps,
                               kwargs={"task": _task})
