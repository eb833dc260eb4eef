"""Train a TAS selector with PPO over a frozen chunking policy (paper §IV-B), CleanRL-style.

Reading order: :class:`TASTrainConfig` (every knob, one line each), :func:`make_train_env`
(``DummyVecEnv`` → :class:`TASVecEnvWrapper`, one batched base call per step → ``VecMonitor``),
:func:`train` (the loop: build or resume, optional warm start, ``learn`` with progress,
evaluation and checkpoints, then the final base-vs-TAS table).

A run folder ``<log_folder>/<name>/`` holds everything needed to reproduce or continue it::

    config.json          the TASTrainConfig it was run with
    command.txt          the command line(s) that produced it
    checkpoints/         step_<env steps>.zip, SB3 format (``--resume`` continues from the last)
    model.zip            the final selector
    best_model.zip       the selector of the best periodic evaluation (+ best_model.json)
    learning_curve.csv   per PPO update: env steps, wall time, rolling and evaluation success
    learning_curve.png   the same, plotted
    final_eval.json      base (Vanilla-O) and TAS summaries over ``final_eval_episodes``
    final_eval/          per-episode logs of that evaluation
    tb/                  TensorBoard logs
"""

from __future__ import annotations

import csv
import dataclasses
import importlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import LinearSchedule, obs_as_tensor, set_random_seed
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecMonitor,
)

from tas_sb3.chunking import load_chunking_policy
from tas_sb3.data import PUSHT_IMAGE_LAYOUT
from tas_sb3.envs.sharded import ShardedVecEnv
from tas_sb3.evaluation import EvalResult, evaluate
from tas_sb3.executors.base import Executor
from tas_sb3.executors.tas import TASExecutor
from tas_sb3.executors.vanilla import OpenLoopExecutor
from tas_sb3.finetune import ChunkMacroWrapper, FineTuneExecutor
from tas_sb3.tas.policies import CandidateFrame
from tas_sb3.tas.residual import (
    STAGE_FROZEN,
    STAGE_JOINT,
    ResidualAction,
    ResidualExecutor,
    ResidualSchedule,
    ResidualVecEnvWrapper,
    TASResidualVecEnvWrapper,
    load_selector_weights,
)
from tas_sb3.tas.vec import TASVecEnvWrapper

__all__ = [
    "DEFAULT_PPO",
    "PRESETS",
    "PotentialShaping",
    "SyncEpisodePPO",
    "TASTrainConfig",
    "load_base",
    "make_env",
    "make_train_env",
    "tas_executor",
    "train",
]

VEC_ENVS = ("dummy", "sharded", "subproc")
"""The values of ``TASTrainConfig.vec_env``."""


DEFAULT_PPO: dict[str, Any] = {
    "learning_rate": 1e-3,
    "n_steps": 128,
    "batch_size": 2048,
    "n_epochs": 4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
}
"""PPO settings of every run unless a preset or ``hyperparams`` overrides them. SB3's defaults
(2048 steps, batch 64, 10 epochs) spend most of the time in tiny gradient steps; a batch of 2048
keeps ``learn()`` near the env's own speed."""

PRESETS: dict[str, dict[str, Any]] = {
    "tas_sb3/PushT-v0:keypoints": {
        # Agent x, y are entries 18, 19 of the keypoint observation: candidates become offsets
        # from the agent, 25 px per unit (DESIGN.md, "What a quick prototype taught us").
        "frame_reference": (18, 19),
        "frame_scale": 25.0,
        "temperature": 0.05,
        "warm_start_steps": 20_000,
    },
    # Image PushT: TAS observes the image base's features; the reference names the agent x, y
    # after the flat frame, which CandidateFrame.for_base finds in the features.
    "tas_sb3/PushT-v0:pixels_agent_pos_flat": {
        "base": "pusht-image-diffusion",
        "frame_reference": (PUSHT_IMAGE_LAYOUT.image_size, PUSHT_IMAGE_LAYOUT.image_size + 1),
        "frame_scale": 25.0,
        "temperature": 0.05,
        "warm_start_steps": 20_000,
    },
}
# MuJoCo assemblies: candidates [x, y, z, grip] as offsets from the end effector (the obs's
# entries −7…−5) in units of one step's largest move (2 cm); the gripper command as it is.
for _name, _obs_dim, _base in (("PegInsertion", 17, "peg-insertion-mlp"),
                               ("PegAndCap", 24, "peg-and-cap-mlp"),
                               ("TwoPegs", 27, "two-pegs-mlp")):
    for _variant in ("", "Noisy"):
        PRESETS[f"tas_sb3/{_name}{_variant}-v0:None"] = {
            "base": _base,
            "frame_reference": (_obs_dim - 7, _obs_dim - 6, _obs_dim - 5, -1),
            "frame_scale": (0.02, 0.02, 0.02, 1.0),
            "warm_start_steps": 20_000,
            # The env's own reward: +1 per completed subtask (sparse already), so that the
            # two-stage tasks reward their first pair as FurnitureBench does.
            "sparse_reward": False,
        }
"""Per-task defaults (``"<env id>:<obs type>"``), as rl-zoo keeps per-env hyperparameters."""


