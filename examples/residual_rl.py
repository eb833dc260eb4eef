"""Residual RL on top of a frozen chunking policy, and on top of a trained TAS selector.

Run: ``python examples/residual_rl.py [env_steps]`` (default 20,000: a smoke test of the API;
the comparison in docs/results.md trains millions of steps through ``tas-sb3 train``).
"""

import sys

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import tas_sb3  # noqa: F401  (registers the envs and "ResidualPolicy")
from tas_sb3 import ResidualVecEnvWrapper, load_chunking_policy, load_selector
from tas_sb3.evaluation import evaluate
from tas_sb3.tas.residual import ResidualExecutor


def make_env() -> gym.Env:
    return gym.make("tas_sb3/PushT-v0", obs_type="keypoints")


def main(steps: int = 20_000) -> None:
    base = load_chunking_policy("pusht-keypoints-mlp")
    # 1. Standard residual RL: the base runs open-loop (8 actions per chunk); the residual
    #    corrects every action by up to 0.1 in the base's normalized units.
    venv = ResidualVecEnvWrapper(DummyVecEnv([make_env] * 8), base, n_action_steps=8)
    model = PPO("ResidualPolicy", venv, n_steps=64, batch_size=256, device="cpu", seed=0)
    model.learn(steps)
    probe = make_env()
    executor = ResidualExecutor(model, base, venv.core.executor, probe.observation_space,
                                probe.action_space)
    print("residual on the base:", evaluate(executor, make_env, 4, progress=False).summary())

    # 2. TAS(frozen) + residual: a trained selector picks the base action every step.
    agent = load_selector("pusht-keypoints-mlp-tas")
    tas_venv = ResidualVecEnvWrapper(DummyVecEnv([make_env] * 8), base,
                                     executor=agent.executor())
    model = PPO("ResidualPolicy", tas_venv, n_steps=64, batch_size=256, device="cpu", seed=0)
    model.learn(steps)
    print("trained residual on TAS: done,", model.num_timesteps, "env steps")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20_000)
