"""Steps per second of tas_sb3/PushT-v0 per observation type, against bare pymunk physics.

The bare loop is the floor any faithful PushT pays: the same scene and actions, 10 substeps with
the PD rule in plain floats, and nothing else (no observation, reward or wrappers). Run it on one
core, e.g. ``taskset -c 0 python benchmarks/bench_pusht.py``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import pymunk

import tas_sb3  # noqa: F401  (registers tas_sb3/PushT-v0)
from tas_sb3.data import load_pusht_demos
from tas_sb3.envs.pusht_geometry import BAR_BOX, BLOCK_CENTER_OF_GRAVITY, STEM_BOX


def _box(b: tuple[float, float, float, float]) -> list[tuple[float, float]]:
    return [(b[0], b[2]), (b[1], b[2]), (b[1], b[3]), (b[0], b[3])]


def bare_physics(actions: np.ndarray, episode: int = 300) -> float:
    """Steps/s of the PushT scene in pymunk alone, reset every ``episode`` steps."""
    start, n = time.perf_counter(), 0
    for first in range(0, len(actions), episode):
        space = pymunk.Space()
        space.damping, space.iterations = 0.0, 10
        for a, b in (((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)),
                     ((5, 506), (506, 506))):
            space.add(pymunk.Segment(space.static_body, a, b, 2))
        agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        agent.position = (256.0, 400.0)
        block = pymunk.Body(1.0, 3000.0)
        space.add(agent, pymunk.Circle(agent, 15), block, pymunk.Poly(block, _box(BAR_BOX)),
                  pymunk.Poly(block, _box(STEM_BOX)))
        block.center_of_gravity = BLOCK_CENTER_OF_GRAVITY
        block.position = (256.0, 300.0)
        px, py = agent.position
        vx = vy = 0.0
        for tx, ty in actions[first:first + episode].tolist():
            for _ in range(10):
                vx += (100.0 * (tx - px) + 20.0 * (0.0 - vx)) * 0.01
                vy += (100.0 * (ty - py) + 20.0 * (0.0 - vy)) * 0.01
                agent.velocity = (vx, vy)
                space.step(0.01)
                px += vx * 0.01
                py += vy * 0.01
            n += 1
    return n / (time.perf_counter() - start)


def env_rate(obs_type: str, actions: np.ndarray, seed: int = 0) -> float:
    """Steps/s of ``gym.make("tas_sb3/PushT-v0", obs_type=...)`` under random actions."""
    env = gym.make("tas_sb3/PushT-v0", obs_type=obs_type)
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def replay_rate(obs_type: str, n_steps: int) -> float:
    """Steps/s replaying the demonstrations, where the block is pushed in half the steps."""
    demos = load_pusht_demos()
    env = gym.make("tas_sb3/PushT-v0", obs_type=obs_type)
    done, start = 0, time.perf_counter()
    for e in range(demos.n_episodes):
        ep = demos.episode(e)
        env.reset(options={"reset_to_state": ep["state"][0]})
        for action in ep["action"][: n_steps - done]:
            env.step(action)
        done += min(len(ep["action"]), n_steps - done)
        if done >= n_steps:
            break
    return done / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-steps", type=int, default=20_000, help="steps per measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best kept)")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    actions = rng.uniform(0, 512, size=(args.n_steps, 2)).astype(np.float32)
    workloads = {"bare pymunk physics": lambda: bare_physics(actions)}
    for obs_type in ("state", "keypoints", "pixels", "pixels_agent_pos"):
        workloads[f"{obs_type} (random actions)"] = (
            lambda o=obs_type: env_rate(o, actions, args.seed))
    for obs_type in ("state", "pixels"):
        workloads[f"{obs_type} (demo replay)"] = lambda o=obs_type: replay_rate(o, args.n_steps)
    # Interleaved rounds, best of each: a busy machine slows single runs, never speeds them up.
    best = dict.fromkeys(workloads, 0.0)
    for _ in range(args.rounds):
        for name, run in workloads.items():
            best[name] = max(best[name], run())
    bare = best["bare pymunk physics"]
    print(f"{'workload':<34}{'steps/s':>10}{'× bare':>9}")
    for name, rate in best.items():
        print(f"{name:<34}{rate:>10,.0f}{rate / bare:>9.2f}")

if __name__ == "__main__":
    main()
