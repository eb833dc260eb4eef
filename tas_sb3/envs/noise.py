"""Observation noise as the TAS paper's Table I: a per-episode systematic bias and per-step
observation noise, on named groups of observation entries, for any Box-observation env.

    env = ObservationNoise(env, {
        "part_pos": NoiseGroup(range(0, 3), systematic_std=0.002, observation_std=0.002),
        "part_rot": NoiseGroup(range(3, 7), 0.02, 0.02, kind="quaternion"),
        "ee_pos": NoiseGroup(range(7, 10), observation_std=0.002),
    })

``PAPER_NOISE`` holds the paper's standard deviations by kind of quantity (metres, radians,
per second); a task maps them onto its own observation layout.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["PAPER_NOISE", "NoiseGroup", "ObservationNoise", "perturb_quaternion"]

PAPER_NOISE: dict[str, tuple[float, float]] = {
    "part_position": (0.002, 0.002),
    "part_rotation": (0.02, 0.02),
    "ee_position": (0.0, 0.002),
    "ee_rotation": (0.0, 0.02),
    "ee_linear_velocity": (0.0, 0.01),
    "ee_angular_velocity": (0.0, 0.01),
}
"""Paper Table I: quantity -> (systematic std, observation std), in m, rad, m/s, rad/s."""


@dataclass(frozen=True)
class NoiseGroup:
    """Observation entries that share a noise model.

    :param indices: positions in the flat observation
    :param systematic_std: std of a bias drawn once per episode (per entry, or per rotation)
    :param observation_std: std of the noise drawn every step
    :param kind: ``"additive"`` (positions, angles, velocities) or ``"quaternion"`` (entries in
        groups of four, w x y z: the noise is a rotation vector of that std, composed on the
        right, so the result stays a unit quaternion)
    """

    indices: Iterable[int]
    systematic_std: float = 0.0
    observation_std: float = 0.0
    kind: str = "additive"
    _idx: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        idx = np.asarray(list(self.indices), dtype=np.int64)
        object.__setattr__(self, "_idx", idx)
        if self.kind not in ("additive", "quaternion"):
            raise ValueError(f"kind must be 'additive' or 'quaternion', got {self.kind!r}")
        if self.kind == "quaternion" and len(idx) % 4:
            raise ValueError(f"a quaternion group needs entries in fours, got {len(idx)}")
        if self.systematic_std < 0 or self.observation_std < 0:
            raise ValueError("noise standard deviations must be >= 0")

    @property
    def n_noise(self) -> int:
        """Independent noise values per draw: one per entry, or 3 per quaternion."""
        return len(self._idx) if self.kind == "additive" else 3 * len(self._idx) // 4


def perturb_quaternion(q: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """``q ⊗ exp(rotvec)`` for quaternions ``[..., 4]`` (w x y z) and rotation vectors
    ``[..., 3]``: ``q`` turned by ``|rotvec|`` radians about ``rotvec`` (in its own frame)."""
    q = np.asarray(q, dtype=np.float64)
    r = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    axis = np.divide(r, angle, out=np.zeros_like(r), where=angle > 0)
    dw, dv = np.cos(angle / 2), np.sin(angle / 2) * axis
    w, v = q[..., :1], q[..., 1:]
    out_w = w * dw - np.sum(v * dv, axis=-1, keepdims=True)
    out_v = w * dv + dw * v + np.cross(v, dv)
    return np.concatenate([out_w, out_v], axis=-1)


class ObservationNoise(gym.ObservationWrapper):
    """Adds each group's systematic bias (drawn at ``reset``) and per-step noise to the
    observation; the env's state is untouched (only what the policy sees is noisy).

    ``info`` of ``reset`` carries ``noise_bias``: each group's bias for the episode. The noise
    is drawn from the wrapper's own generator, seeded by ``reset(seed=...)``.

    :param env: an env with a flat ``Box`` observation
    :param groups: name -> :class:`NoiseGroup`
    """

    def __init__(self, env: gym.Env, groups: Mapping[str, NoiseGroup]) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise TypeError(f"ObservationNoise needs a flat Box observation, got {space}")
        for name, group in groups.items():
            if np.any((group._idx < 0) | (group._idx >= space.shape[0])):
                raise ValueError(f"noise group {name!r} names entries outside the "
                                 f"{space.shape[0]}-D observation")
        self.groups = dict(groups)
        self.rng = np.random.default_rng()
        self.bias: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.bias = {name: self.rng.normal(0.0, g.systematic_std, g.n_noise)
                     for name, g in self.groups.items()}
        obs, info = self.env.reset(seed=seed, options=options)
        return self.observation(obs), {**info, "noise_bias": dict(self.bias)}

    def observation(self, observation: np.ndarray) -> np.ndarray:
        out = np.array(observation, dtype=np.float64)
        for name, g in self.groups.items():
            step = self.rng.normal(0.0, g.observation_std, g.n_noise)
            if g.kind == "additive":
                out[g._idx] += self.bias[name] + step
            else:
                q = out[g._idx].reshape(-1, 4)
                q = perturb_quaternion(q, self.bias[name].reshape(-1, 3))
                out[g._idx] = perturb_quaternion(q, step.reshape(-1, 3)).reshape(-1)
        return out.astype(self.observation_space.dtype)