@dataclass
class TASTrainConfig:
    """Everything a TAS training run depends on; saved as the run folder's ``config.json``."""

    env: str = "tas_sb3/PushT-v0"
    """Gymnasium id of the task env."""
    obs_type: str | None = "keypoints"
    """``obs_type`` keyword passed to the env (None: the env takes none)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Other keywords for ``gymnasium.make``."""
    base: str = "pusht-keypoints-mlp"
    """Frozen base: a shipped checkpoint name, a checkpoint folder, or ``module:callable``."""
    k: int = 8
    """Candidates per step (paper: 8)."""
    coherence_coef: float = 0.0
    """λ of the coherence penalty, in the base's normalized action units."""
    temperature: float = 0.05
    """τ of the cosine selector (``TASPolicy`` only)."""
    frame_reference: tuple[int, ...] | None = None
    """Entries of the observation that candidates are offsets from (None: absolute)."""
    frame_scale: float | tuple[float, ...] = 1.0
    """Divisor of the candidates (after the offset), in env action units (one, or one per
    action dimension)."""
    normalize_obs: bool = True
    """Map the obs to [-1, 1] with the base's obs bounds for the selector (pixels saturate tanh)."""
    prev_index: bool = True
    """Show the selector the index it executed last (and flag the SAME candidate)."""
    obs_history: bool = False
    """Show the selector the base's last ``c`` observations (newest first), not only the
    current one: motion, which one PushT keypoint frame does not hold."""
    synchronous: bool = False
    """The synchronous-candidates ablation (paper §V-E): ``k`` chunks sampled from one
    observation every ``k`` steps instead of TAS's cache of chunks from ``k`` timesteps."""
    policy: str = "TASPolicy"
    """Selector: TASPolicy, ImplicitMLPSelectorPolicy or ExplicitMLPSelectorPolicy."""
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keywords of the selector policy (e.g. ``net_arch``; ``activation_fn`` by the name
    of a ``torch.nn`` module, e.g. ``"ReLU"``, so that the config stays JSON)."""
    sparse_reward: bool = True
    """Reward 1 on the step an episode first succeeds, else 0 (as the paper trains)."""
    residual: str = "none"
    """Residual RL (paper §IV-C): ``none`` (TAS), ``base`` (a residual on the base run open-loop,
    ``ResidualPolicy``), ``tas-frozen`` / ``joint`` (TAS first, then a residual on a frozen or a
    jointly trained selector, ``TASResidualPolicy``)."""
    residual_scale: float = 0.1
    """Residual scale in the base's normalized action units (ResiP: 0.1)."""
    residual_threshold: float = 0.5
    """``tas-frozen``/``joint``: rolling training success that switches the residual on."""
    finetune: bool = False
    """The RL FineTune baseline instead of TAS: PPO on the base's own weights, acting in
    chunks of ``k`` actions (``tas_sb3.finetune``)."""
    init_selector: str | None = None
    """``tas-frozen``/``joint``: a TAS run folder or shipped selector whose selector and value
    network start the policy: stage 1 is done, the residual is on from the start (the run's
    step count continues from the selector's); None: train stage 1 here."""
    shaping_coef: float = 0.0
    """c of potential-based shaping ``c (γ Φ(s') − Φ(s))``, Φ = ``info[shaping_key]`` (0: off)."""
    shaping_key: str = "coverage"
    """The info entry used as the shaping potential."""
    n_envs: int = 64
    """Parallel training envs."""
    vec_env: str = "dummy"
    """``dummy`` (one process), ``sharded`` (``n_workers`` processes, each stepping a block of
    envs: :class:`~tas_sb3.envs.sharded.ShardedVecEnv`) or ``subproc`` (SB3's, one process
    per env: pays off only for envs slower than ~250 µs/step)."""
    n_workers: int | None = None
    """``sharded``: worker processes (None: the CPU count)."""
    n_timesteps: int = 2_000_000
    """Env steps to train for, warm start included. The default shows TAS's gain over the
    shipped PushT MLP in minutes (README); the shipped selectors took 0.25M to 34M."""
    seed: int = 0
    """Seed of torch, numpy, the envs and PPO."""
    hyperparams: dict[str, Any] = field(default_factory=dict)
    """PPO keyword overrides on top of DEFAULT_PPO (e.g. ``{"n_epochs": 10}``)."""
    sync_episodes: bool = False
    """Paper protocol: every env plays exactly one full episode per PPO update (``n_steps``
    defaults to the env's time limit then)."""
    warm_start_steps: int = 0
    """Env steps of open-loop (SAME) choices the selector is first cloned from; 0: none."""
    warm_start_smoothing: float = 0.3
    """Probability mass the warm start spreads uniformly over the valid candidates."""
    eval_freq: int = 250_000
    """Env steps between evaluations of the deterministic selector (0: none)."""
    eval_episodes: int = 100
    """Episodes per periodic evaluation."""
    final_eval_episodes: int = 200
    """Episodes of the final base-vs-TAS evaluation (0: skip it)."""
    eval_seed: int = 100_000
    """Seed of the first evaluation episode (episode i uses eval_seed + i)."""
    checkpoint_freq: int = 250_000
    """Env steps between checkpoints."""
    torch_threads: int = 1
    """torch CPU threads while collecting rollouts and evaluating (the env is single-threaded,
    and the base's and selector's small batched ops gain little from more)."""
    update_threads: int = 0
    """torch CPU threads for PPO's gradient steps, whose minibatches are large enough to share
    out (the envs wait meanwhile); 0: the process's CPUs, at most 4. Set 1 when other jobs
    share the cores: threads that wait on a busy core slow the update down."""
    log_folder: str = "runs/tas"
    """Parent folder of run folders."""
    name: str | None = None
    """Run folder name (default: env-policy-k-seed-time)."""

    def __post_init__(self) -> None:
        if self.frame_reference is not None:
            self.frame_reference = tuple(int(i) for i in self.frame_reference)
        if isinstance(self.frame_scale, (list, tuple)):       # JSON gives a list
            self.frame_scale = tuple(float(x) for x in self.frame_scale)
        if self.residual not in RESIDUAL_METHODS:
            raise ValueError(f"residual must be one of {sorted(RESIDUAL_METHODS)}, "
                             f"got {self.residual!r}")
        if self.residual != "none" and self.policy != "TASPolicy":
            raise ValueError(f"residual={self.residual!r} trains its own policy "
                             f"({self.policy_name}); leave policy at TASPolicy")
        if self.finetune and (self.residual != "none" or self.synchronous
                              or self.init_selector):
            raise ValueError("finetune trains the base itself: it takes no residual, "
                             "synchronous candidates or init_selector")
        if self.synchronous and self.residual == "base":
            raise ValueError("synchronous candidates are a TAS ablation: residual='base' "
                             "selects nothing")
        if self.init_selector and self.residual not in ("tas-frozen", "joint"):
            raise ValueError("init_selector starts the selector of a tas-frozen or joint run")
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"vec_env must be one of {sorted(VEC_ENVS)}, got {self.vec_env!r}")
        if self.n_workers is not None and self.vec_env != "sharded":
            raise ValueError(f"n_workers applies to vec_env='sharded', not {self.vec_env!r}")
        if self.torch_threads < 1 or self.update_threads < 0:
            raise ValueError(f"torch_threads must be >= 1 and update_threads >= 0 (0: the "
                             f"CPUs), got {self.torch_threads} and {self.update_threads}")
        if self.n_envs < 1 or self.n_timesteps < 1:
            raise ValueError("n_envs and n_timesteps must be >= 1")
        if not 0.0 <= self.warm_start_smoothing < 1.0:
            raise ValueError(f"warm_start_smoothing must lie in [0, 1), "
                             f"got {self.warm_start_smoothing}")
        unknown = sorted(set(self.hyperparams) - _PPO_KEYS)
        if unknown:
            raise ValueError(f"unknown PPO hyperparameters {unknown}; known: {sorted(_PPO_KEYS)}")
        learning_rate_schedule(self.ppo_kwargs["learning_rate"])  # fails early on a bad value
        _activation(self.policy_kwargs.get("activation_fn"))  # likewise
        if self.name is None:
            env = self.env.split("/")[-1] + (f"-{self.obs_type}" if self.obs_type else "")
            self.name = f"{env}-{self.policy}-k{self.k}-s{self.seed}-{time.strftime('%m%d-%H%M%S')}"

    @classmethod
    def for_env(cls, env: str = "tas_sb3/PushT-v0", obs_type: str | None = "keypoints",
                **overrides: Any) -> TASTrainConfig:
        """A config with the env's preset (see :data:`PRESETS`) under ``overrides``; PPO
        ``hyperparams`` are merged key by key."""
        preset = PRESETS.get(f"{env}:{obs_type}", {})
        hyperparams = {**preset.get("hyperparams", {}), **overrides.pop("hyperparams", {})}
        return cls(env=env, obs_type=obs_type, **{**preset, **overrides,
                                                  "hyperparams": hyperparams})

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TASTrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TASTrainConfig fields {unknown}")
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def load(cls, run_dir: str | Path) -> TASTrainConfig:
        """The config saved in a run folder."""
        path = Path(run_dir) / "config.json"
        if not path.is_file():
            raise FileNotFoundError(f"{run_dir} is not a TAS run folder: config.json is missing")
        return cls.from_dict(json.loads(path.read_text()))

    @property
    def run_dir(self) -> Path:
        return Path(self.log_folder) / str(self.name)

    @property
    def policy_name(self) -> str:
        """The SB3 policy this run trains."""
        if self.finetune:
            return "FineTunePolicy"
        return {"none": self.policy, "base": "ResidualPolicy"}.get(self.residual,
                                                                  "TASResidualPolicy")

    @property
    def method(self) -> str:
        """What the run trains, as its results name it (``final_eval.json``'s key)."""
        return "finetune" if self.finetune else RESIDUAL_METHODS[self.residual]

    @property
    def env_steps_per_step(self) -> int:
        """Env steps per SB3 timestep: ``k`` for FineTune's macro steps (at most: an episode
        can end inside one), else 1. Step counts of the run are in env steps."""
        return self.k if self.finetune else 1

    @property
    def tas_kwargs(self) -> dict[str, Any]:
        """The TAS wrappers' keywords for this run (``TASWrapper`` and ``TASVecEnvWrapper``)."""
        return {"k": self.k, "coherence_coef": self.coherence_coef,
                "sparse_reward": self.sparse_reward, "prev_index": self.prev_index,
                "synchronous": self.synchronous, "obs_history": self.obs_history}

    @property
    def ppo_kwargs(self) -> dict[str, Any]:
        """PPO's keywords as saved (``learning_rate`` may still be a ``"lin_<start>"`` string)."""
        return {**DEFAULT_PPO, **self.hyperparams}


