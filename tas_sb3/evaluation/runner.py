"""The evaluation runner: any executor, N episodes, fixed seeds, one set of metrics.

Episode ``i`` is reset with seed ``base_seed + i`` whichever env runs it, so a result does not
depend on ``n_envs`` — up to float differences of batched inference at other batch sizes, which
contact-rich physics (the MuJoCo tasks) can amplify into a different episode. For a stochastic
policy, torch's global RNG is seeded with ``base_seed`` too, but which sample lands in which
episode then depends on the batching. The envs are a plain list stepped in lockstep: each env
takes the next unplayed episode when its own one ends.

Metrics per episode (read from ``info``): success (``info["is_success"]`` at any step), maximum
coverage (``info["coverage"]``, the reset info included), length, the agent's mean speed and
acceleration in env units per control step (norms of the first and second differences of
``info["agent_pos"]``), and for multi-stage tasks the subtasks completed
(``info["subtasks_done"]`` of ``info["n_subtasks"]``: SR1, SR2, ... in the summary). Missing
keys give NaN (or no subtasks).
"""

from __future__ import annotations

import csv
import functools
import importlib.metadata
import json
import math
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from rich.progress import Progress

from tas_sb3.executors.base import Executor

__all__ = ["EpisodeRecord", "EvalResult", "environment", "evaluate", "wilson_interval"]

_PACKAGES = ("torch", "numpy", "pymunk", "mujoco", "gymnasium", "stable-baselines3")


@functools.cache
def _machine() -> dict[str, str]:
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f
                        if line.startswith("model name")), cpu)
    except OSError:
        pass
    versions = {}
    for package in _PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return {"python": platform.python_version(), "platform": platform.platform(), "cpu": cpu,
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(), **versions}


def environment() -> dict[str, Any]:
    """Where an evaluation ran: the CPU, the torch kernels and threads, and the versions of
    the packages its numbers depend on. A re-run elsewhere plays the same seeds, but float
    differences between machines or releases can change a few episodes (``docs/reproduce.md``),
    so every summary records this."""
    return {**_machine(), "torch_threads": torch.get_num_threads()}


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for the default ``z``)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass
class EpisodeRecord:
    """What one episode gave."""

    episode: int
    seed: int
    success: bool
    max_coverage: float
    length: int
    total_reward: float
    mean_speed: float
    mean_acceleration: float
    trace: dict[str, list[float]] = field(default_factory=dict)
    """Per-step values: the executor's :meth:`~tas_sb3.executors.Executor.step_trace` keys and,
    when it has any, ``coverage`` after each step (in ``episodes.json`` only)."""
    subtasks_done: int = 0
    n_subtasks: int = 0


@dataclass
class EvalResult:
    """All episodes of one evaluation, with the summary statistics."""

    name: str
    episodes: list[EpisodeRecord]
    wall_time_s: float = math.nan
    """Seconds the evaluation took."""
    base_seed: int | None = None
    """Seed of episode 0 (episode i: base_seed + i)."""
    environment: dict[str, Any] = field(default_factory=dict)
    """Where it ran (:func:`environment`); in the summary when known."""

    @property
    def n_episodes(self) -> int:
        return len(self.episodes)

    @property
    def n_successes(self) -> int:
        return sum(e.success for e in self.episodes)

    def summary(self) -> dict[str, Any]:
        """Success rate with its 95% Wilson interval and the means of the other metrics."""
        n, k = self.n_episodes, self.n_successes
        low, high = wilson_interval(k, n)

        def mean(field: str) -> float:
            values = [getattr(e, field) for e in self.episodes]
            return float(np.nanmean(values)) if values and not np.all(np.isnan(values)) \
                else math.nan

        out = {"name": self.name, "n_episodes": n, "n_successes": k,
               "success_rate": k / n if n else math.nan, "success_ci_low": low,
               "success_ci_high": high, "mean_max_coverage": mean("max_coverage"),
               "mean_length": mean("length"), "mean_speed": mean("mean_speed"),
               "mean_acceleration": mean("mean_acceleration"),
               "base_seed": self.base_seed, "wall_time_s": round(self.wall_time_s, 1)}
        # Multi-stage tasks: SRj = episodes that completed at least j subtasks, with its CI.
        stages = max((e.n_subtasks for e in self.episodes), default=0)
        if stages > 1:
            for j in range(1, stages + 1):
                kj = sum(e.subtasks_done >= j for e in self.episodes)
                lo, hi = wilson_interval(kj, n)
                out[f"sr{j}"], out[f"sr{j}_ci_low"], out[f"sr{j}_ci_high"] = kj / n, lo, hi
        if self.environment:
            out["environment"] = self.environment
        return out

    def followed_by(self, more: EvalResult) -> EvalResult:
        """These episodes, then ``more``: the episodes that come next (its episode 0 has seed
        ``base_seed + n_episodes``), renumbered; the wall times add up."""
        if self.base_seed is None or more.base_seed != self.base_seed + self.n_episodes:
            raise ValueError(f"{more.name}: the next episodes start at seed "
                             f"{more.base_seed}, not at {self.base_seed} + {self.n_episodes}")
        shifted = [replace(e, episode=e.episode + self.n_episodes) for e in more.episodes]
        return EvalResult(self.name, [*self.episodes, *shifted],
                          self.wall_time_s + more.wall_time_s, self.base_seed,
                          more.environment or self.environment)

    @classmethod
    def load(cls, folder: str | Path) -> EvalResult:
        """Read back what :meth:`save` wrote to ``folder``."""
        folder = Path(folder)
        summary = json.loads((folder / "summary.json").read_text())
        rows = json.loads((folder / "episodes.json").read_text())
        return cls(summary["name"], [EpisodeRecord(**row) for row in rows],
                   summary.get("wall_time_s", math.nan), summary.get("base_seed"),
                   summary.get("environment", {}))

    def save(self, folder: str | Path) -> Path:
        """``episodes.json`` (per-episode log), ``episodes.csv`` and ``summary.json``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        # An empty trace, and subtask counts of a single-stage task, are left out.
        skip = {"trace", "subtasks_done", "n_subtasks"}
        rows = [{k: v for k, v in asdict(e).items()
                 if k not in skip or (e.trace if k == "trace" else e.n_subtasks)}
                for e in self.episodes]
        (folder / "episodes.json").write_text(json.dumps(rows, indent=1) + "\n")
        with (folder / "episodes.csv").open("w", newline="") as f:
            fields = [k for k in rows[0] if k != "trace"] if rows else ["episode"]
            writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        (folder / "summary.json").write_text(json.dumps(self.summary(), indent=2) + "\n")
        return folder


class _EpisodeTracker:
    """Accumulates one episode's metrics from its infos."""

    def __init__(self, episode: int, seed: int, info: dict[str, Any]) -> None:
        self.episode, self.seed = episode, seed
        self.success = bool(info.get("is_success", False))
        self.max_coverage = float(info.get("coverage", math.nan))
        self.positions = [info["agent_pos"]] if "agent_pos" in info else []
        self.length = 0
        self.total_reward = 0.0
        self.trace: dict[str, list[float]] = {}
        self.subtasks_done = int(info.get("subtasks_done", 0))
        self.n_subtasks = int(info.get("n_subtasks", 0))

    def step(self, reward: float, info: dict[str, Any], trace: dict[str, float]) -> None:
        if trace:
            if "coverage" in info:
                trace = {**trace, "coverage": float(info["coverage"])}
            for key, value in trace.items():
                self.trace.setdefault(key, []).append(value)
        self.length += 1
        self.total_reward += float(reward)
        self.success = self.success or bool(info.get("is_success", False))
        self.subtasks_done = max(self.subtasks_done, int(info.get("subtasks_done", 0)))
        if "coverage" in info:
            coverage = float(info["coverage"])
            self.max_coverage = coverage if math.isnan(self.max_coverage) \
                else max(self.max_coverage, coverage)
        if "agent_pos" in info:
            self.positions.append(info["agent_pos"])

    def record(self) -> EpisodeRecord:
        # An env without agent_pos gives no positions: shape [0, 0], so NaN speed/acceleration.
        pos = np.asarray(self.positions, dtype=np.float64).reshape(len(self.positions), -1) \
            if self.positions else np.zeros((0, 0))
        vel = np.diff(pos, axis=0)
        acc = np.diff(vel, axis=0)
        speed = float(np.linalg.norm(vel, axis=1).mean()) if len(vel) else math.nan
        accel = float(np.linalg.norm(acc, axis=1).mean()) if len(acc) else math.nan
        return EpisodeRecord(self.episode, self.seed, self.success, self.max_coverage,
                             self.length, self.total_reward, speed, accel, self.trace,
                             self.subtasks_done, self.n_subtasks)


