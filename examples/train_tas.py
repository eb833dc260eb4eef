"""Train a TAS selector over a frozen chunking policy with the Python API, then score it
against its base run open-loop on the same seeded episodes.

Run: ``python examples/train_tas.py [env_steps] [episodes]`` (default 200,000 and 100: minutes
on a laptop CPU). ``tas-sb3 train`` does the same with run folders, checkpoints, periodic
evaluation and a warm start; the shipped ``pusht-keypoints-mlp-tas`` trained 22M env steps.
"""

import sys

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import tas_sb3  # noqa: F401  (registers the envs and "TASPolicy")
from tas_sb3 import TASVecEnvWrapper, load_chunking_policy
from tas_sb3.evaluation import evaluate
from tas_sb3.executors import OpenLoopExecutor, TASExecutor


def make_env() -> gym.Env:
    return gym.make("tas_sb3/PushT-v0", obs_type="keypoints")


if __name__ == "__main__":
    env_steps = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
    episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    base = load_chunking_policy("pusht-keypoints-mlp")     # or any object with predict_chunk()
    # One batched predict_chunk call per step for all envs; sparse reward: success only.
    env = TASVecEnvWrapper(DummyVecEnv([make_env] * 16), base, k=8, sparse_reward=True)
    # Candidates as offsets from the agent (obs entries 18, 19), 25 px per unit: in absolute
    # coordinates the k candidates differ too little for the selector to tell them apart.
    frame = env.candidate_frame((18, 19), scale=25.0)
    model = PPO("TASPolicy", env, n_steps=128, batch_size=1024, n_epochs=4, seed=0,
                policy_kwargs={"candidate_frame": frame}, device="cpu")
    model.learn(env_steps)

    # Both executors on the same episodes (seeds 300000, 300001, ...), through the one runner.
    obs_space, act_space = make_env().observation_space, make_env().action_space
    for executor in (OpenLoopExecutor(base, n_action_steps=8),
                     TASExecutor(model, base, obs_space, act_space, k=8)):
        s = evaluate(executor, make_env, episodes, n_envs=min(50, episodes), base_seed=300_000,
                     progress=False).summary()
        print(f"{executor.name:>10}: {100 * s['success_rate']:.1f}% "
              f"[{100 * s['success_ci_low']:.1f}, {100 * s['success_ci_high']:.1f}] over "
              f"{episodes} episodes, mean max coverage {s['mean_max_coverage']:.3f}")