RESIDUAL_METHODS = {"none": "tas", "base": "residual", "tas-frozen": "tas-frozen+residual",
                    "joint": "tas+residual"}
"""``TASTrainConfig.residual`` -> the method's name in results."""
METHOD_LABELS = {"tas": "TAS", "residual": "residual RL", "tas-frozen+residual":
                 "TAS(frozen) + residual", "tas+residual": "TAS + residual",
                 "finetune": "RL FineTune"}

_PPO_KEYS = {"learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda",
             "clip_range", "clip_range_vf", "normalize_advantage", "ent_coef", "vf_coef",
             "max_grad_norm", "target_kl", "stats_window_size"}


def learning_rate_schedule(value: float | str) -> float | LinearSchedule:
    """A float, or ``"lin_<start>"`` (rl-zoo's spelling): linear decay from ``start`` to 0 over
    the run's env steps (SB3 measures progress over the whole run, resumes included)."""
    if isinstance(value, str):
        head, _, start = value.partition("_")
        try:
            if head != "lin":
                raise ValueError
            return LinearSchedule(float(start), 0.0, 1.0)
        except ValueError:
            raise ValueError(f"learning_rate must be a number or 'lin_<start>' (e.g. "
                             f"'lin_3e-4'), got {value!r}") from None
    if not value > 0:
        raise ValueError(f"learning_rate must be > 0, got {value}")
    return float(value)


# --- building blocks ------------------------------------------------------------------------


