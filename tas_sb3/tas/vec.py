"""``TASVecEnvWrapper``: TAS over an SB3 ``VecEnv`` with one base-policy call per step."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from tas_sb3.tas.engine import TASEngine
from tas_sb3.tas.policies import CandidateFrame

__all__ = ["TASVecEnvWrapper"]


class TASVecEnvWrapper(VecEnvWrapper):
    """:class:`~tas_sb3.tas.wrapper.TASWrapper` for a whole ``VecEnv`` at once.

    Same spaces, rewards and ``info`` keys as ``DummyVecEnv([lambda: TASWrapper(env, ...)])``,
    but each step makes **one** ``predict_chunk`` call for all envs (plus the terminal and
    first observations of the envs that auto-reset, in the same batch). An env that ends an
    episode gets ``info["terminal_observation"]`` as a full TAS observation with its own
    candidates, from which SB3 bootstraps truncated episodes.

    Example::

        >>> from stable_baselines3.common.vec_env import DummyVecEnv
        >>> from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy
        >>> venv = TASVecEnvWrapper(DummyVecEnv([ChunkPositionEnv] * 4),
        ...                         StepStampChunkPolicy(horizon=10), k=4)
        >>> venv.action_space, venv.reset()["candidates"].shape
        (Discrete(4), (4, 4, 2))

    :param venv: vectorized env with a 1-D ``Box`` action space and a ``Box`` observation space
    :param base_policy: frozen chunking policy (:class:`tas_sb3.chunking.ChunkingPolicy`)
    :param k: number of candidates (``k <= base_policy.horizon``)
    :param coherence_coef: λ of the coherence penalty (paper §IV-B)
    :param sparse_reward: train on success only, as the paper does
    :param prev_index: add the ``"prev_index"`` key (what the selector executed last)
    :param synchronous: the synchronous-candidates ablation (``k`` chunks sampled from one
        observation every ``k`` steps) instead of TAS's multi-timestep cache
    :param obs_history: ``"obs"`` holds the base's last ``c`` observations, newest first,
        flattened (see :class:`~tas_sb3.tas.engine.TASEngine`)
    """

    def __init__(
        self,
        venv: VecEnv,
        base_policy: Any,
        k: int = 8,
        coherence_coef: float = 0.0,
        sparse_reward: bool = False,
        prev_index: bool = True,
        synchronous: bool = False,
        obs_history: bool = False,
    ) -> None:
        engine = TASEngine(base_policy, venv.num_envs, venv.observation_space, venv.action_space,
                           k, coherence_coef, sparse_reward, prev_index,
                           synchronous, obs_history)
        super().__init__(venv, engine.observation_space, spaces.Discrete(engine.k))
        self.engine = engine
        self.base_policy = base_policy
        self.k = engine.k

    def reset(self) -> dict[str, np.ndarray]:
        return self.engine.reset(np.asarray(self.venv.reset()))

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(self.engine.select(np.asarray(actions).reshape(self.num_envs)))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        infos = [dict(info) for info in infos]
        shaped = self.engine.reward(rewards, infos, dones)
        terminal = {e: np.asarray(infos[e]["terminal_observation"]) for e in np.flatnonzero(dones)}
        next_obs, ended = self.engine.step(np.asarray(obs), terminal)
        for e, tas_obs in ended.items():
            infos[e]["terminal_observation"] = tas_obs
        return next_obs, shaped, dones, infos

    def action_masks(self) -> np.ndarray:
        """Valid candidates, ``[n_envs, k]`` bool."""
        return self.engine.cache.mask()

    # sb3-contrib's MaskablePPO asks a VecEnv for masks through env_method("action_masks"),
    # which would otherwise reach the inner envs; the masks live here.
    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks" or super().has_attr(attr_name)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        if method_name == "action_masks":
            return list(self.action_masks()[list(self._get_indices(indices))])
        return super().env_method(method_name, *method_args, indices=indices, **method_kwargs)

    def candidate_frame(self, reference_indices: Sequence[int] | None,
                        scale: float | Sequence[float]) -> CandidateFrame:
        """A selector input frame matching this wrapper's candidate units; see
        :meth:`CandidateFrame.for_base`."""
        return CandidateFrame.for_base(self.base_policy, reference_indices, scale)
