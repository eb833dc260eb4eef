"""How far apart the k candidates TAS chooses among lie, along the selector's own rollouts.

    .venv/bin/python benchmarks/candidate_spread.py pusht-keypoints-mlp-tas \
        pusht-keypoints-diffusion-tas --episodes 100 --seed 300000

For each selector: its first episode in each of ``--episodes`` PushT envs (seeds ``--seed`` …),
argmax selection as in evaluation. At every step the valid candidates (env units, px) give a
spread: the mean distance of a candidate from the candidates' mean. Reported over all steps,
over the steps of successful and of failed episodes, and as the share of steps where the
candidates lie within 1 px of their mean (nothing to choose between). Early steps of an episode,
with fewer than k candidates, count with the ones they have; the first step (one) is skipped.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

import tas_sb3


def spread(candidates: np.ndarray, mask: np.ndarray) -> float:
    """Mean distance of the valid candidates (``[k, A]``, ``mask`` ``[k]`` bool) from their
    mean."""
    valid = candidates[mask]
    return float(np.linalg.norm(valid - valid.mean(0), axis=-1).mean())


def rollout_spreads(name: str, episodes: int, seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    """The candidates' spread (px) at each step of each env's first episode, and whether
    each of those episodes succeeded (``[episodes]``)."""
    agent = tas_sb3.load_selector(name)
    venv = DummyVecEnv([agent.make_env] * episodes)
    venv.seed(seed)
    tas = agent.wrap(venv)
    normalizer = tas.engine.normalizer
    obs = tas.reset()
    live = np.ones(episodes, dtype=bool)
    spreads: list[list[float]] = [[] for _ in range(episodes)]
    success = np.zeros(episodes, dtype=bool)
    torch.manual_seed(0)
    while live.any():
        mask = obs["mask"] > 0.5
        cands = obs["candidates"]
        if normalizer is not None:
            cands = normalizer.unnormalize(cands)
        for e in np.flatnonzero(live & (mask.sum(1) > 1)):
            spreads[e].append(spread(cands[e], mask[e]))
        actions, _ = agent.model.predict(obs, deterministic=True)
        obs, _, dones, infos = tas.step(actions)
        for e in np.flatnonzero(live & dones):
            success[e] = bool(infos[e].get("is_success", False))
            live[e] = False
    tas.close()
    return [np.asarray(s) for s in spreads], success


def mean(x: np.ndarray) -> float:
    """The mean of ``x``; NaN when it is empty (no failed episodes, say)."""
    return float(x.mean()) if len(x) else float("nan")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("selectors", nargs="+", help="shipped selector names or run folders")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=300000)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{args.episodes} episodes per selector, seeds {args.seed}…; spread: mean px of a "
          "valid candidate from the candidates' mean")
    for name in args.selectors:
        per_episode, success = rollout_spreads(name, args.episodes, args.seed)
        by_step = np.concatenate(per_episode)
        won = np.repeat(success, [len(s) for s in per_episode])
        print(f"{name}: success {success.mean():.1%}; spread {mean(by_step):.2f} px (median "
              f"{np.median(by_step):.2f}) over {len(by_step)} steps, {mean(by_step[won]):.2f} "
              f"in successful episodes and {mean(by_step[~won]):.2f} in failed ones; within 1 "
              f"px at {mean(by_step < 1.0):.1%} of steps ({mean(by_step[won] < 1.0):.1%} / "
              f"{mean(by_step[~won] < 1.0):.1%})")


if __name__ == "__main__":
    main()