def load_base(spec: str) -> Any:
    """The frozen base named by ``spec``: a shipped name, a checkpoint folder, or
    ``"module:callable"`` (called without arguments, e.g. a scripted policy class)."""
    module, sep, attr = spec.partition(":")
    if sep and not Path(spec).exists():
        return getattr(importlib.import_module(module), attr)()
    return load_chunking_policy(spec)


def make_env(config: TASTrainConfig) -> gym.Env:
    """One raw task env (with its registered time limit)."""
    import tas_sb3  # noqa: F401  (registers the env ids)

    obs_kwargs = {} if config.obs_type is None else {"obs_type": config.obs_type}
    return gym.make(config.env, **obs_kwargs, **config.env_kwargs)


def make_vec_env(config: TASTrainConfig, fns: list[Callable[[], gym.Env]]) -> VecEnv:
    """The raw envs ``fns`` as the VecEnv ``config.vec_env`` names."""
    if config.vec_env == "sharded":
        return ShardedVecEnv(fns, config.n_workers)
    return DummyVecEnv(fns) if config.vec_env == "dummy" else SubprocVecEnv(fns)


def make_train_env(config: TASTrainConfig, base: Any) -> VecEnv:
    """``n_envs`` task envs → :class:`TASVecEnvWrapper` (one batched base call per step; or the
    residual wrapper of ``config.residual``) → ``VecMonitor`` (episode returns, lengths and
    ``is_success`` for SB3's logger)."""
    if config.finetune:
        fns = [lambda: ChunkMacroWrapper(make_env(config), base, config.k,
                                         config.sparse_reward)] * config.n_envs
        return VecMonitor(make_vec_env(config, fns), info_keywords=("is_success",))
    venv = make_vec_env(config, [lambda: make_env(config)] * config.n_envs)
    tas_kwargs = config.tas_kwargs
    tas: VecEnv
    if config.residual == "none":
        tas = TASVecEnvWrapper(venv, base, **tas_kwargs)
    elif config.residual == "base":
        tas = ResidualVecEnvWrapper(venv, base, n_action_steps=config.k,
                                    residual_scale=config.residual_scale,
                                    sparse_reward=config.sparse_reward,
                                    normalize_obs=config.normalize_obs)
    else:
        tas = TASResidualVecEnvWrapper(venv, base, config.residual_scale, **tas_kwargs)
    if config.shaping_coef:
        tas = PotentialShaping(tas, config.shaping_coef, config.ppo_kwargs["gamma"],
                               config.shaping_key)
    return VecMonitor(tas, info_keywords=("is_success",))


class PotentialShaping(VecEnvWrapper):
    """Adds ``coef · (γ Φ(s') − Φ(s))`` to the reward, with ``Φ = info[key]``.

    Potential-based shaping leaves the optimal policies of the discounted task unchanged (Ng et
    al., 1999) while giving every step credit for progress; the sparse success reward still
    decides what "done well" means. Φ of a first state comes from the env's reset info.

    :param venv: the (TAS) vec env whose infos carry ``key``, also at reset
    :param coef: scale of the shaping term
    :param gamma: the discount PPO trains with
    :param key: the info entry holding the potential (PushT: ``"coverage"``)
    """

    def __init__(self, venv: VecEnv, coef: float, gamma: float, key: str = "coverage") -> None:
        super().__init__(venv)
        self.coef, self.gamma, self.key = coef, gamma, key
        self.potential = np.zeros(venv.num_envs)

    def _reset_potential(self, envs: np.ndarray) -> None:
        infos = self.venv.unwrapped.reset_infos
        for e in envs:
            self.potential[e] = float(infos[e].get(self.key, 0.0))

    def reset(self) -> Any:
        obs = self.venv.reset()
        self._reset_potential(np.arange(self.num_envs))
        return obs

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        reached = np.array([float(info[self.key]) for info in infos])
        shaped = rewards + self.coef * (self.gamma * reached - self.potential)
        self.potential = reached
        self._reset_potential(np.flatnonzero(dones))
        return obs, shaped.astype(np.float32), dones, infos


def _activation(name: Any) -> Any:
    """``torch.nn.<name>`` for an ``activation_fn`` given by name in a JSON config (anything
    else, a class or None, as it is)."""
    if not isinstance(name, str):
        return name
    module = getattr(torch.nn, name, None)
    if not (isinstance(module, type) and issubclass(module, torch.nn.Module)):
        raise ValueError(f"policy_kwargs activation_fn: {name!r} is not a torch.nn module "
                         "(e.g. 'ReLU', 'Tanh')")
    return module


def selector_policy_kwargs(config: TASTrainConfig, base: Any) -> dict[str, Any]:
    """The selector's input frame (and obs bounds) and temperature, plus
    ``config.policy_kwargs`` (an ``activation_fn`` name resolved to its ``torch.nn`` class)."""
    extra = dict(config.policy_kwargs)
    if "activation_fn" in extra:
        extra["activation_fn"] = _activation(extra["activation_fn"])
    if config.finetune:
        return {"base": config.base, "n_action_steps": config.k, **extra}
    if config.residual == "base":
        return extra
    kwargs: dict[str, Any] = {"candidate_frame": CandidateFrame.for_base(
        base, config.frame_reference, config.frame_scale, config.normalize_obs,
        config.obs_history)}
    if config.policy == "TASPolicy":
        kwargs["selector_kwargs"] = {"temperature": config.temperature}
    return {**kwargs, **extra}


def open_loop_indices(prev_index: np.ndarray, k: int) -> np.ndarray:
    """The SAME choice after ``prev_index`` (-1: episode start): continue the previous chunk,
    and take the newest chunk at an episode's start or once ``k − 1`` was executed — Vanilla-O
    with ``k`` actions per chunk."""
    prev_index = np.asarray(prev_index)
    return np.where((prev_index >= 0) & (prev_index < k - 1), prev_index + 1, 0)


