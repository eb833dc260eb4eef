"""``ShardedVecEnv``: a ``VecEnv`` whose envs are stepped by a few worker processes, each a
``DummyVecEnv`` over its share of them.

SB3's ``SubprocVecEnv`` gives every env its own process: 64 PushT envs on two cores pay 64
pipe round trips per step and contend for the cores. Here ``n_workers`` processes (one per
core) each step a contiguous block of envs in one round trip, and the results are joined in
env order, so the VecEnv behaves exactly as a ``DummyVecEnv`` of the same envs: the same
observations, rewards, dones, infos (``terminal_observation`` included) and seeds. The TAS
wrapper above it still makes one batched base call per step in the main process.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    CloudpickleWrapper,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

__all__ = ["ShardedVecEnv"]


def _worker(remote: Any, parent_remote: Any, fns: CloudpickleWrapper) -> None:
    """Serve one shard: a ``DummyVecEnv`` of ``fns``. Every command answers ``(ok, payload)``;
    a failure answers its traceback, so the main process can raise it with the cause."""
    parent_remote.close()
    venv: DummyVecEnv | None = None
    while True:
        try:
            cmd, data = remote.recv()
        except (EOFError, KeyboardInterrupt):
            break
        try:
            if cmd == "close":
                if venv is not None:
                    venv.close()
                remote.send((True, None))
                break
            if cmd == "init":
                venv = DummyVecEnv(fns.var)
                out: Any = (venv.observation_space, venv.action_space, venv.render_mode)
            elif venv is None:
                raise RuntimeError(f"{cmd!r} before the shard was built")
            elif cmd == "step":
                obs, rewards, dones, infos = venv.step(data)
                out = (obs, rewards, dones, infos, list(venv.reset_infos))
            elif cmd == "reset":
                venv._seeds, venv._options = data
                out = (venv.reset(), list(venv.reset_infos))
            elif cmd == "get_attr":
                out = venv.get_attr(*data)
            elif cmd == "set_attr":
                out = venv.set_attr(*data)
            elif cmd == "env_method":
                name, args, kwargs, indices = data
                out = venv.env_method(name, *args, indices=indices, **kwargs)
            elif cmd == "env_is_wrapped":
                out = venv.env_is_wrapped(*data)
            elif cmd == "get_images":
                out = venv.get_images()
            else:
                raise NotImplementedError(f"unknown command {cmd!r}")
        except Exception:  # sent back, and raised in the main process
            remote.send((False, traceback.format_exc()))
            continue
        remote.send((True, out))
    remote.close()


class ShardedVecEnv(VecEnv):
    """``len(env_fns)`` envs stepped by ``n_workers`` processes, ``DummyVecEnv`` semantics.

    Example::

        >>> from tas_sb3.envs.toy import ChunkPositionEnv
        >>> venv = ShardedVecEnv([ChunkPositionEnv] * 4, n_workers=2)
        >>> venv.reset().shape, venv.shards
        ((4, 2), [(0, 2), (2, 4)])
        >>> venv.close()

    :param env_fns: functions that each build one env (picklable with cloudpickle, as for
        ``SubprocVecEnv``)
    :param n_workers: worker processes (default: the CPU count); at most one per env. Envs are
        split into contiguous blocks as evenly as possible.
    :param start_method: ``multiprocessing`` start method (default: ``forkserver`` where
        available, else ``spawn``; ``fork`` is unsafe once torch has started threads)
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], n_workers: int | None = None,
                 start_method: str | None = None) -> None:
        n_envs = len(env_fns)
        if n_envs == 0:
            raise ValueError("ShardedVecEnv needs at least one env function")
        if n_workers is None:
            n_workers = os.cpu_count() or 1
        if not isinstance(n_workers, (int, np.integer)) or n_workers < 1:
            raise ValueError(f"n_workers must be an int >= 1, got {n_workers!r}")
        n_workers = min(int(n_workers), n_envs)
        edges = np.linspace(0, n_envs, n_workers + 1).round().astype(int).tolist()
        self.shards: list[tuple[int, int]] = list(itertools.pairwise(edges))
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self.remotes, self.processes = [], []
        for lo, hi in self.shards:
            remote, work_remote = ctx.Pipe()
            process = ctx.Process(target=_worker, daemon=True, args=(
                work_remote, remote, CloudpickleWrapper(list(env_fns[lo:hi]))))
            process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        self.closed = False
        self._waiting = False
        try:
            specs = self._call_all("init", [None] * n_workers)
        except Exception:
            self.close()
            raise
        observation_space, action_space, render_mode = specs[0]
        super().__init__(n_envs, observation_space, action_space)
        self.render_mode = render_mode

    # -- the pipe protocol -------------------------------------------------------------------

    def _send(self, worker: int, cmd: str, data: Any) -> None:
        self.remotes[worker].send((cmd, data))

    def _collect(self, workers: Iterable[int]) -> list[Any]:
        """The answers of ``workers``, in order. Every answer is read before a failure is
        raised, so the pipes stay in step for the next command."""
        answers = []
        for worker in workers:
            try:
                answers.append((worker, *self.remotes[worker].recv()))
            except (EOFError, ConnectionError):
                answers.append((worker, False, "the process died"))
        for worker, ok, payload in answers:
            if not ok:
                raise RuntimeError(f"ShardedVecEnv worker {worker} (envs "
                                   f"{self.shards[worker]}) failed:\n{payload}")
        return [payload for _, _, payload in answers]

    def _call_all(self, cmd: str, data: Sequence[Any]) -> list[Any]:
        for worker, item in enumerate(data):
            self._send(worker, cmd, item)
        return self._collect(range(len(data)))

    def _workers_of(self, indices: VecEnvIndices) -> list[tuple[int, int]]:
        """Global env indices -> ``(worker, local index)`` pairs, in the order given."""
        pairs = []
        for i in self._get_indices(indices):
            i = int(i)
            if not 0 <= i < self.num_envs:
                raise IndexError(f"env index {i} out of range for {self.num_envs} envs")
            worker = next(w for w, (lo, hi) in enumerate(self.shards) if lo <= i < hi)
            pairs.append((worker, i - self.shards[worker][0]))
        return pairs

    def _gather(self, cmd: str, indices: VecEnvIndices,
                data: Callable[[list[int]], Any]) -> list[Any]:
        """Run ``cmd`` on the envs ``indices`` (each worker once, on its own envs); one result
        per env, in the order of ``indices``."""
        pairs = self._workers_of(indices)
        local: dict[int, list[int]] = {}
        for worker, i in pairs:
            local.setdefault(worker, []).append(i)
        for worker, block in local.items():
            self._send(worker, cmd, data(block))
        answers = self._collect(local)
        results = {worker: iter(answer or [None] * len(local[worker]))  # set_attr: None
                   for worker, answer in zip(local, answers, strict=True)}
        return [next(results[worker]) for worker, _ in pairs]

    # -- VecEnv ------------------------------------------------------------------------------

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        for worker, (lo, hi) in enumerate(self.shards):
            self._send(worker, "step", actions[lo:hi])
        self._waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        self._waiting = False
        results = self._collect(range(len(self.shards)))
        obs, rewards, dones, infos, reset_infos = zip(*results, strict=True)
        self.reset_infos = [info for block in reset_infos for info in block]
        return (self._join_obs(obs), np.concatenate(rewards), np.concatenate(dones),
                [info for block in infos for info in block])

    def reset(self) -> VecEnvObs:
        data = [(self._seeds[lo:hi], self._options[lo:hi]) for lo, hi in self.shards]
        results = self._call_all("reset", data)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [info for _, block in results for info in block]
        return self._join_obs([obs for obs, _ in results])

    def close(self) -> None:
        if self.closed:
            return
        for worker, remote in enumerate(self.remotes):
            try:
                if self._waiting:
                    remote.recv()
                self._send(worker, "close", None)
                remote.recv()
            except (EOFError, BrokenPipeError, OSError):
                pass
        for process in self.processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
        self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [image for block in self._call_all("get_images", [None] * len(self.shards))
                for image in block]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._gather("get_attr", indices, lambda local: (attr_name, local))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._gather("set_attr", indices, lambda local: (attr_name, value, local))

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        return self._gather("env_method", indices,
                            lambda local: (method_name, method_args, method_kwargs, local))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        return self._gather("env_is_wrapped", indices, lambda local: (wrapper_class, local))

    def _join_obs(self, blocks: Iterable[VecEnvObs]) -> VecEnvObs:
        blocks = list(blocks)
        if isinstance(self.observation_space, spaces.Dict):
            return {key: np.concatenate([b[key] for b in blocks]) for key in blocks[0]}
        if isinstance(self.observation_space, spaces.Tuple):
            return tuple(np.concatenate(parts) for parts in zip(*blocks, strict=True))
        return np.concatenate(blocks)
