"""Control steps per second of the MuJoCo assembly tasks against the bare ``mj_step`` loop of the
same model, measured side by side in one run (goal: env ≥ 0.5× bare).

Both replay the same scripted-demonstrator episodes: the env through ``gym.make`` (time limit,
observation, subtask checks, contact scan for ``grasped``), the bare loop as ``substeps`` calls
of ``mujoco.mj_step`` per control step with the same mocap targets and finger controls and
nothing else. Run it on one core of an idle machine, e.g.
``taskset -c 0 python benchmarks/bench_mujoco.py``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

import tas_sb3  # noqa: F401  (registers the env ids)
from tas_sb3.envs import ASSEMBLY_IDS
from tas_sb3.envs.assembly import AssemblyEnv, ScriptedAssembler


def record(task: str, episodes: int) -> list[tuple[int, np.ndarray]]:
    """(seed, actions) of scripted episodes."""
    env, demo = AssemblyEnv(task), ScriptedAssembler(task)
    out = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        demo.reset(seed)
        actions = []
        for _ in range(env.task.max_episode_steps):
            actions.append(demo.act(obs))
            obs, _, terminated, _, _ = env.step(actions[-1])
            if terminated:
                break
        out.append((seed, np.asarray(actions)))
    return out


def env_rate(env_id: str, episodes: list[tuple[int, np.ndarray]]) -> float:
    env = gym.make(env_id)
    n, start = 0, time.perf_counter()
    for seed, actions in episodes:
        env.reset(seed=seed)
        for a in actions:
            env.step(a)
        n += len(actions)
    return n / (time.perf_counter() - start)


def bare_rate(task: str, episodes: list[tuple[int, np.ndarray]]) -> float:
    """The same model stepped by ``mj_step`` alone (the env's reset puts the scene in place)."""
    env = AssemblyEnv(task)
    model, data, substeps = env.model, env.data, env.substeps
    elapsed, n = 0.0, 0
    for seed, actions in episodes:
        env.reset(seed=seed)
        start = time.perf_counter()
        for a in actions:
            mocap = data.mocap_pos[0]
            goal = mocap + np.clip(a[:3] - mocap, -env.max_step, env.max_step)
            data.ctrl[:] = 0.02 * (a[3] + 1.0)
            data.mocap_pos[0] = goal
            for _ in range(substeps):
                mujoco.mj_step(model, data)
        elapsed += time.perf_counter() - start
        n += len(actions)
    return n / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=10, help="scripted episodes per task")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many timings")
    args = parser.parse_args()
    print(f"mujoco {mujoco.__version__}; best of {args.repeats}, {args.episodes} episodes each")
    print(f"{'env':<28} {'env steps/s':>12} {'bare steps/s':>13} {'ratio':>7}")
    for name, (task, _) in ASSEMBLY_IDS.items():
        episodes = record(task, args.episodes)
        for env_id in (f"tas_sb3/{name}-v0", f"tas_sb3/{name}Noisy-v0"):
            env = max(env_rate(env_id, episodes) for _ in range(args.repeats))
            bare = max(bare_rate(task, episodes) for _ in range(args.repeats))
            print(f"{env_id:<28} {env:>12,.0f} {bare:>13,.0f} {env / bare:>6.2f}×")


if __name__ == "__main__":
    main()