# --- synchronous episodes ---------------------------------------------------------------------


class EpisodeRolloutBuffer(DictRolloutBuffer):
    """``DictRolloutBuffer`` whose minibatches draw only from the steps marked valid."""

    def reset(self) -> None:
        super().reset()
        self.valid = np.zeros((self.buffer_size, self.n_envs), dtype=bool)

    def get(self, batch_size: int | None = None):  # type: ignore[override]
        if not self.generator_ready:
            # SB3's layout: [n_steps, n_envs, ...] -> [n_envs * n_steps, ...], env-major.
            for key, obs in self.observations.items():
                self.observations[key] = self.swap_and_flatten(obs)
            for name in ("actions", "values", "log_probs", "advantages", "returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        indices = np.random.permutation(np.flatnonzero(self.valid.swapaxes(0, 1).reshape(-1)))
        batch_size = batch_size or len(indices)
        for start in range(0, len(indices), batch_size):
            yield self._get_samples(indices[start:start + batch_size])


class SyncEpisodePPO(PPO):
    """PPO updated after every env played exactly one full episode (the paper's protocol,
    following Ankile et al. 2024), as with auto-reset disabled.

    Each rollout resets all envs and steps them until every one has ended its episode; the
    steps an env takes after its episode ended (SB3's ``VecEnv`` auto-resets and steps all envs
    together) are left out of the update and out of the success statistics, though they count
    as env steps. ``n_steps`` must be at least the env's time limit.

    SB3's episode statistics (``ep_info_buffer``, ``ep_success_buffer``: the rolling success
    rate, ``rollout/ep_rew_mean``) cover exactly the last rollout's ``n_envs`` episodes. With
    SB3's window of the last 100 episodes to end they would hold the slowest of a rollout —
    with more than 100 envs, the time-outs only, since successes end early.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, rollout_buffer_class=EpisodeRolloutBuffer, **kwargs)

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        if self.env is not None and self._stats_window_size != self.env.num_envs:
            self._stats_window_size = self.env.num_envs
            self.ep_info_buffer = None  # rebuilt by SB3 with the new window
        return super()._setup_learn(*args, **kwargs)

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback,
                         rollout_buffer: EpisodeRolloutBuffer, n_rollout_steps: int) -> bool:
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()
        self._last_obs = env.reset()
        self._last_episode_starts = np.ones(env.num_envs, dtype=bool)
        active = np.ones(env.num_envs, dtype=bool)
        dones = np.zeros(env.num_envs, dtype=bool)
        while active.any():
            if rollout_buffer.pos == n_rollout_steps:
                raise RuntimeError(f"an episode lasted more than n_steps={n_rollout_steps}; with "
                                   "sync_episodes, n_steps must cover the env's time limit")
            with torch.no_grad():
                actions, values, log_probs = self.policy(obs_as_tensor(self._last_obs,
                                                                       self.device))
            actions = actions.cpu().numpy()
            new_obs, rewards, dones, infos = env.step(actions)
            self.num_timesteps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer([infos[i] for i in np.flatnonzero(active)], dones[active])
            # A time limit is not a terminal state: bootstrap it (SB3 issue #633).
            for i in np.flatnonzero(dones & active):
                if infos[i].get("TimeLimit.truncated", False):
                    terminal = self.policy.obs_to_tensor(infos[i]["terminal_observation"])[0]
                    with torch.no_grad():
                        rewards[i] += self.gamma * self.policy.predict_values(terminal)[0].item()
            rollout_buffer.valid[rollout_buffer.pos] = active
            rollout_buffer.add(self._last_obs, actions.reshape(-1, 1), rewards,
                               self._last_episode_starts, values, log_probs)
            self._last_obs, self._last_episode_starts = new_obs, dones
            active &= ~dones
        # Rows past the longest episode stay zero and invalid; the GAE pass sees them as the
        # end of every episode, which each valid row's episode already is.
        rollout_buffer.pos, rollout_buffer.full = rollout_buffer.buffer_size, True
        last_values = torch.zeros(env.num_envs, 1)
        rollout_buffer.compute_returns_and_advantage(last_values=last_values,
                                                     dones=np.ones(env.num_envs))
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True


# --- warm start -----------------------------------------------------------------------------


def warm_start(model: PPO, steps: int, smoothing: float, k: int, epochs: int = 20,
               batch_size: int = 1024) -> int:
    """Clone the open-loop (SAME) choice into the selector before RL; returns env steps used.

    An untrained selector is worse than the base run open-loop (its argmax sticks to one index,
    i.e. closed-loop execution); starting PPO from Vanilla-O behaviour lets it begin where the
    base is best. ``smoothing`` keeps exploration: the target is ``1 − smoothing`` on the SAME
    candidate and ``smoothing`` spread over all valid ones.
    """
    env = model.get_env()
    joint = isinstance(env.action_space, gym.spaces.Box)  # [index, residual...]: residual 0
    obs = env.reset()
    prev = np.full(env.num_envs, -1)
    batches: list[dict[str, np.ndarray]] = []
    targets: list[np.ndarray] = []
    for _ in range(max(1, steps // env.num_envs)):
        action = open_loop_indices(prev, k)
        batches.append({key: value.copy() for key, value in obs.items()})
        targets.append(action)
        step = (np.column_stack([action, np.zeros((len(action), env.action_space.shape[0] - 1))])
                if joint else action)
        obs, _, dones, infos = env.step(step)
        prev = np.where(dones, -1, [info["tas_index"] for info in infos])
    data = {key: torch.as_tensor(np.concatenate([b[key] for b in batches]))
            for key in batches[0]}
    target = torch.as_tensor(np.concatenate(targets))
    policy = model.policy
    policy.set_training_mode(True)
    n = len(target)
    for _ in range(epochs):
        for idx in torch.randperm(n).split(batch_size):
            logits = policy.selector_logits({key: v[idx] for key, v in data.items()})
            mask = data["mask"][idx] > 0.5
            logp = torch.log_softmax(logits, dim=-1)
            uniform = (logp * mask).sum(-1) / mask.sum(-1)
            loss = -((1 - smoothing) * logp.gather(1, target[idx, None]).squeeze(1)
                     + smoothing * uniform).mean()
            policy.optimizer.zero_grad()
            loss.backward()
            policy.optimizer.step()
    policy.set_training_mode(False)
    return len(batches) * env.num_envs


# --- progress, evaluation, checkpoints ------------------------------------------------------


def default_update_threads() -> int:
    """The CPUs this process may run on, at most 4 (past that, PPO's minibatches of a few
    thousand rows gain little)."""
    return max(1, min(_cpus(), 4))


def _cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def shared_cores_warning(update_threads: int, load: float, cpus: int) -> str | None:
    """A warning when PPO's update threads (``update_threads``; 0: the default,
    :func:`default_update_threads`) and the jobs already running (``load``: the 1-min load
    average, rounded) would together want more than ``cpus`` cores, else None. Two runs each
    updating on both of this project's 2 cores took 42–49 s per 8,192-step update, against
    5 s each with one update thread."""
    threads = update_threads or default_update_threads()
    if threads < 2 or round(load) + threads <= cpus:
        return None
    return (f"other jobs keep the CPUs busy (load {load:.1f} on {cpus}) and PPO's update will "
            f"run on {threads} threads: while they run, pass --hyperparams update_threads:1 "
            "(oversubscribed threads can slow every job tenfold)")


class PhaseThreads(BaseCallback):
    """torch's thread count per phase of PPO: ``rollout`` threads while collecting (and
    evaluating), ``update`` threads for the gradient steps that follow each rollout, and
    ``rollout`` again once training ends."""

    def __init__(self, rollout: int, update: int) -> None:
        super().__init__()
        self.rollout, self.update = rollout, update

    def _on_rollout_start(self) -> None:
        torch.set_num_threads(self.rollout)

    def _on_rollout_end(self) -> None:
        torch.set_num_threads(self.update)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        torch.set_num_threads(self.rollout)


class TrainMonitor(BaseCallback):
    """Rich progress, learning-curve rows, periodic evaluation and checkpoints.

    :param config: the run's config
    :param evaluate_selector: runs an evaluation of the current selector
    :param total: env steps the run ends at
    """

    def __init__(self, config: TASTrainConfig, evaluate_selector: Callable[[int], EvalResult],
                 total: int, console: Console) -> None:
        super().__init__()
        self.config, self.evaluate_selector, self.total = config, evaluate_selector, total
        self.console = console
        self.run_dir = config.run_dir
        self.curve_path = self.run_dir / "learning_curve.csv"
        label = METHOD_LABELS.get(config.method, config.method)  # e.g. "TAS + residual"
        self.progress = Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[stats]}"), TimeElapsedColumn(),
                                 console=console)
        self.task = None
        self.decisions = self.updates = 0
        self.wall_start = 0.0
        self.wall_offset = 0.0
        self.steps_at_start = 0
        self.next_eval = self.next_checkpoint = 0
        self.last_eval = ""
        self.best_eval = -1.0

    @property
    def env_steps(self) -> int:
        return self.num_timesteps * self.config.env_steps_per_step

    def _on_training_start(self) -> None:
        self.steps_at_start = self.env_steps
        self.wall_start = time.time()
        # A resumed run continues its learning curve, from its checkpoint: rows logged after
        # it (a run stopped between checkpoints) are dropped, so the curve stays one history.
        rows = _read_curve(self.curve_path)
        kept = [r for r in rows if int(r["env_steps"]) <= self.env_steps]
        if len(kept) < len(rows):
            with self.curve_path.open("w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                writer.writeheader()
                writer.writerows(kept)
            rows = kept
        if rows:
            self.wall_offset = float(rows[-1]["wall_time_s"])
            self.decisions, self.updates = int(rows[-1]["decisions"]), int(rows[-1]["updates"])
            evals = [float(r["eval_success"]) for r in rows if r["eval_success"] != ""]
            self.best_eval = max(evals, default=-1.0)
        freq_eval, freq_ckpt = self.config.eval_freq, self.config.checkpoint_freq
        self.next_eval = (self.env_steps // freq_eval + 1) * freq_eval if freq_eval else 0
        self.next_checkpoint = (self.env_steps // freq_ckpt + 1) * freq_ckpt
        self.task = self.progress.add_task("train", total=self.total,
                                           completed=self.env_steps, stats="")
        self.progress.start()

    def _on_step(self) -> bool:
        # With sync_episodes only the steps of unfinished episodes are decisions trained on.
        active = self.locals.get("active")
        self.decisions += int(active.sum()) if active is not None else self.training_env.num_envs
        self.progress.update(self.task, completed=self.env_steps)
        return True

    def _on_rollout_end(self) -> None:
        steps = self.env_steps
        self.updates += 1  # the PPO update that follows this rollout
        wall = self.wall_offset + time.time() - self.wall_start
        sps = (steps - self.steps_at_start) / max(time.time() - self.wall_start, 1e-9)
        success = self.model.ep_success_buffer
        # The first episodes to end are the quick successes: no rate until ten have ended.
        rolling = float(np.mean(success)) if len(success) >= 10 else math.nan
        row: dict[str, Any] = {"env_steps": steps, "updates": self.updates,
                               "decisions": self.decisions,
                               "wall_time_s": round(wall, 1), "rolling_success": rolling,
                               "eval_success": "", "eval_ci_low": "", "eval_ci_high": ""}
        if self.next_eval and steps >= self.next_eval:
            summary = self.evaluate_selector(steps).summary()
            row.update(eval_success=summary["success_rate"], eval_ci_low=summary["success_ci_low"],
                       eval_ci_high=summary["success_ci_high"])
            self.logger.record("eval/success_rate", summary["success_rate"])
            self.last_eval = f" eval {100 * summary['success_rate']:.1f}%"
            if summary["success_rate"] > self.best_eval:
                # Chosen on the evaluation seeds: report it on held-out ones
                # (benchmarks/eval_tas_checkpoint.py), never on these.
                self.best_eval = summary["success_rate"]
                self.model.save(self.run_dir / "best_model.zip")
                (self.run_dir / "best_model.json").write_text(json.dumps(
                    {"env_steps": steps, "eval_success": self.best_eval,
                     "eval_episodes": self.config.eval_episodes,
                     "eval_seed": self.config.eval_seed}, indent=2) + "\n")
            self.next_eval = (steps // self.config.eval_freq + 1) * self.config.eval_freq
        if steps >= self.next_checkpoint:
            self.model.save(self.run_dir / "checkpoints" / f"step_{steps}.zip")
            self.next_checkpoint = (steps // self.config.checkpoint_freq + 1) * \
                self.config.checkpoint_freq
        _append_csv(self.curve_path, row)
        self.logger.record("rollout/decisions", self.decisions)
        self.progress.update(self.task, completed=steps, stats=(
            f"updates {self.updates}  "
            f"decisions {self.decisions:,}  SR(roll) {100 * rolling:.1f}%"
            f"{self.last_eval}  {sps:,.0f} steps/s"))

    def _on_training_end(self) -> None:
        self.progress.stop()


def _append_csv(path: Path, row: dict[str, Any]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


def _read_curve(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def plot_learning_curve(run_dir: Path, base_success: float | None = None) -> Path:
    """``learning_curve.png``: rolling (stochastic) and evaluation (argmax) success."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _read_curve(run_dir / "learning_curve.csv")
    steps = np.array([float(r["env_steps"]) for r in rows])
    rolling = np.array([float(r["rolling_success"]) for r in rows])
    evals = [r for r in rows if r["eval_success"] != ""]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, 100 * rolling, label="training episodes (rolling, sampled)", alpha=0.7)
    if evals:
        x = np.array([float(r["env_steps"]) for r in evals])
        y = np.array([float(r["eval_success"]) for r in evals])
        lo = np.array([float(r["eval_ci_low"]) for r in evals])
        hi = np.array([float(r["eval_ci_high"]) for r in evals])
        # Wilson bounds are clipped to [0, 1]: rounding can put them a hair inside y.
        yerr = 100 * np.clip([y - lo, hi - y], 0.0, None)
        ax.errorbar(x, 100 * y, yerr=yerr, fmt="o-",
                    label="evaluation (argmax, 95% CI)")
    if base_success is not None:
        ax.axhline(100 * base_success, color="grey", ls="--", label="base, Vanilla-O")
    ax.set(xlabel="env steps", ylabel="success rate (%)", ylim=(0, 100), title=run_dir.name)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    path = run_dir / "learning_curve.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint with the most env steps in ``run_dir/checkpoints``, if any."""
    ckpts = sorted((run_dir / "checkpoints").glob("step_*.zip"),
                   key=lambda p: int(p.stem.split("_")[1]))
    return ckpts[-1] if ckpts else None


