"""Named tasks: which demonstrations a base policy is cloned from and which env evaluates it.

A task ties an observation layout of the demonstrations to the env that produces the same
layout, so that ``tas-sb3 bc --env pusht-keypoints`` and ``tas-sb3 eval`` agree on it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from tas_sb3.data import ImageObsStore, load_pusht_demos, load_pusht_image_demos

__all__ = ["PUSHT_ZARR_ENV", "TASKS", "Demos", "Task", "get_task", "load_npz_demos",
           "pusht_keypoint_obs"]

#: Environment variable naming Diffusion Policy's PushT zarr store (``pusht_cchi_v7_replay.zarr``)
#: for the tasks that need its images.
PUSHT_ZARR_ENV = "TAS_SB3_PUSHT_ZARR"


@dataclass(frozen=True)
class Demos:
    """Demonstrations as policy inputs: ``obs [N, *obs_shape]`` (an array, or an
    :class:`~tas_sb3.data.ImageObsStore` of image observations kept uint8), ``actions [N, A]``."""

    obs: np.ndarray | ImageObsStore
    actions: np.ndarray
    episode_ends: np.ndarray


@dataclass(frozen=True)
class Task:
    """A demonstration set plus the gymnasium env (id and kwargs) that matches its observations."""

    name: str
    env_id: str
    load_demos: Callable[[], Demos]
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    bc_defaults: dict[str, Any] = field(default_factory=dict)
    """``BCConfig`` fields ``tas-sb3 bc`` uses for this task unless ``--hyperparams`` says
    otherwise."""
    load_demos_from: Callable[[Path], Demos] | None = None
    """For a task whose demonstrations live outside the package: read them from a path
    (``tas-sb3 bc --data``); ``load_demos`` then finds that path in an environment variable."""

    def make_env(self, **overrides: Any) -> gym.Env:
        import tas_sb3  # noqa: F401  (registers the env ids)

        return gym.make(self.env_id, **{**self.env_kwargs, **overrides})


def pusht_keypoint_obs(keypoint: np.ndarray, state: np.ndarray) -> np.ndarray:
    """PushT low-dim observation: 9 block keypoints flattened (18) then agent x, y (2)."""
    keypoint = np.asarray(keypoint, dtype=np.float32)
    return np.concatenate([keypoint.reshape(len(keypoint), 18),
                           np.asarray(state, dtype=np.float32)[:, :2]], axis=1)


def _pusht_keypoint_demos() -> Demos:
    ds = load_pusht_demos()
    return Demos(pusht_keypoint_obs(ds["keypoint"], ds["state"]), ds["action"], ds.episode_ends)


def _pusht_image_demos_from(path: Path) -> Demos:
    images, lowdim = load_pusht_image_demos(path)
    return Demos(images, lowdim["action"], lowdim.episode_ends)


def _pusht_image_demos() -> Demos:
    path = os.environ.get(PUSHT_ZARR_ENV)
    if not path:
        raise FileNotFoundError(f"the pusht-image task reads its images from Diffusion Policy's "
                                f"pusht_cchi_v7_replay.zarr, which does not ship with tas-sb3: "
                                f"pass its path (tas-sb3 bc --data PATH) or set {PUSHT_ZARR_ENV}")
    return _pusht_image_demos_from(Path(path))


def load_npz_demos(path: str | Path) -> Demos:
    """Demonstrations written by ``tas-sb3 collect`` (``obs``, ``action``, ``episode_ends``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no demonstration file {path}")
    with np.load(path) as data:
        missing = sorted({"obs", "action", "episode_ends"} - set(data.files))
        if missing:
            raise ValueError(f"{path} is not a tas-sb3 demonstration file: {missing} missing")
        return Demos(data["obs"], data["action"], data["episode_ends"])


def _bundled_demos(name: str) -> Callable[[], Demos]:
    """The 50 scripted demonstrations shipped for an assembly task (``tas-sb3 collect --env
    <name> --episodes 50 --seed 0``), as the paper uses 50 per FurnitureBench task."""
    def load() -> Demos:
        path = resources.files("tas_sb3").joinpath("data", "assets", f"{name}_demos.npz")
        return load_npz_demos(Path(str(path)))
    return load


TASKS: dict[str, Task] = {
    "pusht-keypoints": Task("pusht-keypoints", "tas_sb3/PushT-v0", _pusht_keypoint_demos,
                            {"obs_type": "keypoints"}),
    # The 96 × 96 frame and the agent x, y in one flat Box (tas_sb3.data.PUSHT_IMAGE_LAYOUT).
    "pusht-image": Task("pusht-image", "tas_sb3/PushT-v0", _pusht_image_demos,
                        {"obs_type": "pixels_agent_pos_flat"},
                        # Diffusion Policy's image PushT batch; 256 image windows take ~1.5 s
                        # a step on one core.
                        bc_defaults={"batch_size": 64},
                        load_demos_from=_pusht_image_demos_from),
}
# MuJoCo assemblies: trained on noise-free demonstrations, evaluated clean and noisy.
for _task, _env in (("peg-insertion", "PegInsertion"), ("peg-and-cap", "PegAndCap"),
                    ("two-pegs", "TwoPegs")):
    # Upright parts barely tilt in the demonstrations: a 0.1 floor on the normalizer's
    # ranges keeps the paper's 0.02 rad rotation noise from becoming inputs of ±10.
    _bc = {"obs_min_span": 0.1}
    TASKS[_task] = Task(_task, f"tas_sb3/{_env}-v0", _bundled_demos(_task), bc_defaults=_bc)
    TASKS[f"{_task}-noisy"] = Task(f"{_task}-noisy", f"tas_sb3/{_env}Noisy-v0",
                                   _bundled_demos(_task), bc_defaults=_bc)


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; available: {sorted(TASKS)}")
    return TASKS[name]
