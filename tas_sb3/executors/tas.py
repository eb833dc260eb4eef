"""The TAS executor: a trained selector choosing among a frozen base's cached candidates."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from tas_sb3.chunking.base import ChunkingPolicy
from tas_sb3.executors.base import Executor
from tas_sb3.tas.engine import TASEngine

__all__ = ["TASExecutor", "split_joint_action"]


def split_joint_action(actions: Any, n_envs: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``[index, residual…]`` rows -> candidate indices (rounded into ``[0, k)``) and residuals."""
    actions = np.asarray(actions, dtype=np.float32).reshape(n_envs, -1)
    return np.clip(np.rint(actions[:, 0]), 0, k - 1).astype(np.int64), actions[:, 1:]


class Selector(Protocol):
    """What the executor needs from a selector: SB3's ``predict`` (a model or a policy)."""

    def predict(self, observation: dict[str, np.ndarray], state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]: ...


class TASExecutor(Executor):
    """Runs TAS at test time on the evaluation runner's interface, so TAS and the baselines are
    scored by the same loop.

    Candidates, masks and the selector's observations come from the :class:`TASEngine` that
    training used (through :class:`~tas_sb3.tas.TASVecEnvWrapper`): one batched base call per
    step, the same auto-reset handling, the same observation. The selector picks by argmax
    unless ``deterministic=False``.

    :param selector: a trained SB3 model or policy over TAS observations
    :param policy: the frozen base the selector was trained with
    :param observation_space: the env's observation space (as the engine was built in training)
    :param action_space: the env's action space
    :param k: candidates per step
    :param prev_index: whether the selector observes its previous index (as in training)
    :param deterministic: argmax (True, the paper's deployment) or sample the selector
    :param residual: for a joint TAS + residual model (actions ``[index, residual…]``), how the
        residual corrects the chosen candidate (a :class:`~tas_sb3.tas.residual.ResidualAction`)
    :param synchronous: the synchronous-candidates ablation (as in training)
    :param obs_history: whether the selector observes the base's observation history (as in
        training)
    """

    name = "tas"

    def __init__(self, selector: Selector, policy: ChunkingPolicy,
                 observation_space: spaces.Space, action_space: spaces.Space, k: int = 8,
                 prev_index: bool = True, deterministic: bool = True,
                 residual: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                 synchronous: bool = False, obs_history: bool = False) -> None:
        super().__init__(policy)
        self.residual = residual
        self.synchronous, self.obs_history = synchronous, obs_history
        self.selector = selector
        self.observation_space, self.action_space = observation_space, action_space
        self.k, self.prev_index, self.deterministic = k, prev_index, deterministic
        self.engine: TASEngine | None = None
        self._started = False

    def reset(self, n_envs: int) -> None:
        super().reset(n_envs)
        self.engine = TASEngine(self.policy, n_envs, self.observation_space, self.action_space,
                                self.k, prev_index=self.prev_index,
                                synchronous=self.synchronous, obs_history=self.obs_history)
        self._started = False

    def step_trace(self) -> dict[str, np.ndarray]:
        """The executed candidate index and its SAME/NEWER/OLDER pattern (codes of
        :mod:`tas_sb3.tas.cache`; -1 on an episode's first step)."""
        selection = None if self.engine is None else self.engine.last_selection
        if selection is None:
            return {}
        return {"tas_index": selection.index.copy(), "tas_pattern": selection.pattern.copy()}

    def act(self, obs: Any, episode_start: Any) -> np.ndarray:
        obs, start = self._check_batch(obs, episode_start)
        if self.engine is None:
            raise RuntimeError("call reset(n_envs) before act()")
        if not self._started:
            if not start.all():
                raise RuntimeError("the first act() after reset() must start every episode")
            tas_obs = self.engine.reset(obs)
            self._started = True
        else:
            # The engine predicts candidates for each ended episode's terminal observation (the
            # vec wrapper bootstraps from them); the runner has no terminal observation to give,
            # and nothing here reads that candidate set, so the new first one stands in.
            tas_obs, _ = self.engine.step(obs, {int(e): obs[e] for e in np.flatnonzero(start)})
        actions, _ = self.selector.predict(tas_obs, deterministic=self.deterministic)
        if self.residual is None:
            return self.engine.select(np.asarray(actions).reshape(self.n_envs))
        index, residual = split_joint_action(actions, self.n_envs, self.k)
        return self.residual(self.engine.select(index), residual)