# --- the run --------------------------------------------------------------------------------


def train(config: TASTrainConfig, resume: bool = False, command: str | None = None,
          console: Console | None = None) -> dict[str, Any]:
    """Train (or, with ``resume``, continue) the run ``config`` describes.

    :param config: the run (to resume: :meth:`TASTrainConfig.load`, ``n_timesteps`` raised)
    :param resume: continue from the latest checkpoint of the run folder
    :param command: the command line, appended to ``command.txt``
    :param console: where progress and the final table go
    :return: the final evaluation (``final_eval.json``'s content; empty if skipped)
    """
    console = console or Console()
    run_dir = config.run_dir
    if not resume and (run_dir / "config.json").exists():
        raise FileExistsError(f"{run_dir} already holds a run: pass --resume to continue it, "
                              "or choose another --name")
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    if command:
        with (run_dir / "command.txt").open("a") as f:
            f.write(command + "\n")

    torch.set_num_threads(config.torch_threads)
    if hasattr(os, "getloadavg"):
        warning = shared_cores_warning(config.update_threads, os.getloadavg()[0], _cpus())
        if warning:
            console.print(f"[yellow]warning:[/] {warning}")
    set_random_seed(config.seed)
    base = load_base(config.base)
    venv = make_train_env(config, base)
    algo = SyncEpisodePPO if config.sync_episodes else PPO
    ckpt = latest_checkpoint(run_dir) if resume else None
    if resume and ckpt is None:
        raise FileNotFoundError(f"{run_dir} has no checkpoint to resume from")
    if ckpt is not None:
        # The env's current spaces: bounds may change between versions of an env (the selector
        # reads none of them); a change of shape still fails when the weights are loaded.
        spaces = {"observation_space": venv.observation_space, "action_space": venv.action_space}
        model = algo.load(ckpt, env=venv, device="cpu", custom_objects=spaces)
        model.tensorboard_log = str(run_dir / "tb")  # the saved one may name another folder
        console.print(f"resuming {run_dir} from {ckpt.name} ({model.num_timesteps:,} env steps)")
    else:
        ppo = config.ppo_kwargs
        ppo["learning_rate"] = learning_rate_schedule(ppo["learning_rate"])
        limit = gym.spec(config.env).max_episode_steps
        if config.sync_episodes and "n_steps" not in config.hyperparams and limit:
            ppo["n_steps"] = limit  # room for one whole episode per env
        model = algo(config.policy_name, venv,
                     policy_kwargs=selector_policy_kwargs(config, base),
                     tensorboard_log=str(run_dir / "tb"), seed=config.seed, device="cpu",
                     **ppo)
        if config.init_selector:
            from tas_sb3.tas.agent import load_selector

            source = load_selector(config.init_selector)
            load_selector_weights(model.policy, source.model.policy)
            # Stage 1's env steps count: the run's step axis continues from them, and stage 2
            # (the residual) starts at once.
            model.num_timesteps = source.model.num_timesteps
            model.policy.set_stage(STAGE_FROZEN if config.residual == "tas-frozen"
                                   else STAGE_JOINT)
            write_switch(run_dir, model.num_timesteps, config)
            console.print(f"selector and value network from {config.init_selector} "
                          f"({source.model.num_timesteps:,} env steps of TAS); residual on")
        elif config.warm_start_steps and config.residual != "base" and not config.finetune:
            model.num_timesteps = warm_start(model, config.warm_start_steps,
                                             config.warm_start_smoothing, config.k)
            console.print(f"warm start: cloned open-loop choices from "
                          f"{model.num_timesteps:,} env steps")

    def evaluate_selector(steps: int) -> EvalResult:
        result = evaluate(tas_executor(model, base, config), lambda: make_env(config),
                          config.eval_episodes, n_envs=min(50, config.eval_episodes),
                          base_seed=config.eval_seed, name=config.method, progress=False)
        result.save(run_dir / "eval" / f"step_{steps}")
        return result

    callbacks: list[BaseCallback] = [
        TrainMonitor(config, evaluate_selector, config.n_timesteps, console),
        PhaseThreads(config.torch_threads, config.update_threads or default_update_threads())]
    schedule = None
    if config.residual in ("tas-frozen", "joint"):
        stage = STAGE_FROZEN if config.residual == "tas-frozen" else STAGE_JOINT
        schedule = ResidualSchedule(stage, config.residual_threshold)
        callbacks.append(schedule)
    scale = config.env_steps_per_step
    remaining = (config.n_timesteps - model.num_timesteps * scale) // scale
    if remaining > 0:
        model.learn(remaining, callback=callbacks, reset_num_timesteps=False, tb_log_name="PPO")
    if schedule is not None and schedule.switched_at is not None:
        write_switch(run_dir, schedule.switched_at, config)
        console.print(f"residual switched on at {schedule.switched_at:,} env steps")
    model.save(run_dir / "model.zip")
    # The final state is the latest checkpoint too, so --resume continues from it.
    model.save(run_dir / "checkpoints" / f"step_{model.num_timesteps * scale}.zip")
    venv.close()

    final: dict[str, Any] = {}
    if config.final_eval_episodes:
        final = final_evaluation(model, base, config, console)
    plot_learning_curve(run_dir, final.get("base", {}).get("success_rate"))
    console.print(f"run folder: {run_dir}")
    return final


