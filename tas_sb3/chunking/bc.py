"""Behaviour cloning of any :class:`~tas_sb3.chunking.policy.TorchChunkingPolicy` from episodes.

One window per demonstration step ``t``: the observations ``t-c+1 .. t`` and the actions
``t .. t+l-1``, both clamped to the episode, i.e. padded by repeating the first observation and
the last action, as Diffusion Policy does. ``pad_after`` can cap the repeated actions of a window as
Diffusion Policy does (``n_action_steps - 1``), dropping the windows of the last steps of each
episode; with l = 32 that drops the final pushes, and on PushT keypoints an MLP cloned that way
(``pad_after=7``) succeeded 2% of the time open-loop after 10k steps, so the default keeps every
window. Episodes are split into training and validation ones.

Windows hold indices into the episodes' steps, and a batch is gathered and normalized when it is
drawn: image observations stay uint8 in an :class:`~tas_sb3.data.ImageObsStore` (PushT's 25,650
frames: 709 MB; all windows as normalized float32 would be 5.7 GB).

A run folder holds::

    run.json          the task, architecture and both configs it was run with
    log.jsonl         one line per evaluation: step, train and validation losses, lr
    policy/           the exported policy: a copy of ``last/`` or ``best_val/`` (``export``)
    last/             the checkpoint at the last step
    best_val/         the checkpoint with the lowest validation error of the test-time prediction
    early/            the checkpoint at ``early_step`` (Bidirectional Decoding's weak policy)
    checkpoints/step_N/   periodic policy + trainer state, for ``resume``

The exported weights are the EMA of the trained ones when ``ema_decay`` is set.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from safetensors.torch import load_file, save_file

from tas_sb3.chunking.policy import (
    TorchChunkingPolicy,
    load_chunking_policy,
    state_dict_mismatch,
)
from tas_sb3.data.image_obs import ImageObsStore

__all__ = ["BCConfig", "BCWindows", "train_bc"]


@dataclass
class BCConfig:
    """Behaviour-cloning hyperparameters."""

    steps: int = 20_000
    """Gradient steps."""
    batch_size: int = 256
    """Windows per step."""
    lr: float = 3e-4
    """Peak AdamW learning rate (cosine decay to 0 after a linear warm-up)."""
    warmup_steps: int = 500
    """Linear warm-up of the learning rate."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    ema_decay: float | None = 0.995
    """Decay of the weight EMA that is validated and exported; ``None`` exports raw weights."""
    obs_noise: float = 0.0
    """Std of Gaussian noise added to normalized observations during training (augmentation)."""
    obs_min_span: float = 0.0
    """Narrowest observation range the normalizer maps onto [-1, 1], in env units: entries
    nearly constant in the demonstrations (an upright part's tilt) would otherwise turn sensor
    noise into huge inputs. The MuJoCo tasks default to 0.1 (``Task.bc_defaults``)."""
    val_fraction: float = 0.05
    """Share of episodes held out for validation (at least one when > 0)."""
    eval_every: int = 500
    """Steps between validations (and log lines)."""
    checkpoint_every: int = 5_000
    """Steps between resumable checkpoints."""
    early_step: int = 2_000
    """Step whose checkpoint is kept as ``early/`` (a weak policy of the same run)."""
    pad_after: int | None = None
    """Most repeated last actions in a window; later windows are dropped (``None``: l - 1)."""
    export: str = "last"
    """Which checkpoint becomes ``policy/``: ``"last"`` or ``"best_val"``. On PushT the
    validation MSE flattens early while rollout success keeps rising, so ``"last"``."""
    init_from: str | None = None
    """A checkpoint (shipped name or folder) of the same architecture and network shape whose
    weights and normalization bounds start the run, with a fresh optimizer and learning-rate
    schedule: continues a finished run or fine-tunes a shipped base. Keep its ``seed`` so that
    the same episodes stay held out. ``None``: random weights."""
    encoder_from: str | None = None
    """A checkpoint (shipped name or folder) of an image policy whose CNN, of the same shape,
    starts this run's image encoder; the rest of the network starts at random. ``None``: the
    CNN starts at random too."""
    freeze_encoder: bool = False
    """Keep the ``encoder_from`` CNN fixed. Its features are then computed once per
    demonstration frame before training — the centre crop (validation, and what the policy
    sees at test time) and ``frozen_crops`` random crops, one drawn per frame of a window —
    and BC never runs the CNN: an image MLP trains as fast as a low-dim one."""
    frozen_crops: int = 8
    """Random crops per frame whose features a frozen encoder precomputes."""
    seed: int = 0
    """Seed of the split, initialization, batches and noise."""
    num_threads: int = 1
    """torch CPU threads (1 leaves cores to others)."""

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "eval_every", "checkpoint_every", "early_step",
                     "frozen_crops"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"BCConfig.{name} must be a positive int, got {value!r}")
        if self.lr <= 0 or self.weight_decay < 0 or self.obs_noise < 0 or self.warmup_steps < 0 \
                or self.obs_min_span < 0:
            raise ValueError("BCConfig: lr must be > 0; weight_decay, obs_noise, warmup_steps, "
                             "obs_min_span >= 0")
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"BCConfig.ema_decay must be in (0, 1) or None, got {self.ema_decay}")
        if self.pad_after is not None and self.pad_after < 0:
            raise ValueError(f"BCConfig.pad_after must be >= 0 or None, got {self.pad_after}")
        if self.export not in ("last", "best_val"):
            raise ValueError(f"BCConfig.export must be 'last' or 'best_val', got {self.export!r}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"BCConfig.val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.encoder_from is not None and self.init_from is not None:
            raise ValueError("BCConfig: init_from already copies the whole network; "
                             "encoder_from copies only the image encoder: set one")
        if self.freeze_encoder and self.encoder_from is None:
            raise ValueError("BCConfig.freeze_encoder needs encoder_from: a CNN trained "
                             "elsewhere to keep fixed")
        if self.freeze_encoder and self.obs_noise > 0:
            raise ValueError("BCConfig: obs_noise perturbs the images the CNN reads, which a "
                             "frozen encoder does not read in training; its random crops are "
                             "the augmentation")


class BCWindows:
    """(observation history, action chunk) windows of a set of episodes, one per step.

    :param obs: ``[N, *obs_shape]`` observations of all episodes, concatenated, or an
        :class:`~tas_sb3.data.ImageObsStore` of them (gathered per batch).
    :param actions: ``[N, action_dim]`` actions.
    :param episode_ends: exclusive end index of each episode.
    :param episodes: which episodes to draw windows from (all by default).
    :param pad_after: most repeated last actions per window (``None``: ``horizon - 1``); a
        short episode keeps at least its first window.
    """

    def __init__(self, obs: np.ndarray | ImageObsStore, actions: np.ndarray,
                 episode_ends: np.ndarray,
                 obs_horizon: int, horizon: int, episodes: np.ndarray | None = None,
                 pad_after: int | None = None) -> None:
        ends = np.asarray(episode_ends, dtype=np.int64)
        starts = np.concatenate([[0], ends[:-1]])
        if episodes is None:
            episodes = np.arange(len(ends))
        obs_index, act_index, episode = [], [], []
        for ep in episodes:
            s, e = starts[ep], ends[ep]
            last = e if pad_after is None else max(s + 1, min(e, e - horizon + 1 + pad_after))
            t = np.arange(s, last)[:, None]
            obs_index.append(np.clip(t + np.arange(1 - obs_horizon, 1), s, e - 1))
            act_index.append(np.clip(t + np.arange(horizon), s, e - 1))
            episode.append(np.full(last - s, ep))
        self.obs = obs if isinstance(obs, ImageObsStore) else torch.from_numpy(
            np.ascontiguousarray(obs, dtype=np.float32))
        self.actions = torch.from_numpy(np.ascontiguousarray(actions, dtype=np.float32))
        self.obs_index = torch.from_numpy(np.concatenate(obs_index))
        self.act_index = torch.from_numpy(np.concatenate(act_index))
        #: the episode each window comes from
        self.episode = np.concatenate(episode)

    def __len__(self) -> int:
        return len(self.obs_index)

    def get(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs [B, c, *obs_shape]``, ``actions [B, l, action_dim]`` for window indices."""
        return self.get_obs(index), self.actions[self.act_index[index]]

    def get_obs(self, index: torch.Tensor) -> torch.Tensor:
        """``obs [B, c, *obs_shape]`` float32 for window indices."""
        rows = self.obs_index[index]
        if isinstance(self.obs, ImageObsStore):
            return torch.from_numpy(self.obs.take(rows.numpy()))
        return self.obs[rows]

    def references(self, columns: tuple[int, ...]) -> np.ndarray:
        """``[len, 1, len(columns)]``: entries ``columns`` of every window's newest observation
        (what ``relative_to_obs`` actions are predicted relative to)."""
        newest = self.obs_index[:, -1].numpy()
        if isinstance(self.obs, ImageObsStore):
            size = self.obs.layout.image_size
            if min(columns) < size:
                raise ValueError(f"columns {columns} lie in the image; references are read from "
                                 f"the state after it (>= {size})")
            values = self.obs.state[newest][:, [c - size for c in columns]]
        else:
            values = self.obs[torch.from_numpy(newest)].flatten(1)[:, list(columns)].numpy()
        return values[:, None, :]


class _NormalizedWindows:
    """Windows ``rows`` of ``windows`` as the policy trains on them: batches of normalized
    ``obs [B, c, *obs_shape]`` and targets ``[B, l, action_dim]``, made when asked for."""

    def __init__(self, windows: BCWindows, rows: torch.Tensor,
                 policy: TorchChunkingPolicy) -> None:
        self.windows, self.rows, self.policy = windows, rows, policy

    def __len__(self) -> int:
        return len(self.rows)

    def batch(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, None]:
        """``(obs, targets, None)``: no features pinned, the policy reads ``obs``."""
        obs, actions = (x.numpy() for x in self.windows.get(self.rows[index]))
        return (torch.from_numpy(self.policy.obs_normalizer.normalize(obs)),
                torch.from_numpy(self.policy.normalize_chunk(obs, actions)), None)


class _FrozenFeatureWindows:
    """Windows ``rows`` as :class:`_NormalizedWindows` gives them, for a policy whose image
    encoder is frozen: each frame's image features are looked up in ``table`` — ``[N, F]``
    (one crop per frame) or ``[N, n, F]`` (``n`` crops, one drawn per frame of a window from
    ``generator``) — and followed by the frames' normalized states, exactly as
    :meth:`~tas_sb3.chunking.policy.TorchChunkingPolicy.features` lays them out. No image is
    gathered: ``obs`` is an empty ``[B, c, 0]`` stand-in that the features are pinned to."""

    def __init__(self, windows: BCWindows, rows: torch.Tensor, policy: TorchChunkingPolicy,
                 table: torch.Tensor, states: torch.Tensor,
                 generator: torch.Generator | None = None) -> None:
        self.windows, self.rows, self.policy = windows, rows, policy
        self.table, self.states, self.generator = table, states, generator
        columns = policy.config.relative_to_obs
        self.references = None if columns is None else windows.references(columns)

    def __len__(self) -> int:
        return len(self.rows)

    def batch(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(obs stand-in, targets, features)``."""
        rows = self.rows[index]
        frames = self.windows.obs_index[rows]                         # [B, c]
        if self.table.ndim == 3:
            crop = torch.randint(self.table.shape[1], frames.shape, generator=self.generator)
            images = self.table[frames, crop]
        else:
            images = self.table[frames]
        features = torch.cat([images.flatten(1), self.states[frames].flatten(1)], dim=1)
        actions = self.windows.actions[self.windows.act_index[rows]].numpy()
        reference = None if self.references is None else self.references[rows.numpy()]
        targets = self.policy.normalize_chunk_to(actions, reference)
        return torch.empty(len(rows), frames.shape[1], 0), torch.from_numpy(targets), features


def _pinned(policy: TorchChunkingPolicy, obs: torch.Tensor,
            features: torch.Tensor | None) -> contextlib.AbstractContextManager[None]:
    """``policy.features(obs)`` is ``features`` within it, when there are features."""
    if features is None:
        return contextlib.nullcontext()
    return policy.pinned_features(obs, features)


@torch.no_grad()
def _frame_features(policy: TorchChunkingPolicy, windows: BCWindows, n_crops: int, seed: int,
                    console: Console) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The frozen encoder's features of every frame of ``windows``: ``centre [N, F]``,
    ``crops [N, n_crops, F]`` (random crops from a generator seeded with ``seed``) and the
    normalized states ``[N, S]``."""
    encoder, layout = policy.image_encoder, policy.layout
    assert encoder is not None and layout is not None  # _encoder_from checked it
    n = len(windows.obs)
    generator = torch.Generator().manual_seed(seed)
    centre = torch.empty(n, encoder.out.out_features)
    crops = torch.empty(n, n_crops, encoder.out.out_features)
    states = torch.empty(n, layout.state_dim)
    start_time = time.perf_counter()
    was_training = encoder.training
    for start in range(0, n, 256):
        rows = np.arange(start, min(n, start + 256))
        raw = windows.obs.take(rows) if isinstance(windows.obs, ImageObsStore) \
            else windows.obs[torch.from_numpy(rows)].numpy()
        images, state = layout.split(torch.from_numpy(policy.obs_normalizer.normalize(raw)))
        states[rows] = state
        centre[rows] = encoder.eval()(images)
        encoder.train()
        for j in range(n_crops):
            crops[rows, j] = encoder(images, generator)
    encoder.train(was_training)
    console.print(f"frozen encoder: features of {n} frames, the centre and {n_crops} random "
                  f"crops each, in {time.perf_counter() - start_time:.0f} s")
    return centre, crops, states


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[np.ndarray, ...]:
    """Random (train, val) episode indices; ``val`` is empty when ``val_fraction`` is 0."""
    order = np.random.default_rng(seed).permutation(n_episodes)
    n_val = max(1, round(val_fraction * n_episodes)) if val_fraction > 0 else 0
    if n_val >= n_episodes:
        raise ValueError(f"val_fraction {val_fraction} leaves no training episode")
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def _lr_at(step: int, cfg: BCConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


@torch.no_grad()
def _validate(policy: TorchChunkingPolicy, windows: _NormalizedWindows | _FrozenFeatureWindows,
              batch_size: int) -> dict[str, float]:
    """Mean loss terms and ``mse`` of the test-time prediction (``sample``) over all windows."""
    was_training = policy.training
    policy.eval()
    sums: dict[str, float] = {}
    n = len(windows)
    for start in range(0, n, batch_size):
        index = torch.arange(start, min(start + batch_size, n))
        obs, actions, features = windows.batch(index)
        with _pinned(policy, obs, features):
            terms = {k: v.item() for k, v in policy.loss(obs, actions).items()}
            terms["mse"] = torch.mean((policy.sample(obs) - actions) ** 2).item()
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v * len(index)
    policy.train(was_training)
    return {k: v / n for k, v in sums.items()}


def _save_trainer_state(path: Path, step: int, model: TorchChunkingPolicy,
                        optimizer: torch.optim.Optimizer, generator: torch.Generator,
                        progress: dict[str, Any]) -> None:
    tensors = {f"model.{k}": v.contiguous() for k, v in model.state_dict().items()}
    state = optimizer.state_dict()
    for idx, param_state in state["state"].items():
        for key, value in param_state.items():
            tensors[f"optim.{idx}.{key}"] = torch.as_tensor(value).contiguous()
    tensors["rng.torch"] = torch.get_rng_state()
    tensors["rng.generator"] = generator.get_state()
    save_file(tensors, str(path / "trainer_state.safetensors"))
    (path / "trainer_state.json").write_text(json.dumps(
        {"step": step, "param_groups": state["param_groups"], **progress}, indent=2))


def _load_trainer_state(path: Path, model: TorchChunkingPolicy,
                        optimizer: torch.optim.Optimizer, generator: torch.Generator,
                        ) -> tuple[int, dict[str, Any]]:
    tensors = load_file(str(path / "trainer_state.safetensors"))
    meta = json.loads((path / "trainer_state.json").read_text())
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    optim_state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, idx, name = key.split(".", 2)
            optim_state.setdefault(int(idx), {})[name] = value
    optimizer.load_state_dict({"state": optim_state, "param_groups": meta["param_groups"]})
    torch.set_rng_state(tensors["rng.torch"])
    generator.set_state(tensors["rng.generator"])
    return int(meta.pop("step")), meta


def _init_from(policy: TorchChunkingPolicy, spec: str) -> None:
    """Copy the weights and normalization bounds of checkpoint ``spec`` into ``policy``."""
    start = load_chunking_policy(spec)
    if start.arch != policy.arch:
        raise ValueError(f"BCConfig.init_from: {spec!r} is a {start.arch!r} policy, this run "
                         f"trains a {policy.arch!r} one")
    for field in ("obs_shape", "action_dim", "relative_to_obs", "image_shape"):
        if getattr(start.config, field) != getattr(policy.config, field):
            raise ValueError(f"BCConfig.init_from: {spec!r} has {field} "
                             f"{getattr(start.config, field)!r}, this run's config "
                             f"{getattr(policy.config, field)!r}")
    theirs = start.state_dict()
    mismatch = state_dict_mismatch(policy.state_dict(), theirs)
    if mismatch:
        raise ValueError(f"BCConfig.init_from: {spec!r} has a different network than this "
                         f"run's config: {mismatch}")
    policy.load_state_dict(theirs)
    # The weights were trained against these bounds, which other data would not reproduce.
    policy.obs_normalizer, policy.action_normalizer = start.obs_normalizer, start.action_normalizer
    policy.offset_normalizer = start.offset_normalizer


def _encoder_from(policy: TorchChunkingPolicy, spec: str) -> None:
    """Copy the image encoder of checkpoint ``spec`` into ``policy``'s."""
    if policy.image_encoder is None:
        raise ValueError("BCConfig.encoder_from: this run's policy reads no images "
                         "(image_shape is None)")
    start = load_chunking_policy(spec)
    if start.image_encoder is None:
        raise ValueError(f"BCConfig.encoder_from: {spec!r} reads no images")
    for field in ("image_shape", "crop_size"):
        if getattr(start.config, field) != getattr(policy.config, field):
            raise ValueError(f"BCConfig.encoder_from: {spec!r} has {field} "
                             f"{getattr(start.config, field)!r}, this run's config "
                             f"{getattr(policy.config, field)!r}")
    theirs = start.image_encoder.state_dict()
    mismatch = state_dict_mismatch(policy.image_encoder.state_dict(), theirs)
    if mismatch:
        raise ValueError(f"BCConfig.encoder_from: {spec!r} has a different CNN than this "
                         f"run's config (encoder_channels, image_features): {mismatch}")
    policy.image_encoder.load_state_dict(theirs)


def _latest_checkpoint(out: Path) -> Path | None:
    found = sorted((out / "checkpoints").glob("step_*"), key=lambda p: int(p.name[5:]))
    found = [p for p in found if (p / "trainer_state.json").is_file()]
    return found[-1] if found else None


def train_bc(policy: TorchChunkingPolicy, obs: np.ndarray | ImageObsStore, actions: np.ndarray,
             episode_ends: np.ndarray, cfg: BCConfig, out: str | Path, *,
             resume: bool = False, run_info: dict[str, Any] | None = None,
             console: Console | None = None) -> TorchChunkingPolicy:
    """Clone ``policy`` from raw (unnormalized) episodes; returns the exported policy.

    The policy's normalizers are refit to ``obs`` and ``actions`` (all episodes) first, unless
    ``cfg.init_from`` names a checkpoint: then its weights and bounds are copied in.

    :param policy: a freshly built policy of any architecture.
    :param obs: ``[N, *obs_shape]`` observations, episodes concatenated, or an
        :class:`~tas_sb3.data.ImageObsStore` of image observations (kept uint8).
    :param actions: ``[N, action_dim]`` actions in env units.
    :param episode_ends: exclusive end index of each episode.
    :param cfg: the hyperparameters.
    :param out: the run folder (see the module docstring).
    :param resume: continue from the latest ``checkpoints/step_N`` of ``out``.
    :param run_info: extra fields for ``run.json`` (e.g. the command line).
    """
    console = console or Console()
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    windows = BCWindows(obs, actions, episode_ends, policy.obs_horizon, policy.horizon,
                        pad_after=cfg.pad_after)
    if cfg.init_from is not None:
        _init_from(policy, cfg.init_from)
    else:
        if cfg.encoder_from is not None:
            _encoder_from(policy, cfg.encoder_from)
        act_w = windows.actions[windows.act_index].numpy()
        columns = policy.config.relative_to_obs
        policy.fit_normalizers_to_references(
            obs, actions, None if columns is None else windows.references(columns), act_w,
            cfg.obs_min_span)
    if cfg.freeze_encoder:
        policy.image_encoder.requires_grad_(False)
    train_eps, val_eps = split_episodes(len(episode_ends), cfg.val_fraction, cfg.seed)
    is_train = torch.from_numpy(np.isin(windows.episode, train_eps))
    train_rows, val_rows = torch.nonzero(is_train)[:, 0], torch.nonzero(~is_train)[:, 0]
    # Validation batches of at most ~4M observation entries: 1,024 low-dim windows, a few
    # dozen image windows (whose activations would otherwise take gigabytes).
    val_batch = max(1, min(1024, (1 << 22) // (policy.obs_horizon * policy.config.obs_dim)))

    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad],
                                  lr=cfg.lr, weight_decay=cfg.weight_decay)
    ema = copy.deepcopy(policy) if cfg.ema_decay is not None else policy
    generator = torch.Generator().manual_seed(cfg.seed)
    step, best, elapsed_before, running = 0, {"step": -1, "mse": math.inf}, 0.0, math.nan
    latest = _latest_checkpoint(out) if resume else None
    if latest is not None:
        # The EMA first: building the loaded policy draws from the RNG restored next.
        ema.load_state_dict(TorchChunkingPolicy.load(latest).state_dict())
        step, progress_state = _load_trainer_state(latest, policy, optimizer, generator)
        best, elapsed_before = progress_state["best"], progress_state["wall_time_s"]
        running = progress_state["train_loss"]
        # Log lines written after that checkpoint are about to be recomputed.
        lines = (out / "log.jsonl").read_text().splitlines()
        kept = [line for line in lines if json.loads(line)["step"] <= step]
        (out / "log.jsonl").write_text("".join(line + "\n" for line in kept))
        console.print(f"resumed from {latest} at step {step}")
    elif resume:
        console.print(f"nothing to resume in {out}; starting at step 0")

    train: _NormalizedWindows | _FrozenFeatureWindows
    val: _NormalizedWindows | _FrozenFeatureWindows | None
    if cfg.freeze_encoder:  # after a resume, whose encoder is the one saved (and frozen) too
        centre, crops, states = _frame_features(policy, windows, cfg.frozen_crops, cfg.seed,
                                                console)
        train = _FrozenFeatureWindows(windows, train_rows, policy, crops, states, generator)
        val = _FrozenFeatureWindows(windows, val_rows, policy, centre, states)
    else:
        train = _NormalizedWindows(windows, train_rows, policy)
        val = _NormalizedWindows(windows, val_rows, policy)
    if not len(val_eps):
        val = None
    meta = {"arch": policy.arch, "policy_config": policy.config.to_dict(), "bc_config": asdict(cfg),
            "train_episodes": train_eps.tolist(), "val_episodes": val_eps.tolist(),
            **(run_info or {})}
    (out / "run.json").write_text(json.dumps(meta, indent=2) + "\n")
    log = (out / "log.jsonl").open("a")
    policy.train()
    ema_params = list(ema.parameters()) if ema is not policy else []
    params = list(policy.parameters())
    ema_buffers, buffers = list(ema.buffers()), list(policy.buffers())
    start_time = time.perf_counter() - elapsed_before
    elapsed = elapsed_before

    def save_policy(name: str, step_: int, extra: dict[str, Any] | None = None) -> Path:
        # The held-out episodes travel with the checkpoint, so that it can be checked on
        # demonstrations it never saw.
        return ema.save(out / name, {"step": step_, "wall_time_s": round(elapsed, 1),
                                     "val_episodes": val_eps.tolist(),
                                     **(extra or {}), **(run_info or {})})

    columns = (TextColumn("[bold]bc {task.fields[arch]}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("loss {task.fields[loss]:.4f}  val mse {task.fields[val]:.4f}"),
               TimeRemainingColumn())
    with Progress(*columns, console=console, transient=False) as progress:
        bar = progress.add_task("bc", total=cfg.steps, completed=step, arch=policy.arch,
                                loss=math.nan, val=best["mse"])
        while step < cfg.steps:
            lr = _lr_at(step, cfg)
            for group in optimizer.param_groups:
                group["lr"] = lr
            index = torch.randint(len(train), (cfg.batch_size,), generator=generator)
            obs_b, act_b, features_b = train.batch(index)
            if cfg.obs_noise > 0:
                obs_b = obs_b + cfg.obs_noise * torch.randn(obs_b.shape, generator=generator)
            with _pinned(policy, obs_b, features_b):
                terms = policy.loss(obs_b, act_b)
            optimizer.zero_grad(set_to_none=True)
            terms["loss"].backward()
            optimizer.step()
            step += 1
            if ema_params:
                # The warm-up keeps the EMA from dwelling on the random initialization.
                decay = min(cfg.ema_decay, (1.0 + step) / (10.0 + step))
                with torch.no_grad():
                    torch._foreach_lerp_(ema_params, params, 1.0 - decay)
                    for ema_buffer, buffer in zip(ema_buffers, buffers, strict=True):
                        ema_buffer.copy_(buffer)  # counters and statistics are not averaged
            loss = terms["loss"].item()
            running = loss if math.isnan(running) else 0.98 * running + 0.02 * loss
            elapsed = time.perf_counter() - start_time
            if step % cfg.eval_every == 0 or step == cfg.steps:
                record = {"step": step, "lr": lr, "train_loss": running,
                          "wall_time_s": round(elapsed, 1)}
                if val is not None:
                    val_terms = _validate(ema, val, val_batch)
                    record.update({f"val_{k}": v for k, v in val_terms.items()})
                    if val_terms["mse"] < best["mse"]:
                        best = {"step": step, "mse": val_terms["mse"]}
                        save_policy("best_val", step, {"val_mse": val_terms["mse"]})
                log.write(json.dumps(record) + "\n")
                log.flush()
                if not console.is_terminal:  # no live bar in a log file: print the line
                    console.print(json.dumps(record))
                progress.update(bar, val=best["mse"])
            if step == min(cfg.early_step, cfg.steps):
                save_policy("early", step)
            if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                ckpt = save_policy(f"checkpoints/step_{step}", step)
                _save_trainer_state(ckpt, step, policy, optimizer, generator,
                                    {"best": best, "wall_time_s": elapsed,
                                     "train_loss": running})
            progress.update(bar, completed=step, loss=running)
    log.close()
    save_policy("last", step)
    source = "best_val" if cfg.export == "best_val" and val is not None else "last"
    shutil.rmtree(out / "policy", ignore_errors=True)
    shutil.copytree(out / source, out / "policy")
    best_text = f"; lowest val mse {best['mse']:.4f} at step {best['step']}" if val else ""
    console.print(f"done: {step} steps in {elapsed:.0f} s{best_text}; "
                  f"exported {source}/ -> {out / 'policy'}")
    return TorchChunkingPolicy.load(out / "policy")
