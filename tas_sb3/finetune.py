"""The RL FineTune baseline (paper §V-B): PPO directly on a base policy's own parameters.

Unlike TAS and residual RL the base is **not** frozen: its network is the mean of a Gaussian
policy that acts in chunks, initialized from the behaviour-cloning weights.

* :class:`ChunkMacroWrapper` — one macro step executes the first ``n`` actions of a chunk (as
  Vanilla-O), the observation is the base's normalized observation history and the action the
  normalized chunk prefix ``[n × A]``; sparse success reward.
* :class:`FineTunePolicy` — ``PPO("FineTunePolicy", env, policy_kwargs={"base": name})``: the
  base network (dropout off) gives the mean, a learned log-std the spread, a 2 × 256 critic the
  value.
* :class:`FineTuneExecutor` — the fine-tuned network on the evaluation runner's interface.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from tas_sb3.chunking.policy import TorchChunkingPolicy, load_chunking_policy
from tas_sb3.executors.vanilla import OpenLoopExecutor
from tas_sb3.tas.engine import SuccessReward

__all__ = ["ChunkMacroWrapper", "FineTuneExecutor", "FineTunePolicy", "register_finetune_policy"]


def _padded(prefix: np.ndarray, horizon: int) -> np.ndarray:
    """``[B, n, A]`` -> ``[B, horizon, A]`` (the last action repeated; only the prefix runs)."""
    pad = np.repeat(prefix[:, -1:], horizon - prefix.shape[1], axis=1)
    return np.concatenate([prefix, pad], axis=1)


class ChunkMacroWrapper(gym.Wrapper[np.ndarray, np.ndarray, Any, Any]):
    """The base's own interface as an env: observe the normalized history, act with a chunk.

    :param env: the task env (a ``Box`` observation and 1-D ``Box`` action space)
    :param base: the chunking policy whose normalization and horizon define the interface
    :param n_action_steps: actions executed per macro step (Vanilla-O: 8)
    :param sparse_reward: 1 on the macro step where the episode first succeeds, else 0; with
        False, the sum of the task rewards
    """

    def __init__(self, env: gym.Env, base: TorchChunkingPolicy, n_action_steps: int = 8,
                 sparse_reward: bool = True) -> None:
        super().__init__(env)
        if not 1 <= n_action_steps <= base.horizon:
            raise ValueError(f"n_action_steps must lie in [1, horizon={base.horizon}]")
        self.base, self.n = base, n_action_steps
        c = base.obs_horizon
        dim = int(np.prod(env.observation_space.shape))
        self.observation_space = spaces.Box(-np.inf, np.inf, (c * dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (n_action_steps * base.action_dim,),
                                       np.float32)
        self.success_reward = SuccessReward(1, sparse_reward)
        self.history = np.zeros((1, c, *env.observation_space.shape), dtype=np.float32)

    def _obs(self) -> np.ndarray:
        return self.base.obs_normalizer.normalize(self.history).reshape(-1).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.history[:] = np.asarray(obs, dtype=np.float32)
        self.success_reward.reset()
        return self._obs(), info

    def step(self, action: np.ndarray
             ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        prefix = np.clip(np.asarray(action, dtype=np.float32), -1, 1).reshape(
            1, self.n, self.base.action_dim)
        actions = self.base.unnormalize_chunk(self.history, _padded(prefix, self.base.horizon))
        total, executed = 0.0, 0
        terminated = truncated = False
        info: dict[str, Any] = {}
        success = False
        for a in actions[0, :self.n]:
            obs, reward, terminated, truncated, info = self.env.step(a)
            executed += 1
            reward, hit = self.success_reward(np.array([reward]), [info],
                                              np.array([terminated or truncated]))
            total += float(reward[0])
            success = success or bool(hit[0])
            self.history = np.concatenate([self.history[:, 1:],
                                           np.asarray(obs, dtype=np.float32)[None, None]], 1)
            if terminated or truncated:
                break
        info = {**info, "env_steps": executed, "is_success": success}
        return self._obs(), total, terminated, truncated, info


class FineTunePolicy(ActorCriticPolicy):
    """A Gaussian actor whose mean is a copy of the base's network (trained), a learned
    log-std and a 2 × 256 critic.

    :param base: shipped checkpoint name or folder of the base to fine-tune
    :param n_action_steps: chunk prefix the actor outputs (must match the env)
    :param log_std_init: initial log-std in normalized action units (small: start at the base)
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space,
                 lr_schedule: Schedule, *args: Any, base: str = "pusht-keypoints-mlp",
                 n_action_steps: int = 8, log_std_init: float = -2.0, **kwargs: Any) -> None:
        net = load_chunking_policy(base)
        # Held outside nn.Module's registry until _build adds it (Module.__init__ has not run).
        object.__setattr__(self, "_pending_actor", net)
        self.base_spec, self.n_action_steps = str(base), n_action_steps
        expected = (net.obs_horizon * int(np.prod(net.config.obs_shape)),)
        if observation_space.shape != expected:
            raise ValueError(f"{base} reads {expected[0]} numbers per decision (its history), the "
                             f"env observes {observation_space.shape}: wrap it with "
                             "ChunkMacroWrapper")
        if action_space.shape != (n_action_steps * net.action_dim,):
            raise ValueError(f"the env acts with {action_space.shape}, expected "
                             f"({n_action_steps} × {net.action_dim},)")
        kwargs.setdefault("net_arch", {"pi": [], "vf": [256, 256]})
        super().__init__(observation_space, action_space, lr_schedule, *args,
                         log_std_init=log_std_init, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # The base network is the actor: SB3's action_net is unused, its parameters removed.
        del self.action_net
        self.action_net = nn.Identity()
        self.actor = self.__dict__.pop("_pending_actor")
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.actor.eval()  # no dropout: PPO's ratios need one fixed mean per parameter set

    def _mean(self, obs: torch.Tensor) -> torch.Tensor:
        history = obs.reshape(len(obs), self.actor.obs_horizon, *self.actor.config.obs_shape)
        return self.actor.mean_chunk(history)[:, :self.n_action_steps].flatten(1)

    def _dist(self, obs: PyTorchObs) -> DiagGaussianDistribution:
        assert isinstance(self.action_dist, DiagGaussianDistribution)
        return self.action_dist.proba_distribution(self._mean(obs.float()), self.log_std)

    def forward(self, obs: PyTorchObs, deterministic: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        dist = self._dist(obs)
        actions = dist.get_actions(deterministic=deterministic)
        return actions, self.predict_values(obs), dist.log_prob(actions)

    def evaluate_actions(self, obs: PyTorchObs, actions: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        dist = self._dist(obs)
        return self.predict_values(obs), dist.log_prob(actions), dist.entropy()

    def get_distribution(self, obs: PyTorchObs) -> DiagGaussianDistribution:
        return self._dist(obs)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> torch.Tensor:
        return self._dist(observation).get_actions(deterministic=deterministic)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(base=self.base_spec, n_action_steps=self.n_action_steps)
        return data


class FineTuneExecutor(OpenLoopExecutor):
    """A fine-tuned policy (its mean) executed as Vanilla-O: ``n`` actions per decision.

    :param model: the SB3 model (or policy) trained on :class:`ChunkMacroWrapper`
    :param base: the base it started from (normalization and horizon)
    :param n_action_steps: as in training
    """

    name = "finetune"

    def __init__(self, model: Any, base: TorchChunkingPolicy, n_action_steps: int = 8) -> None:
        super().__init__(base, n_action_steps)
        self.model = model

    def plan(self, histories: np.ndarray, envs: np.ndarray, start: np.ndarray) -> np.ndarray:
        obs = self.policy.obs_normalizer.normalize(histories).reshape(len(histories), -1)
        prefix, _ = self.model.predict(obs.astype(np.float32), deterministic=True)
        prefix = np.asarray(prefix, dtype=np.float32).reshape(
            len(histories), self.n_action_steps, self.policy.action_dim)
        return self.policy.unnormalize_chunk(histories, _padded(prefix, self.policy.horizon))


def register_finetune_policy() -> None:
    """Make ``"FineTunePolicy"`` a policy name of ``PPO``."""
    PPO.policy_aliases["FineTunePolicy"] = FineTunePolicy