def write_switch(run_dir: Path, env_steps: int, config: TASTrainConfig) -> None:
    """``residual_switch.json``: when the residual was switched on."""
    (run_dir / "residual_switch.json").write_text(json.dumps(
        {"env_steps": env_steps, "threshold": config.residual_threshold,
         "init_selector": config.init_selector, "stage": config.residual}, indent=2) + "\n")


def tas_executor(model: PPO, base: Any, config: TASTrainConfig,
                 deterministic: bool = True) -> Executor:
    """The trained ``model`` over ``base`` on the runner's executor interface, as trained: the
    selector (TAS), or the residual on the base run open-loop, or TAS + residual."""
    probe = make_env(config)
    spaces_ = (probe.observation_space, probe.action_space)
    probe.close()
    if config.finetune:
        return FineTuneExecutor(model, base, config.k)
    if config.residual == "base":
        return ResidualExecutor(model, base, OpenLoopExecutor(base, n_action_steps=config.k),
                                *spaces_, config.residual_scale, config.normalize_obs)
    residual = (None if config.residual == "none"
                else ResidualAction(base, spaces_[1], config.residual_scale))
    return TASExecutor(model, base, *spaces_, k=config.k, prev_index=config.prev_index,
                       deterministic=deterministic, residual=residual,
                       synchronous=config.synchronous, obs_history=config.obs_history)


