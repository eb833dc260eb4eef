"""Throughput of TAS on PushT keypoints: rollout overhead, batching gain, PPO speed, memory.

    .venv/bin/python benchmarks/bench_tas.py [--base pusht-keypoints-mlp] [--steps 300]

All ratios are measured side by side in one run, single-threaded torch, ``DummyVecEnv``, in
CPU seconds of this process (the machine is shared; wall time would count other jobs):

1. TAS rollout (selector forward included) vs closed-loop rollout of the same base, 64 envs:
   both make one batched base call per step (goal ≤ 1.15×). Measured twice: executing
   candidate 0 (the closed-loop action, so both drive the same trajectories and the ratio is
   TAS's own cost), and executing the selector's choices (PushT's physics cost then depends on
   the behaviour too: pushing the block takes more contact solving than hovering).
2. ``TASVecEnvWrapper`` vs a ``DummyVecEnv`` of ``TASWrapper`` s, 64 envs (goal ≥ 5×), on PushT
   and on the toy env (whose step costs nothing, leaving the TAS machinery alone), and with a
   diffusion base (reported: on a CPU its denoiser is compute-bound).
3. PPO ``learn()`` env steps/s at 64 envs with the trainer's PPO settings, and with SB3's
   defaults for reference, all on one thread (goal ≥ 6,000); then in wall-clock time, with the
   envs in this process (``DummyVecEnv``) on one thread and with the gradient steps on the
   trainer's default ``update_threads`` (the envs wait meanwhile), in child processes
   (``SubprocVecEnv``, one per env), and in one worker process per CPU, each stepping a block
   of envs (``ShardedVecEnv``, the update on those threads too); and with 10 epochs of batch
   1024, the recipe of the longer PushT runs, whose update is five times longer.
4. Peak resident memory of a fresh process training TAS on 256 PushT envs (goal ≤ 4 GB).
5. Image PushT with an image MLP base (untrained: the cost does not depend on the weights):
   a TAS step that gets chunks and selector features in one pass
   (``predict_chunk_and_encode``, the CNN runs once) vs the same base seen through
   ``predict_chunk`` and ``encode`` only (the CNN runs twice), 16 envs.

The machine is shared: the load average is printed with the results.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

import tas_sb3
from tas_sb3 import ShardedVecEnv, TASVecEnvWrapper, TASWrapper
from tas_sb3.envs.toy import ChunkPositionEnv
from tas_sb3.executors import ClosedLoopExecutor
from tas_sb3.tas.train import (
    PhaseThreads,
    TASTrainConfig,
    default_update_threads,
    load_base,
    selector_policy_kwargs,
)

_MEMORY_CHILD = """
import resource, sys
from rich.console import Console
from tas_sb3.tas.train import TASTrainConfig, train
config = TASTrainConfig.for_env(base=sys.argv[1], n_envs=256, n_timesteps=2 * 256 * 128,
                                eval_freq=0, final_eval_episodes=0, warm_start_steps=0,
                                log_folder=sys.argv[2], name="memory")
train(config, console=Console(quiet=True))
# VmHWM: the peak of this process's own memory. (On Linux ru_maxrss would also count the
# parent's resident set at the fork that started it.)
try:
    with open("/proc/self/status") as status:
        print(next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) / 1024)
except OSError:
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def pusht() -> gym.Env:
    return gym.make("tas_sb3/PushT-v0", obs_type="keypoints")


