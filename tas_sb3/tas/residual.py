"""Residual RL on top of a frozen base or of TAS (paper §IV-C, ResiP-style).

The executed action is ``a = base + scale · residual`` in the base's normalized action units
(env units for a base without an ``action_normalizer``), clipped to the env's bounds, with the
residual in ``[-1, 1]``. What "base" is decides the configuration:

* :class:`ResidualVecEnvWrapper` / :class:`ResidualWrapper` — the base action comes from an
  executor: the chunking policy run open-loop (a new chunk every ``n`` steps; standard residual
  RL) or a frozen, trained TAS selector (:class:`~tas_sb3.executors.tas.TASExecutor`). The
  observation is ``{"obs", "base_action"}``; train it with ``PPO("ResidualPolicy", env)``.
* :class:`TASResidualVecEnvWrapper` — one action ``[index, residual…]`` picks a TAS candidate and
  corrects it; ``PPO("TASResidualPolicy", env)`` outputs both, a categorical and a Gaussian
  whose log-probabilities add. Its ``stage`` switches the residual on (with the selector frozen
  or trained jointly): :class:`ResidualSchedule` does so once the rolling success passes a
  threshold, the paper's two-stage schedule.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn
from torch import nn
from torch.distributions import Categorical, Normal

from tas_sb3.chunking.base import check_action_space, check_chunking_policy
from tas_sb3.executors.base import Executor
from tas_sb3.executors.tas import split_joint_action
from tas_sb3.executors.vanilla import OpenLoopExecutor
from tas_sb3.tas.engine import SuccessReward
from tas_sb3.tas.policies import (
    CandidateFrame,
    CosineSelector,
    SelectorBatch,
    SelectorInputs,
    _last,
    _Layout,
    _mlp,
    masked_logits,
)
from tas_sb3.tas.vec import TASVecEnvWrapper

__all__ = [
    "ResidualAction",
    "ResidualExecutor",
    "ResidualPolicy",
    "ResidualSchedule",
    "ResidualVecEnvWrapper",
    "ResidualWrapper",
    "TASResidualPolicy",
    "TASResidualVecEnvWrapper",
]

STAGE_TAS, STAGE_FROZEN, STAGE_JOINT = 0, 1, 2
"""Stages of :class:`TASResidualPolicy`: selector only; residual on a frozen (argmax)
selector; both trained."""


class ResidualAction:
    """``base + scale · clip(residual, −1, 1)`` in the base's normalized units, clipped to the
    env's action bounds.

    :param base: the frozen chunking policy (its ``action_normalizer``, if any, sets the units)
    :param action_space: the env's 1-D ``Box`` action space
    :param scale: residual scale (ResiP: 0.1)
    """

    def __init__(self, base: Any, action_space: spaces.Space, scale: float = 0.1) -> None:
        check_action_space(base, action_space, "residual RL corrects continuous actions")
        if not scale > 0:
            raise ValueError(f"residual_scale must be > 0, got {scale!r}")
        self.scale = float(scale)
        self.normalizer = getattr(base, "action_normalizer", None)
        self.low, self.high = action_space.low, action_space.high

    def normalized(self, actions: np.ndarray) -> np.ndarray:
        """Env-unit actions in the residual's units."""
        return actions if self.normalizer is None else self.normalizer.normalize(actions)

    def __call__(self, base_action: np.ndarray, residual: np.ndarray) -> np.ndarray:
        residual = np.clip(np.asarray(residual, dtype=np.float32), -1.0, 1.0)
        # The normalization is affine: a step of d in normalized units is d · span / 2 in env
        # units, so a zero residual leaves the base action bit for bit.
        unit = 1.0 if self.normalizer is None else \
            0.5 * (self.normalizer.high - self.normalizer.low)
        corrected = np.asarray(base_action, dtype=np.float32) + self.scale * residual * unit
        return np.clip(corrected, self.low, self.high).astype(np.float32)