def final_evaluation(model: PPO, base: Any, config: TASTrainConfig,
                     console: Console) -> dict[str, Any]:
    """Base (Vanilla-O, ``k`` actions per chunk) vs TAS on the same episodes and seeds, through
    the one evaluation runner; writes ``final_eval.json`` and prints the table."""
    n = config.final_eval_episodes
    results = {}
    method = config.method
    for key, executor in (("base", OpenLoopExecutor(base, n_action_steps=config.k)),
                          (method, tas_executor(model, base, config))):
        result = evaluate(executor, lambda: make_env(config), n, n_envs=min(50, n),
                          base_seed=config.eval_seed, name=key)
        result.save(config.run_dir / "final_eval" / key)
        results[key] = result.summary()
    steps = model.num_timesteps * config.env_steps_per_step
    final = {**results, "method": method, "env_steps": steps, "n_episodes": n,
             "eval_seed": config.eval_seed}
    (config.run_dir / "final_eval.json").write_text(json.dumps(final, indent=2) + "\n")

    table = Table(title=f"{config.env} ({config.obs_type}), base {config.base}: "
                        f"{n} episodes, seeds {config.eval_seed}..{config.eval_seed + n - 1}")
    for column in ("executor", "SR", "95% CI", "max coverage", "length"):
        table.add_column(column, justify="left" if column == "executor" else "right")
    for label, s in ((f"base, Vanilla-O ({config.k} steps)", results["base"]),
                     (f"{METHOD_LABELS[method]} ({steps:,} env steps)",
                      results[method])):
        table.add_row(label, f"{100 * s['success_rate']:.1f}%",
                      f"[{100 * s['success_ci_low']:.1f}, {100 * s['success_ci_high']:.1f}]",
                      f"{s['mean_max_coverage']:.3f}", f"{s['mean_length']:.1f}")
    console.print(table)
    return final