def evaluate(executor: Executor, make_env: Callable[[], gym.Env], n_episodes: int, *,
             n_envs: int = 50, base_seed: int = 100_000, name: str | None = None,
             progress: bool = True) -> EvalResult:
    """Run ``executor`` for ``n_episodes`` episodes on up to ``n_envs`` envs in lockstep.

    :param executor: how the policy acts (see :mod:`tas_sb3.executors`).
    :param make_env: builds one env (with its time limit, e.g. ``gym.make(...)``).
    :param n_episodes: episodes to play; episode ``i`` is reset with seed ``base_seed + i``.
    :param n_envs: envs stepped together (the batch of each policy call).
    :param base_seed: seed of episode 0 (the default stays clear of RL training seeds 0, 1, ...).
    :param name: label of the result (default: the executor's name).
    :param progress: show a rich progress bar.
    """
    if n_episodes < 1 or n_envs < 1:
        raise ValueError(f"n_episodes and n_envs must be >= 1, got {n_episodes}, {n_envs}")
    started = time.perf_counter()
    torch.manual_seed(base_seed)
    envs = [make_env() for _ in range(min(n_envs, n_episodes))]
    executor.reset(len(envs))
    trackers: list[_EpisodeTracker | None] = []
    obs_list = []
    for i, env in enumerate(envs):
        obs, info = env.reset(seed=base_seed + i)
        obs_list.append(obs)
        trackers.append(_EpisodeTracker(i, base_seed + i, info))
    next_episode = len(envs)
    episode_start = np.ones(len(envs), dtype=bool)
    records: list[EpisodeRecord] = []
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task(f"eval {name or executor.name}", total=n_episodes)
        while any(t is not None for t in trackers):
            actions = executor.act(np.stack(obs_list), episode_start)
            step_trace = executor.step_trace()
            episode_start[:] = False
            for i, env in enumerate(envs):
                tracker = trackers[i]
                if tracker is None:
                    continue
                obs, reward, terminated, truncated, info = env.step(actions[i])
                obs_list[i] = obs
                tracker.step(float(reward), info,
                             {key: value[i].item() for key, value in step_trace.items()})
                if not (terminated or truncated):
                    continue
                records.append(tracker.record())
                bar.advance(task)
                if next_episode < n_episodes:
                    seed = base_seed + next_episode
                    obs_list[i], info = env.reset(seed=seed)
                    trackers[i] = _EpisodeTracker(next_episode, seed, info)
                    episode_start[i] = True
                    next_episode += 1
                else:
                    trackers[i] = None
    for env in envs:
        env.close()
    records.sort(key=lambda r: r.episode)
    return EvalResult(name or executor.name, records, time.perf_counter() - started, base_seed,
                      environment())