def seconds_per_step(*steps: Callable[[], None], n: int, block: int = 10) -> list[float]:
    """Median CPU seconds of this (single-threaded) process per call of each ``step``, timed
    in alternating blocks of ``block`` calls: time the machine spends on other jobs does not
    count, and what load does to caches hits all of them alike."""
    for step in steps:
        step()  # warm-up
    times: list[list[float]] = [[] for _ in steps]
    for _ in range(max(1, n // block)):
        for step, out in zip(steps, times, strict=True):
            start = time.process_time()
            for _ in range(block):
                step()
            out.append((time.process_time() - start) / block)
    return [statistics.median(t) for t in times]


def closed_loop_step(venv: VecEnv, base) -> Callable[[], None]:
    executor = ClosedLoopExecutor(base)
    executor.reset(venv.num_envs)
    state = {"obs": venv.reset(), "start": np.ones(venv.num_envs, dtype=bool)}

    def step() -> None:
        actions = executor.act(state["obs"], state["start"])
        state["obs"], _, state["start"], _ = venv.step(actions)

    return step


def selector_step(venv: VecEnv, model: PPO | None, execute: bool = True,
                  predict_times: list[float] | None = None) -> Callable[[], None]:
    """One TAS step: the selector's forward pass (none without a model), then the env with the
    selector's choices, or with candidate 0 when ``execute`` is false or there is no model.
    ``predict_times`` collects the CPU seconds of each forward pass."""
    state = {"obs": venv.reset()}
    newest = np.zeros(venv.num_envs, dtype=np.int64)

    def step() -> None:
        actions = newest
        if model is not None:
            start = time.process_time()
            chosen, _ = model.predict(state["obs"], deterministic=False)
            if predict_times is not None:
                predict_times.append(time.process_time() - start)
            actions = chosen if execute else newest
        state["obs"], *_ = venv.step(actions)

    return step


def ppo_steps_per_second(venv: VecEnv, base, config: TASTrainConfig, ppo: dict,
                         timesteps: int, clock: Callable[[], float] = time.process_time,
                         update_threads: int = 1) -> float:
    """PPO ``learn()`` env steps/s; rollouts on one torch thread, the gradient steps on
    ``update_threads`` (as the trainer switches them: ``PhaseThreads``)."""
    model = PPO(config.policy, venv, policy_kwargs=selector_policy_kwargs(config, base),
                device="cpu", seed=0, **ppo)
    start = clock()
    model.learn(timesteps, callback=PhaseThreads(1, update_threads))
    return model.num_timesteps / (clock() - start)


def rollout_overhead(base, config: TASTrainConfig, n: int, steps: int) -> None:
    tas_venv = TASVecEnvWrapper(DummyVecEnv([pusht] * n), base, k=config.k)
    model = PPO(config.policy, tas_venv, policy_kwargs=selector_policy_kwargs(config, base),
                device="cpu", seed=0)
    in_loop: list[float] = []
    t_closed, t_same, t_chosen, t_bare = seconds_per_step(
        closed_loop_step(DummyVecEnv([pusht] * n), base),
        selector_step(tas_venv, model, execute=False, predict_times=in_loop),
        selector_step(TASVecEnvWrapper(DummyVecEnv([pusht] * n), base, k=config.k), model),
        selector_step(TASVecEnvWrapper(DummyVecEnv([pusht] * n), base, k=config.k), None),
        n=steps)
    print(f"1. rollout, {n} envs: closed-loop {n / t_closed:,.0f} steps/s; TAS with the "
          f"selector's forward pass, same trajectories {n / t_same:,.0f} steps/s -> "
          f"{t_same / t_closed:.2f}x (goal <= 1.15x); executing the selector's choices "
          f"{n / t_chosen:,.0f} steps/s -> {t_chosen / t_closed:.2f}x")
    # Where the extra time of the same-trajectory rollout goes, per vec step.
    print(f"   of the {1e3 * (t_same - t_closed):.2f} ms it adds per step: the TAS wrapper "
          f"(cache, observation, reward; no selector) {1e3 * (t_bare - t_closed):.2f} ms "
          f"({t_bare / t_closed:.2f}x), the selector inside the loop "
          f"{1e3 * (t_same - t_bare):.2f} ms")
    # The selector's share: its predict (the lean path) against SB3's generic predict.
    obs = tas_venv.reset()
    t_lean, t_generic = seconds_per_step(
        lambda: model.policy.predict(obs, deterministic=False),
        lambda: ActorCriticPolicy.predict(model.policy, obs, deterministic=False), n=steps)
    print(f"   selector predict alone (warm caches) at {n} envs: {1e3 * t_lean:.2f} ms (SB3's "
          f"generic predict {1e3 * t_generic:.2f} ms) of a closed-loop step's "
          f"{1e3 * t_closed:.2f} ms; timed around the call inside the loop (caches cold "
          f"after 64 env steps) {1e3 * statistics.median(in_loop):.2f} ms")
    # What the activation costs: torch's CPU tanh is several times dearer than ReLU, and the
    # action encoder applies it to k × n_envs rows (untrained; the cost does not depend on the
    # weights). Trained, a ReLU selector learns far slower: 38.2% against 57.4% at 9M env steps
    # (docs/tas.md), so Tanh stays.
    relu = PPO(config.policy, tas_venv, device="cpu", seed=0, policy_kwargs={
        **selector_policy_kwargs(config, base), "activation_fn": torch.nn.ReLU}).policy
    t_tanh, t_relu = seconds_per_step(lambda: model.policy.predict(obs, deterministic=False),
                                      lambda: relu.predict(obs, deterministic=False), n=steps)
    print(f"   the same selector with ReLU instead of Tanh: {1e3 * t_relu:.2f} ms against "
          f"{1e3 * t_tanh:.2f} ms")


def batching_gain(base, config: TASTrainConfig, n: int, steps: int) -> None:
    keypoints = np.random.default_rng(0).uniform(0, 512, (n, base.obs_horizon, 20))
    for label, make in (("PushT", pusht), ("toy env", ChunkPositionEnv)):
        toy = make is ChunkPositionEnv
        policy = tas_sb3.envs.toy.StepStampChunkPolicy(horizon=32) if toy else base
        # The toy base costs nothing either, so there the MLP's cost is added by batching the
        # PushT base on random keypoints: only the TAS machinery and the base remain.
        batched = TASVecEnvWrapper(DummyVecEnv([make] * n), policy, k=config.k)
        single = DummyVecEnv([lambda make=make, policy=policy: TASWrapper(make(), policy,
                                                                          k=config.k)] * n)
        t_batched, t_single = seconds_per_step(selector_step(batched, None),
                                               selector_step(single, None), n=steps)
        if toy:
            t_base_batched, t_base_one = seconds_per_step(
                lambda: base.predict_chunk(keypoints), lambda: base.predict_chunk(keypoints[:1]),
                n=steps)
            t_batched, t_single = t_batched + t_base_batched, t_single + n * t_base_one
        print(f"2. {label}, {n} envs: TASVecEnvWrapper {n / t_batched:,.0f} steps/s, "
              f"DummyVecEnv of TASWrappers {n / t_single:,.0f} steps/s -> "
              f"{t_single / t_batched:.1f}x (goal >= 5x)")


def diffusion_batching_gain(config: TASTrainConfig, n: int, steps: int) -> None:
    """Part 2 with the default (small) diffusion base, untrained: its cost does not depend on
    the weights. On a CPU the denoiser is compute-bound, so batching gains far less."""
    from tas_sb3.chunking import MinMaxNormalizer
    from tas_sb3.chunking.diffusion import DiffusionConfig, DiffusionPolicy

    cfg = DiffusionConfig(obs_shape=(20,), action_dim=2, obs_horizon=2, horizon=32)
    base = DiffusionPolicy(cfg, MinMaxNormalizer(np.zeros(20), np.full(20, 512.0)),
                           MinMaxNormalizer(np.zeros(2), np.full(2, 512.0)))
    batched = TASVecEnvWrapper(DummyVecEnv([pusht] * n), base, k=config.k)
    single = DummyVecEnv([lambda: TASWrapper(pusht(), base, k=config.k)] * n)
    t_batched, t_single = seconds_per_step(selector_step(batched, None),
                                           selector_step(single, None), n=steps, block=2)
    print(f"2. PushT, diffusion base ({cfg.num_inference_steps} DDIM steps, UNet "
          f"{cfg.down_dims}), {n} envs: TASVecEnvWrapper {n / t_batched:,.0f} steps/s, "
          f"DummyVecEnv of TASWrappers {n / t_single:,.0f} steps/s -> "
          f"{t_single / t_batched:.1f}x")


class _TwoCalls:
    """A base seen through ``predict_chunk`` and ``encode`` alone, as a user's base may be."""

    def __init__(self, base) -> None:
        self.base = base
        self.obs_horizon, self.horizon = base.obs_horizon, base.horizon
        self.action_dim, self.is_stochastic = base.action_dim, base.is_stochastic
        self.action_normalizer = base.action_normalizer

    def predict_chunk(self, obs_history):
        return self.base.predict_chunk(obs_history)

    def encode(self, obs_history):
        return self.base.encode(obs_history)


def image_encode_once(n: int, steps: int) -> None:
    from tas_sb3.chunking import MinMaxNormalizer, MLPConfig, MLPPolicy
    from tas_sb3.data import PUSHT_IMAGE_LAYOUT

    torch.manual_seed(0)
    size = PUSHT_IMAGE_LAYOUT.size
    bounds = (np.zeros(size), np.concatenate([np.full(size - 2, 255.0), np.full(2, 512.0)]))
    base = MLPPolicy(MLPConfig(obs_shape=(size,), image_shape=(96, 96, 3)),
                     MinMaxNormalizer(*bounds), MinMaxNormalizer(np.zeros(2), np.full(2, 512.0)))
    base.eval()

    def image_pusht() -> gym.Env:
        return gym.make("tas_sb3/PushT-v0", obs_type="pixels_agent_pos_flat")

    t_once, t_twice, t_env = seconds_per_step(
        selector_step(TASVecEnvWrapper(DummyVecEnv([image_pusht] * n), base, k=8), None),
        selector_step(TASVecEnvWrapper(DummyVecEnv([image_pusht] * n), _TwoCalls(base), k=8),
                      None),
        closed_loop_step(DummyVecEnv([image_pusht] * n), _TwoCalls(base)),
        n=steps, block=2)
    print(f"5. image PushT, image MLP base (CNN {base.config.encoder_channels}), {n} envs: TAS "
          f"step {1e3 * t_once:.1f} ms with one CNN pass, {1e3 * t_twice:.1f} ms with "
          f"predict_chunk + encode -> {t_twice / t_once:.2f}x (closed-loop step "
          f"{1e3 * t_env:.1f} ms)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="pusht-keypoints-mlp",
                        help="MLP base: shipped name or checkpoint folder")
    parser.add_argument("--steps", type=int, default=300, help="vec steps per rollout timing")
    parser.add_argument("--ppo-timesteps", type=int, default=64 * 128 * 6)
    parser.add_argument("--diffusion-steps", type=int, default=6,
                        help="vec steps per timing with the diffusion base (slow)")
    parser.add_argument("--parts", type=int, nargs="+", default=[1, 2, 3, 4, 5],
                        help="which measurements to run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    base = load_base(args.base)
    config = TASTrainConfig.for_env(base=args.base)
    n = 64

    if 1 in args.parts:
        rollout_overhead(base, config, n, args.steps)
    if 2 in args.parts:
        batching_gain(base, config, n, args.steps)
        diffusion_batching_gain(config, n, args.diffusion_steps)
    if 3 in args.parts:
        ppo_venv = TASVecEnvWrapper(DummyVecEnv([pusht] * n), base, k=config.k)
        ours = ppo_steps_per_second(ppo_venv, base, config, config.ppo_kwargs,
                                    args.ppo_timesteps)
        sb3 = ppo_steps_per_second(ppo_venv, base, config, {}, 64 * 2048)
        print(f"3. PPO learn(), {n} envs: trainer settings {ours:,.0f} env steps/s (n_steps "
              f"{config.ppo_kwargs['n_steps']}, batch {config.ppo_kwargs['batch_size']}, "
              f"{config.ppo_kwargs['n_epochs']} epochs; goal >= 6,000), SB3 defaults {sb3:,.0f}")
        # Wall clock, since the other VecEnvs step their envs in child processes and the
        # update may run on several threads.
        workers, threads = os.cpu_count() or 1, default_update_threads()
        subproc_venv = TASVecEnvWrapper(SubprocVecEnv([pusht] * n), base, k=config.k)
        sharded_venv = TASVecEnvWrapper(ShardedVecEnv([pusht] * n, workers), base, k=config.k)
        dummy, dummy_threads, subproc, sharded_threads = (
            ppo_steps_per_second(venv, base, config, config.ppo_kwargs, args.ppo_timesteps,
                                 clock=time.perf_counter, update_threads=update)
            for venv, update in ((ppo_venv, 1), (ppo_venv, threads), (subproc_venv, 1),
                                 (sharded_venv, threads)))
        # The recipe of the longer PushT runs (docs/tas.md): five times the gradient steps.
        recipe = {**config.ppo_kwargs, "n_epochs": 10, "batch_size": 1024}
        recipe_one, recipe_threads = (
            ppo_steps_per_second(ppo_venv, base, config, recipe, args.ppo_timesteps,
                                 clock=time.perf_counter, update_threads=update)
            for update in (1, threads))
        subproc_venv.close()
        sharded_venv.close()
        print(f"   wall clock: DummyVecEnv {dummy:,.0f}; with the update on {threads} torch "
              f"threads (the trainer's default) {dummy_threads:,.0f} -> "
              f"{dummy_threads / dummy:.2f}x (goal >= 6,000); SubprocVecEnv (one process per "
              f"env) {subproc:,.0f}; ShardedVecEnv ({workers} workers) with the update on "
              f"{threads} threads {sharded_threads:,.0f} -> {sharded_threads / dummy:.2f}x")
        print(f"   wall clock, 10 epochs of batch 1024 (the longer PushT runs' recipe): "
              f"{recipe_one:,.0f} on one thread, {recipe_threads:,.0f} with the update on "
              f"{threads} -> {recipe_threads / recipe_one:.2f}x")
    if 4 in args.parts:
        with tempfile.TemporaryDirectory() as folder:
            out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, args.base, folder],
                                 capture_output=True, text=True, check=True).stdout
        print(f"4. peak RSS, TAS training on 256 PushT envs: {float(out.split()[-1]):,.0f} MB "
              "(goal <= 4,096 MB)")
    if 5 in args.parts:
        image_encode_once(16, max(4, args.diffusion_steps))
    print(f"load average (1 min) {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
