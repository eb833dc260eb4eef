"""How far a stochastic base's samples for one observation lie apart: is its randomness used?

    .venv/bin/python benchmarks/sample_spread.py pusht-keypoints-cvae-standard-prior \
        pusht-keypoints-cvae

For each base: ``--samples`` chunks for each of the start states of ``--episodes`` PushT
episodes (seeds ``--seed`` …, the observation history repeating the first observation, as at
an episode's start), and the mean distance in px of a sample's action from the mean of that
observation's samples — over the whole chunk, at its first step and at its last. A CVAE whose
latent collapsed gives ~1 px (its samples are one chunk); BID needs more.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import tas_sb3
from tas_sb3.chunking import sample_chunks


def spread(policy, obs: np.ndarray, samples: int) -> np.ndarray:
    """Mean px from the samples' mean at each chunk step, ``[l]``."""
    history = np.repeat(obs[:, None], policy.obs_horizon, axis=1)
    chunks = sample_chunks(policy, history, samples)  # [B, samples, l, action_dim]
    return np.linalg.norm(chunks - chunks.mean(1, keepdims=True), axis=-1).mean(axis=(0, 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="+", help="shipped names or checkpoint folders")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=300000)
    parser.add_argument("--samples", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = gym.make("tas_sb3/PushT-v0", obs_type="keypoints")
    obs = np.stack([env.reset(seed=args.seed + i)[0] for i in range(args.episodes)])
    for name in args.policies:
        torch.manual_seed(0)
        by_step = spread(tas_sb3.load_chunking_policy(name), obs, args.samples)
        print(f"{name}: {args.samples} samples lie {by_step.mean():.1f} px from their mean "
              f"(first step {by_step[0]:.1f}, last {by_step[-1]:.1f}; {args.episodes} start "
              f"states, seeds {args.seed}…)")


if __name__ == "__main__":
    main()
