"""Why a base fails an assembly task: grasp, and where the part ends relative to its socket.

    .venv/bin/python benchmarks/probe_assembly_failures.py peg-insertion-diffusion \
        --episodes 20 --sampler-steps 10 50

Runs the base open-loop (8 actions per chunk) on ``--episodes`` seeded episodes of its task
(``--task`` overrides it; seeds ``--seed`` …) and prints, per sampler step count (diffusion bases
only), the successes and, for each failure, whether the part was held at the end and the
horizontal offset of the first stage's part from its target (true positions) in mm. A plain
loop, one env, torch seeded.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tas_sb3.chunking import load_chunking_policy
from tas_sb3.envs.assembly import AssemblyEnv, get_spec, make_noisy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", help="shipped checkpoint name or folder")
    parser.add_argument("--task", help="assembly task (default: the base's own)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=300_000)
    parser.add_argument("--sampler-steps", type=int, nargs="*", default=[])
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = load_chunking_policy(args.base)
    task = args.task or policy.metadata["task"]
    spec = get_spec(task.removesuffix("-noisy"))
    env = make_noisy(spec) if task.endswith("-noisy") else AssemblyEnv(spec)
    stage = spec.stages[0]
    for steps in args.sampler_steps or [None]:
        if steps is not None:
            policy.config.num_inference_steps = steps
        torch.manual_seed(0)
        successes, failures = 0, []
        for seed in range(args.seed, args.seed + args.episodes):
            obs, _ = env.reset(seed=seed)
            history, info = [obs] * policy.obs_horizon, {}
            for t in range(spec.max_episode_steps):       # the task's cap, as the runner has it
                if t % 8 == 0:
                    chunk = policy.predict_chunk(np.stack(history[-policy.obs_horizon:])[None])[0]
                obs, _, terminated, truncated, info = env.step(chunk[t % 8])
                history.append(obs)
                if terminated or truncated:
                    break
            if info["is_success"]:
                successes += 1
                continue
            state = env.unwrapped          # true positions, not the (noisy) observation
            part, target = state.pos(stage.part), state.pos(stage.target)
            failures.append(f"{seed}: held {bool(info['grasped'])}, "
                            f"off {1e3 * np.linalg.norm(part[:2] - target[:2]):.1f} mm")
        label = f"{steps} sampler steps" if steps is not None else "base"
        print(f"{args.base} on {task}, {label}: {successes}/{args.episodes} succeed", flush=True)
        for line in failures:
            print("   ", line, flush=True)


if __name__ == "__main__":
    main()