class _ResidualCore:
    """What both residual wrappers do, for a batch of envs: the executor's base actions, the
    observation ``{"obs", "base_action"}`` and the executed action."""

    def __init__(self, base: Any, executor: Executor, n_envs: int,
                 observation_space: spaces.Space, action_space: spaces.Space, scale: float,
                 sparse_reward: bool, normalize_obs: bool) -> None:
        check_chunking_policy(base)
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(f"the residual wrapper needs a Box observation space, got "
                            f"{observation_space}")
        self.action = ResidualAction(base, action_space, scale)
        self.executor = executor
        self.n_envs = n_envs
        self.obs_normalizer = getattr(base, "obs_normalizer", None) if normalize_obs else None
        self.success_reward = SuccessReward(n_envs, sparse_reward)
        dim = action_space.shape[0]
        self.observation_space = spaces.Dict({
            "obs": spaces.Box(-np.inf, np.inf, observation_space.shape, np.float32),
            "base_action": spaces.Box(-np.inf, np.inf, (dim,), np.float32)})
        self.base_action = np.zeros((n_envs, dim), dtype=np.float32)

    def observation(self, obs: np.ndarray, base_action: np.ndarray) -> dict[str, np.ndarray]:
        obs = np.asarray(obs, dtype=np.float32)
        if self.obs_normalizer is not None:
            obs = self.obs_normalizer.normalize(obs)
        return {"obs": obs.astype(np.float32),
                "base_action": self.action.normalized(base_action).astype(np.float32)}

    def reset(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        self.executor.reset(self.n_envs)
        self.success_reward.reset()
        self.base_action = self.executor.act(obs, np.ones(self.n_envs, dtype=bool))
        return self.observation(obs, self.base_action)

    def act(self, residual: np.ndarray) -> np.ndarray:
        residual = np.asarray(residual, dtype=np.float32).reshape(self.base_action.shape)
        self.residual = residual
        self.executed = self.action(self.base_action, residual)
        return self.executed

    def annotate(self, infos: Sequence[dict[str, Any]]) -> None:
        for e, info in enumerate(infos):
            info["base_action"] = self.base_action[e].copy()
            info["residual_action"] = self.residual[e].copy()
            info["executed_action"] = self.executed[e].copy()

    def advance(self, obs: np.ndarray, episode_start: np.ndarray) -> dict[str, np.ndarray]:
        self.base_action = self.executor.act(obs, episode_start)
        return self.observation(obs, self.base_action)


class ResidualVecEnvWrapper(VecEnvWrapper):
    """Residual RL over an SB3 ``VecEnv``: ``Box(-1, 1, (A,))`` residuals on the actions of an
    executor (one batched base call per step for all envs).

    ``info`` gains ``base_action``, ``residual_action`` and ``executed_action`` (env units). The
    ``terminal_observation`` of an ended episode carries the base action of its last step (the
    base is not queried on the terminal observation).

    :param venv: vec env with a 1-D ``Box`` action space and a ``Box`` observation space
    :param base_policy: the frozen chunking policy
    :param executor: where base actions come from (default: ``OpenLoopExecutor(base_policy,
        n_action_steps)``; a :class:`~tas_sb3.executors.tas.TASExecutor` for TAS(frozen))
    :param n_action_steps: actions per chunk of the default open-loop executor
    :param residual_scale: scale of the residual in normalized units (ResiP: 0.1)
    :param sparse_reward: 1 on an episode's first successful step, else 0 (the paper's reward)
    :param normalize_obs: map ``"obs"`` with the base's ``obs_normalizer`` (to ~[-1, 1])
    """

    def __init__(self, venv: VecEnv, base_policy: Any, executor: Executor | None = None,
                 n_action_steps: int = 8, residual_scale: float = 0.1,
                 sparse_reward: bool = True, normalize_obs: bool = True) -> None:
        executor = executor or OpenLoopExecutor(base_policy, n_action_steps)
        self.core = _ResidualCore(base_policy, executor, venv.num_envs, venv.observation_space,
                                  venv.action_space, residual_scale, sparse_reward,
                                  normalize_obs)
        dim = venv.action_space.shape[0]
        super().__init__(venv, self.core.observation_space,
                         spaces.Box(-1.0, 1.0, (dim,), np.float32))

    def reset(self) -> dict[str, np.ndarray]:
        return self.core.reset(np.asarray(self.venv.reset()))

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(self.core.act(actions))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        infos = [dict(info) for info in infos]
        self.core.annotate(infos)
        rewards, _ = self.core.success_reward(rewards, infos, dones)
        for e in np.flatnonzero(dones):
            terminal = np.asarray(infos[e]["terminal_observation"])[None]
            ended = self.core.observation(terminal, self.core.base_action[e:e + 1])
            infos[e]["terminal_observation"] = {key: v[0] for key, v in ended.items()}
        return (self.core.advance(np.asarray(obs), dones), rewards.astype(np.float32), dones,
                infos)


class ResidualWrapper(gym.Wrapper[dict[str, np.ndarray], np.ndarray, Any, Any]):
    """:class:`ResidualVecEnvWrapper` for one gymnasium env (the same mechanism, a batch of 1).

    Example::

        >>> from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy
        >>> env = ResidualWrapper(ChunkPositionEnv(), StepStampChunkPolicy(horizon=10),
        ...                       sparse_reward=False)
        >>> env.action_space
        Box(-1.0, 1.0, (2,), float32)
        >>> obs, _ = env.reset(seed=0)
        >>> sorted(obs)
        ['base_action', 'obs']
    """

    def __init__(self, env: gym.Env, base_policy: Any, executor: Executor | None = None,
                 n_action_steps: int = 8, residual_scale: float = 0.1,
                 sparse_reward: bool = True, normalize_obs: bool = True) -> None:
        super().__init__(env)
        executor = executor or OpenLoopExecutor(base_policy, n_action_steps)
        self.core = _ResidualCore(base_policy, executor, 1, env.observation_space,
                                  env.action_space, residual_scale, sparse_reward, normalize_obs)
        self.observation_space = self.core.observation_space
        self.action_space = spaces.Box(-1.0, 1.0, env.action_space.shape, np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return _first(self.core.reset(np.asarray(obs)[None])), info

    def step(self, action: np.ndarray
             ) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(self.core.act(action)[0])
        info = dict(info)
        self.core.annotate([info])
        done = terminated or truncated
        rewards, _ = self.core.success_reward(np.array([reward]), [info], np.array([done]))
        if done:  # no base call on the last observation: reset() starts the next episode
            next_obs = self.core.observation(np.asarray(obs)[None], self.core.base_action)
        else:
            next_obs = self.core.advance(np.asarray(obs)[None], np.zeros(1, dtype=bool))
        return _first(next_obs), float(rewards[0]), terminated, truncated, info


class ResidualExecutor(Executor):
    """A trained residual policy over an executor's base actions, on the evaluation runner's
    interface (the mechanism of :class:`ResidualVecEnvWrapper`).

    :param model: SB3 model (or policy) over ``{"obs", "base_action"}`` observations
    :param base_policy: the frozen chunking policy
    :param executor: where base actions come from, as in training
    :param observation_space: the env's observation space
    :param action_space: the env's action space
    :param residual_scale: as in training
    :param normalize_obs: as in training
    """

    name = "residual"

    def __init__(self, model: Any, base_policy: Any, executor: Executor,
                 observation_space: spaces.Space, action_space: spaces.Space,
                 residual_scale: float = 0.1, normalize_obs: bool = True) -> None:
        super().__init__(base_policy)
        self.model, self.executor = model, executor
        self._args = (observation_space, action_space, residual_scale, True, normalize_obs)
        self.core: _ResidualCore | None = None

    def reset(self, n_envs: int) -> None:
        super().reset(n_envs)
        self.core = _ResidualCore(self.policy, self.executor, n_envs, *self._args)

    def act(self, obs: Any, episode_start: Any) -> np.ndarray:
        obs, start = self._check_batch(obs, episode_start)
        assert self.core is not None
        observation = self.core.reset(obs) if start.all() else self.core.advance(obs, start)
        residual, _ = self.model.predict(observation, deterministic=True)
        return self.core.act(residual)


def _first(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {key: value[0] for key, value in batch.items()}


class TASResidualVecEnvWrapper(TASVecEnvWrapper):
    """TAS whose chosen candidate is corrected by a residual: action ``[index, residual…]``.

    Observations, rewards and ``info`` are those of :class:`TASVecEnvWrapper` (plus
    ``residual_action`` and ``executed_action``); a zero residual executes exactly what TAS
    does. The action space is ``Box([0, −1, …], [k − 1, 1, …])``; the index is rounded.

    :param venv: see :class:`TASVecEnvWrapper`
    :param base_policy: the frozen chunking policy
    :param residual_scale: scale of the residual in normalized units
    :param kwargs: ``k``, ``coherence_coef``, ``sparse_reward``, ``prev_index``
    """

    def __init__(self, venv: VecEnv, base_policy: Any, residual_scale: float = 0.1,
                 **kwargs: Any) -> None:
        super().__init__(venv, base_policy, **kwargs)
        self.residual = ResidualAction(base_policy, venv.action_space, residual_scale)
        dim = base_policy.action_dim
        self.action_space = spaces.Box(np.array([0.0] + [-1.0] * dim, dtype=np.float32),
                                       np.array([self.k - 1.0] + [1.0] * dim, dtype=np.float32))

    def step_async(self, actions: np.ndarray) -> None:
        index, self._residual = split_joint_action(actions, self.num_envs, self.k)
        self._executed = self.residual(self.engine.select(index), self._residual)
        self.venv.step_async(self._executed)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = super().step_wait()
        for e, info in enumerate(infos):
            info["residual_action"] = self._residual[e].copy()
            info["executed_action"] = self._executed[e].copy()
        return obs, rewards, dones, infos


# --- policies -------------------------------------------------------------------------------


class ResidualPolicy(ActorCriticPolicy):
    """ResiP's residual actor-critic: 2 × 256 actor and critic, the actor's last layer starting
    at zero (a new policy executes the base unchanged), a fixed log-std (−1).

    Observations are :class:`ResidualVecEnvWrapper`'s ``{"obs", "base_action"}``, concatenated.
    Any ``ActorCriticPolicy`` keyword still applies (``net_arch``, ``log_std_init``, ...).
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space,
                 lr_schedule: Schedule, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("net_arch", {"pi": [256, 256], "vf": [256, 256]})
        kwargs.setdefault("log_std_init", -1.0)
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        nn.init.zeros_(self.action_net.weight)
        nn.init.zeros_(self.action_net.bias)
        self.log_std.requires_grad_(False)  # fixed exploration noise, as ResiP
        self.optimizer = self.optimizer_class(
            [p for p in self.parameters() if p.requires_grad], lr=lr_schedule(1),
            **self.optimizer_kwargs)


class TASResidualPolicy(ActorCriticPolicy):
    """One policy for TAS + residual: the space-aware selector picks a candidate index, a
    ResiP-style residual head (input: the selector's features and the chosen candidate) corrects
    it; the action is ``[index, residual…]``.

    ``log π(i, r | s) = log Cat(i | s) + log N(r | μ(s, a_i), σ)``, with the terms of the
    current :attr:`stage`: ``STAGE_TAS`` (0) — the residual is 0 and only the categorical
    counts; ``STAGE_FROZEN`` (1) — the selector is frozen and acts by argmax, only the Gaussian
    counts; ``STAGE_JOINT`` (2) — both. Switch with :meth:`set_stage`.

    :param candidate_frame: as for :class:`~tas_sb3.tas.policies.TASPolicy`
    :param selector_kwargs: :class:`~tas_sb3.tas.policies.CosineSelector` keywords
    :param residual_arch: hidden widths of the residual head (ResiP: 256, 256)
    :param log_std_init: the residual's fixed log-std (ResiP: −1)
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space,
                 lr_schedule: Schedule, *args: Any, candidate_frame: CandidateFrame | None = None,
                 selector_kwargs: dict[str, Any] | None = None,
                 residual_arch: Sequence[int] = (256, 256), **kwargs: Any) -> None:
        layout = _Layout.from_space(observation_space)
        if not isinstance(action_space, spaces.Box) or action_space.shape != (
                1 + layout.action_dim,):
            raise TypeError(f"TASResidualPolicy acts with [index, residual]: the action space "
                            f"must be a Box of shape ({1 + layout.action_dim},) (see "
                            f"TASResidualVecEnvWrapper), got {action_space}")
        self.layout = layout
        self.candidate_frame = candidate_frame
        self.selector_kwargs = dict(selector_kwargs or {})
        self.residual_arch = tuple(residual_arch)
        kwargs.setdefault("log_std_init", -1.0)
        super().__init__(observation_space, action_space, lr_schedule, *args,
                         features_extractor_class=SelectorInputs,
                         features_extractor_kwargs={"candidate_frame": candidate_frame},
                         **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        arch = self.net_arch
        pi, vf = (arch.get("pi", []), arch.get("vf", [])) if isinstance(arch, dict) else (arch,
                                                                                         arch)
        layout = self.layout
        self.selector = CosineSelector(layout, pi, self.activation_fn, **self.selector_kwargs)
        self.value_net = _mlp(layout.features_dim, vf, self.activation_fn, 1)
        self.residual_net = _mlp(layout.features_dim + layout.candidate_dim, self.residual_arch,
                                 self.activation_fn, layout.action_dim)
        if self.ortho_init:
            for net, out_gain in ((self.selector, 0.01), (self.value_net, 1.0),
                                  (self.residual_net, 0.01)):
                net.apply(partial(self.init_weights, gain=np.sqrt(2)))
                self.init_weights(_last(net), gain=out_gain)
        nn.init.zeros_(_last(self.residual_net).weight)
        nn.init.zeros_(_last(self.residual_net).bias)
        self.register_buffer("residual_log_std",
                             torch.full((layout.action_dim,), float(self.log_std_init)))
        self.register_buffer("stage", torch.tensor(STAGE_TAS))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    # --- stage ------------------------------------------------------------------------------

    def set_stage(self, stage: int) -> None:
        """Switch to ``STAGE_TAS``, ``STAGE_FROZEN`` or ``STAGE_JOINT``; freezing the selector
        stops its gradient (its parameters then stay exactly as they are)."""
        if stage not in (STAGE_TAS, STAGE_FROZEN, STAGE_JOINT):
            raise ValueError(f"stage must be 0 (TAS), 1 (frozen TAS + residual) or 2 (joint), "
                             f"got {stage}")
        self.stage.fill_(stage)
        self.selector.requires_grad_(stage != STAGE_FROZEN)

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        out = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self.set_stage(int(self.stage))
        return out

    # --- distribution -----------------------------------------------------------------------

    def _inputs(self, obs: PyTorchObs) -> SelectorBatch:
        """The selector's inputs (their flat features also feed the value and residual nets),
        from an observation batch preprocessed as SB3's ``extract_features`` does."""
        obs = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        return self.pi_features_extractor.inputs(obs)

    def selector_logits(self, obs: PyTorchObs) -> torch.Tensor:
        """Masked candidate logits ``[B, k]``."""
        return self._logits(self._inputs(obs))

    def _logits(self, batch: SelectorBatch) -> torch.Tensor:
        return masked_logits(self.selector, batch)

    def _terms(self, batch: SelectorBatch, index: torch.Tensor | None, residual: Any,
               deterministic: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Index, residual, log-prob and entropy; samples whatever ``index``/``residual``
        leave as None."""
        stage = int(self.stage)
        logits = self._logits(batch)
        cat = Categorical(logits=logits, validate_args=False)
        if index is None:
            greedy = deterministic or stage == STAGE_FROZEN
            index = logits.argmax(-1) if greedy else cat.sample()
        chosen = batch.candidates[torch.arange(len(index)), index]
        mean = self.residual_net(torch.cat([batch.features, chosen], dim=-1))
        normal = Normal(mean, self.residual_log_std.exp(), validate_args=False)
        if residual is None:
            if stage == STAGE_TAS:
                residual = torch.zeros_like(mean)
            else:
                residual = mean if deterministic else normal.sample()
        log_prob = torch.zeros(len(index))
        entropy = torch.zeros(len(index))
        if stage != STAGE_FROZEN:
            log_prob = log_prob + cat.log_prob(index)
            entropy = entropy + cat.entropy()
        if stage != STAGE_TAS:
            log_prob = log_prob + normal.log_prob(residual).sum(-1)
            entropy = entropy + normal.entropy().sum(-1)
        return index, residual, log_prob, entropy

    def forward(self, obs: PyTorchObs, deterministic: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch = self._inputs(obs)
        index, residual, log_prob, _ = self._terms(batch, None, None, deterministic)
        actions = torch.cat([index.unsqueeze(-1).float(), residual], dim=-1)
        return actions, self.value_net(batch.features), log_prob

    def evaluate_actions(self, obs: PyTorchObs, actions: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch = self._inputs(obs)
        index = actions[:, 0].round().long().clamp(0, self.layout.k - 1)
        _, _, log_prob, entropy = self._terms(batch, index, actions[:, 1:])
        return self.value_net(batch.features), log_prob, entropy

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> torch.Tensor:
        return self.forward(observation, deterministic)[0]

    def predict_values(self, obs: PyTorchObs) -> torch.Tensor:
        return self.value_net(self._inputs(obs).features)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        del data["features_extractor_class"], data["features_extractor_kwargs"]
        data.update(candidate_frame=self.candidate_frame, selector_kwargs=self.selector_kwargs,
                    residual_arch=self.residual_arch)
        return data


def load_selector_weights(policy: TASResidualPolicy, selector_policy: nn.Module) -> list[str]:
    """Copy a trained ``TASPolicy``'s selector and value network into ``policy`` (stage 1 of the
    two-stage schedule done elsewhere); returns the names copied."""
    source = selector_policy.state_dict()
    target = policy.state_dict()
    names = [n for n in source if n.split(".")[0] in ("selector", "value_net")]
    for name in names:
        if name not in target or target[name].shape != source[name].shape:
            raise ValueError(f"the selector does not fit this policy: {name} "
                             f"{tuple(source[name].shape)} vs "
                             f"{tuple(target[name].shape) if name in target else 'missing'}")
    policy.load_state_dict({**target, **{n: source[n] for n in names}})
    return names


class ResidualSchedule(BaseCallback):
    """The two-stage schedule: train TAS alone, then switch the residual on once the rolling
    success rate of the training episodes reaches ``threshold``.

    :param stage: what follows TAS: ``STAGE_FROZEN`` (TAS(frozen)+Residual) or ``STAGE_JOINT``
    :param threshold: rolling success that triggers the switch (the paper's example: 50%)
    :param min_episodes: episodes the rolling rate must span first
    """

    def __init__(self, stage: int, threshold: float = 0.5, min_episodes: int = 50) -> None:
        super().__init__()
        if stage not in (STAGE_FROZEN, STAGE_JOINT):
            raise ValueError(f"stage must be STAGE_FROZEN or STAGE_JOINT, got {stage}")
        self.target_stage, self.threshold, self.min_episodes = stage, threshold, min_episodes
        self.switched_at: int | None = None

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        # Decided before a rollout, so that every rollout is collected and trained in one stage.
        policy = self.model.policy
        if int(policy.stage) != STAGE_TAS:
            return
        success = self.model.ep_success_buffer
        if len(success) >= self.min_episodes and np.mean(success) >= self.threshold:
            policy.set_stage(self.target_stage)
            self.switched_at = self.num_timesteps
            self.logger.record("residual/switched_at", self.num_timesteps)


def register_residual_policies() -> None:
    """Make ``"ResidualPolicy"`` and ``"TASResidualPolicy"`` valid names for ``PPO``."""
    PPO.policy_aliases.update(ResidualPolicy=ResidualPolicy, TASResidualPolicy=TASResidualPolicy)
