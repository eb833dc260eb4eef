"""Wrap a policy of your own as a TAS base: five members, no base class needed.

Here the "policy" is a hand-written controller that heads for the PushT goal in a straight
line; any torch module, LeRobot policy or function of the observation history works the same.
"""

import numpy as np

from tas_sb3.chunking import check_chunking_policy
from tas_sb3.executors import OpenLoopExecutor


class StraightToGoal:
    obs_horizon = 1        # c: reads the latest observation only
    horizon = 16           # l: actions per chunk
    action_dim = 2
    is_stochastic = False

    def predict_chunk(self, obs_history):
        agent = np.asarray(obs_history)[:, -1, 18:20]                 # [B, 2] agent x, y
        steps = np.linspace(1 / self.horizon, 1, self.horizon)[None, :, None]
        goal = np.array([256.0, 256.0])
        return (agent[:, None] + steps * (goal - agent[:, None])).astype(np.float32)


if __name__ == "__main__":
    policy = StraightToGoal()
    check_chunking_policy(policy)                                     # names what is missing
    executor = OpenLoopExecutor(policy, n_action_steps=8)
    executor.reset(n_envs=4)
    obs = np.random.default_rng(0).uniform(0, 512, size=(4, 20))
    print(executor.act(obs, episode_start=np.ones(4, dtype=bool)))   # [4, 2] actions
