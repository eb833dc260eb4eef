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

__all__ = ["PAPER_NOISE", "NoiseGroup", "ObservationNoise", "perturb_quaternion",
           "quaternion_exp", "quaternion_multiply"]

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


def quaternion_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` (w x y z) of rotation vectors ``[..., 3]``."""
    r = np.asarray(rotvec, dtype=np.float64)
    angle = np.sqrt(np.einsum("...i,...i->...", r, r))[..., None]
    # sin(a/2)/a -> 1/2 as a -> 0
    scale = np.where(angle > 1e-12, np.sin(angle / 2) / np.maximum(angle, 1e-12), 0.5)
    return np.concatenate([np.cos(angle / 2), scale * r], axis=-1)


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a ⊗ b`` of quaternions ``[..., 4]`` (w x y z)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def perturb_quaternion(q: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """``q ⊗ exp(rotvec)`` for quaternions ``[..., 4]`` (w x y z) and rotation vectors
    ``[..., 3]``: ``q`` turned by ``|rotvec|`` radians about ``rotvec`` (in its own frame)."""
    return quaternion_multiply(q, quaternion_exp(rotvec))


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
        every = np.concatenate([g._idx for g in groups.values()] or [np.zeros(0, np.int64)])
        if len(np.unique(every)) != len(every):
            raise ValueError("noise groups overlap: each observation entry may belong to one "
                             "group only")
        self.groups = dict(groups)
        self.rng = np.random.default_rng()
        self.bias: dict[str, np.ndarray] = {}
        # All groups at once: additive entries (index, std) and quaternion blocks.
        add = [g for g in self.groups.values() if g.kind == "additive"]
        quat = [g for g in self.groups.values() if g.kind == "quaternion"]
        self._add_idx = np.concatenate([g._idx for g in add] or [np.zeros(0, np.int64)])
        self._add_std = np.concatenate([np.full(len(g._idx), g.observation_std) for g in add]
                                       or [np.zeros(0)])
        self._quat_idx = np.concatenate([g._idx for g in quat] or [np.zeros(0, np.int64)])
        self._quat_std = np.concatenate([np.full(g.n_noise, g.observation_std) for g in quat]
                                        or [np.zeros(0)])
        self._order = [name for name, g in self.groups.items() if g.kind == "additive"] + \
                      [name for name, g in self.groups.items() if g.kind == "quaternion"]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.bias = {name: self.rng.normal(0.0, g.systematic_std, g.n_noise)
                     for name, g in self.groups.items()}
        n_add = len(self._add_idx)
        flat = np.concatenate([self.bias[name] for name in self._order] or [np.zeros(0)])
        self._add_bias = flat[:n_add]
        self._quat_bias = quaternion_exp(flat[n_add:].reshape(-1, 3))
        obs, info = self.env.reset(seed=seed, options=options)
        return self.observation(obs), {**info, "noise_bias": dict(self.bias)}

    def observation(self, observation: np.ndarray) -> np.ndarray:
        out = np.array(observation, dtype=np.float64)
        n_add = len(self._add_idx)
        step = self.rng.standard_normal(n_add + len(self._quat_std))
        out[self._add_idx] += self._add_bias + self._add_std * step[:n_add]
        if len(self._quat_idx):
            q = quaternion_multiply(out[self._quat_idx].reshape(-1, 4), self._quat_bias)
            noise = (self._quat_std * step[n_add:]).reshape(-1, 3)
            out[self._quat_idx] = perturb_quaternion(q, noise).reshape(-1)
        return out.astype(self.observation_space.dtype)
