"""Selector policies for TAS: SB3 actor-critic policies over a :class:`TASWrapper` observation.

* :class:`TASPolicy` — the implicit space-aware selector of the paper (§IV-A): a state encoder
  ``φ(s_t, A_t)`` gives a query, an action encoder ``ψ(a_i)`` a key per candidate, and
  ``P(a_i) ∝ exp(cos(q, k_i) / τ)``.
* :class:`ImplicitMLPSelectorPolicy` — an MLP scores ``[s_t; A_t; a_i]`` per candidate (§V-C).
* :class:`ExplicitMLPSelectorPolicy` — an MLP maps ``[s_t; A_t]`` to ``k`` logits (§V-C).

All of them give masked candidates zero probability and take the same inputs: the flat
``"obs"``, the candidates in a :class:`CandidateFrame`, the mask and, when the observation has
``"prev_index"``, the previous selection. With ``"prev_index"`` the per-candidate networks
(``ψ`` and the implicit MLP) also see a flag on the candidate that continues the previous
selection's chunk (the SAME choice), so holding on to a chunk is one learnable direction.
``import tas_sb3`` registers the names for ``PPO``, ``A2C`` and sb3-contrib's ``MaskablePPO``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.distributions import CategoricalDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.distributions import Categorical
from torch.nn import functional as F

__all__ = [
    "CandidateFrame",
    "CosineSelector",
    "ExplicitMLPSelector",
    "ExplicitMLPSelectorPolicy",
    "ImplicitMLPSelector",
    "ImplicitMLPSelectorPolicy",
    "MaskableExplicitMLPSelectorPolicy",
    "MaskableImplicitMLPSelectorPolicy",
    "MaskableTASPolicy",
    "SelectorBatch",
    "SelectorInputs",
    "TASPolicy",
    "register_policies",
]

MASKED_LOGIT = -1e8
"""Logit of a masked candidate: large and finite, so entropies stay finite (as sb3-contrib)."""


@dataclass(frozen=True)
class CandidateFrame:
    """How candidates (and the observation) enter the selector's networks:
    ``x_i = (a_i − r(s)) / scale``.

    Absolute candidates differ by little next to their range and give nearly identical keys;
    offsets from where the agent is, at the scale of one step's motion, differ (see
    ``DESIGN.md``, "What a quick prototype taught us"). Build one with :meth:`for_base`.

    :param reference_indices: positions in the flat ``"obs"`` vector of the reference ``r(s)``,
        one per action dimension (e.g. the agent's x and y; −1: none for that dimension, such
        as a gripper command); None: no reference, only scaling
    :param scale: divisor in the candidates' units, one value or one per action dimension
    :param reference_low: with ``reference_high``, bounds of the base's ``MinMaxNormalizer``
        that map the reference (env units) into the candidates' normalized units; None when the
        candidates are in env units
    :param reference_high: see ``reference_low``
    :param obs_low: with ``obs_high``, bounds of the flat ``"obs"`` mapped to [-1, 1] before the
        networks (the reference is still read from the raw obs): observations in pixels would
        saturate tanh layers; None: the obs as observed
    :param obs_high: see ``obs_low``
    """

    reference_indices: tuple[int, ...] | None = None
    scale: float | tuple[float, ...] = 1.0
    reference_low: tuple[float, ...] | None = None
    reference_high: tuple[float, ...] | None = None
    obs_low: tuple[float, ...] | None = None
    obs_high: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if np.any(np.asarray(self.scale) <= 0):
            raise ValueError(f"scale must be > 0, got {self.scale}")
        if (self.reference_low is None) != (self.reference_high is None):
            raise ValueError("give both reference_low and reference_high, or neither")
        if self.reference_low is not None and self.reference_indices is None:
            raise ValueError("reference bounds without reference_indices")
        if (self.obs_low is None) != (self.obs_high is None):
            raise ValueError("give both obs_low and obs_high, or neither")

    @classmethod
    def for_base(cls, base: Any, reference_indices: Sequence[int] | None,
                 scale: float | Sequence[float], normalize_obs: bool = False,
                 obs_history: bool = False) -> CandidateFrame:
        """The frame for candidates of ``base`` as TAS observes them.

        :param base: the chunking policy the wrapper uses
        :param reference_indices: see the class; the reference is read in env action units
        :param scale: divisor in **env** action units (e.g. 25 px), converted here to the
            normalized units when the base has an ``action_normalizer``
        :param normalize_obs: map the obs to [-1, 1] with the base's ``obs_normalizer`` (when it
            has one and TAS observes raw observations, i.e. the base has no ``encode()``)
        :param obs_history: the wrapper's ``"obs"`` stacks the base's ``c`` observations
            (``obs_history=True``): the obs bounds repeat ``c`` times; the reference indices
            still name entries of the newest observation, which comes first

        For a base with ``encode()`` (an image base), TAS observes its features, which end
        with the ``c`` frames' normalized states: the reference indices then name entries of
        the env observation's state part (e.g. the agent x, y after a flat image) and are
        moved to the newest frame's state in the features, with the bounds chosen so that the
        selector maps the obs-normalized reference into the candidates' units.
        """
        indices = None if reference_indices is None else tuple(int(i) for i in reference_indices)
        scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (base.action_dim,))
        if indices is not None and hasattr(base, "encode"):
            return cls._for_encoded(base, indices, scale)
        obs_bounds: dict[str, tuple[float, ...]] = {}
        obs_normalizer = getattr(base, "obs_normalizer", None)
        if normalize_obs and obs_normalizer is not None and not hasattr(base, "encode"):
            frames = base.obs_horizon if obs_history else 1
            obs_bounds = {key: tuple(np.tile(bound.reshape(-1), frames).tolist()) for key, bound
                          in (("obs_low", obs_normalizer.low), ("obs_high", obs_normalizer.high))}
        normalizer = getattr(base, "action_normalizer", None)
        if normalizer is None:
            return cls(indices, tuple(scale.tolist()), **obs_bounds)
        norm_scale = tuple(np.where(normalizer.scale > 0, scale * normalizer.scale, 1.0).tolist())
        if indices is None:
            return cls(None, norm_scale, **obs_bounds)
        return cls(indices, norm_scale, tuple(normalizer.low.tolist()),
                   tuple(normalizer.high.tolist()), **obs_bounds)

    @classmethod
    def _for_encoded(cls, base: Any, indices: tuple[int, ...],
                     scale: np.ndarray) -> CandidateFrame:
        """:meth:`for_base` for a base that TAS observes through ``encode()``."""
        layout = getattr(base, "layout", None)
        obs_normalizer = getattr(base, "obs_normalizer", None)
        normalizer = getattr(base, "action_normalizer", None)
        if layout is None or obs_normalizer is None or normalizer is None:
            raise ValueError("a candidate frame reference on a base with encode() needs the "
                             "base's image layout and its obs and action normalizers (a "
                             "tas-sb3 image policy); use frame_reference=None for this base")
        state_start = layout.image_size
        bad = [i for i in indices if i != -1 and not state_start <= i < layout.size]
        if bad:
            raise ValueError(f"frame_reference {bad}: on an image base the reference must name "
                             f"entries of the observation's state part, "
                             f"{state_start}..{layout.size - 1}")
        # The newest frame's state is the last state_dim entries of the features.
        newest = base.feature_dim - layout.state_dim
        at = [max(i, state_start) for i in indices]
        feature_indices = tuple(-1 if i == -1 else newest + i - state_start for i in indices)
        # The action bounds in obs-normalized units: the selector's MinMax map of the reference
        # over these is then obs-normalized -> env units -> action-normalized.
        low = (normalizer.low - obs_normalizer.low[at]) * obs_normalizer.scale[at] - 1.0
        high = (normalizer.high - obs_normalizer.low[at]) * obs_normalizer.scale[at] - 1.0
        norm_scale = tuple(np.where(normalizer.scale > 0, scale * normalizer.scale, 1.0).tolist())
        return cls(feature_indices, norm_scale, tuple(low.tolist()), tuple(high.tolist()))


@dataclass(frozen=True)
class _Layout:
    """Sizes of a TAS observation, and where its parts lie in the flat selector input."""

    obs_dim: int
    k: int
    action_dim: int
    has_prev: bool

    @classmethod
    def from_space(cls, space: spaces.Space) -> _Layout:
        if not isinstance(space, spaces.Dict) or not {"obs", "candidates", "mask"} <= set(space):
            raise TypeError(f"selector policies need a TAS observation (a Dict with 'obs', "
                            f"'candidates' and 'mask'; see TASWrapper), got {space}")
        k, action_dim = space["candidates"].shape
        return cls(int(np.prod(space["obs"].shape)), k, action_dim, "prev_index" in space.spaces)

    @property
    def features_dim(self) -> int:
        return self.obs_dim + self.k * self.action_dim + self.k * (2 if self.has_prev else 1)

    @property
    def candidate_dim(self) -> int:
        """Size of one candidate's input to a per-candidate network (action + SAME flag)."""
        return self.action_dim + int(self.has_prev)


class SelectorBatch(NamedTuple):
    """What the selector's networks read, built once per batch by :meth:`SelectorInputs.inputs`."""

    features: torch.Tensor
    """Flat ``[obs | candidates in the frame | mask | prev_index]``, ``[B, features_dim]``."""
    candidates: torch.Tensor
    """Per-candidate inputs ``[B, k, candidate_dim]``: the candidate in the frame, then (with
    ``prev_index``) a flag on the one continuing the previous selection's chunk."""
    masked: torch.Tensor
    """``[B, k]`` bool, true where a candidate is masked."""


class SelectorInputs(BaseFeaturesExtractor):
    """Flat selector input ``[obs | candidates in the frame | mask | prev_index]``; the
    selectors read it with the per-candidate inputs and the mask (:meth:`inputs`).

    :param observation_space: a TAS observation space
    :param candidate_frame: how candidates are presented; None: as observed
    """

    def __init__(self, observation_space: spaces.Dict,
                 candidate_frame: CandidateFrame | None = None) -> None:
        layout = _Layout.from_space(observation_space)
        super().__init__(observation_space, layout.features_dim)
        self.layout = layout
        frame = candidate_frame or CandidateFrame()
        self.register_buffer("scale", torch.as_tensor(np.broadcast_to(
            np.asarray(frame.scale, dtype=np.float32), (layout.action_dim,)).copy()))
        self.reference_indices = frame.reference_indices
        if self.reference_indices is not None:
            if len(self.reference_indices) != layout.action_dim or not all(
                    -1 <= i < layout.obs_dim for i in self.reference_indices):
                raise ValueError(f"reference_indices {self.reference_indices} must name "
                                 f"{layout.action_dim} positions of the {layout.obs_dim}-D obs "
                                 "(or -1: no reference for that dimension)")
            self._reference_at = [max(i, 0) for i in self.reference_indices]
            # Rebuilt from the frame at construction, so not saved (older models load as is).
            self.register_buffer("reference_mask", torch.tensor(
                [float(i >= 0) for i in self.reference_indices]), persistent=False)
        self.normalize_reference = frame.reference_low is not None
        if self.normalize_reference:
            low = np.asarray(frame.reference_low, dtype=np.float32)
            span = np.asarray(frame.reference_high, dtype=np.float32) - low
            self.register_buffer("reference_low", torch.as_tensor(low))
            self.register_buffer("reference_gain", torch.as_tensor(_gain(span)))
        self.normalize_obs = frame.obs_low is not None
        if self.normalize_obs:
            low = np.asarray(frame.obs_low, dtype=np.float32)
            if low.shape != (layout.obs_dim,):
                raise ValueError(f"obs bounds of size {low.size} for a {layout.obs_dim}-D obs")
            self.register_buffer("obs_low", torch.as_tensor(low))
            self.register_buffer("obs_gain", torch.as_tensor(
                _gain(np.asarray(frame.obs_high, dtype=np.float32) - low)))
        self._derive_affine()
        self.register_load_state_dict_post_hook(_rederive_affine)

    def _derive_affine(self) -> None:
        """The maps of :meth:`forward` as ``x * gain + bias``, one fused op each at rollout
        time, from the saved buffers (so recomputed after every load). Not saved."""
        if self.reference_indices is not None:
            index = torch.tensor(self._reference_at, device=self.scale.device)
            gain, bias = self.reference_mask, torch.zeros_like(self.reference_mask)
            if self.normalize_reference:
                # MinMaxNormalizer.normalize: ((x − low) · g − 1) · [g > 0].
                live = (self.reference_gain > 0).float()
                gain = gain * self.reference_gain
                bias = -(self.reference_low * self.reference_gain + 1.0) * live * \
                    self.reference_mask
            # Negated and divided by the scale: the frame is then cands / scale + that.
            self.register_buffer("_ref_index", index, persistent=False)
            self.register_buffer("_ref_gain", -gain / self.scale, persistent=False)
            self.register_buffer("_ref_bias", -bias / self.scale, persistent=False)
        self.register_buffer("_inv_scale", 1.0 / self.scale, persistent=False)
        if self.normalize_obs:
            live = (self.obs_gain > 0).float()
            self.register_buffer("_obs_bias", -(self.obs_low * self.obs_gain + 1.0) * live,
                                 persistent=False)

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str,
                              *args: Any, **kwargs: Any) -> None:
        # Some runs saved the reference mask; it is rebuilt from the frame, so ignore it.
        state_dict.pop(prefix + "reference_mask", None)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.inputs(observations).features

    def inputs(self, observations: dict[str, torch.Tensor]) -> SelectorBatch:
        """Everything the selector reads, from the parts of the observation directly (rather
        than sliced back out of the flat features: at rollout time every op counts)."""
        obs = observations["obs"].flatten(1).float()
        mask = observations["mask"].float()
        cands = observations["candidates"].float()
        if self.reference_indices is not None:
            # −reference / scale, the reference in candidate units (normalized as the base
            # normalizes actions): (cands − reference) / scale in two fused ops.
            offset = torch.addcmul(self._ref_bias, obs.index_select(1, self._ref_index),
                                   self._ref_gain)
            cands = torch.addcmul(offset.unsqueeze(1), cands, self._inv_scale)
        else:
            cands = cands * self._inv_scale
        cands = cands * mask.unsqueeze(-1)
        if self.normalize_obs:
            obs = torch.addcmul(self._obs_bias, obs, self.obs_gain)
        parts, per_candidate = [obs, cands.flatten(1), mask], cands
        if self.layout.has_prev:
            prev = observations["prev_index"].float()
            parts.append(prev)
            # Previous index j makes j+1 the SAME candidate; after j = k-1 none is.
            same = F.pad(prev[:, :-1], (1, 0))
            per_candidate = torch.cat([cands, same.unsqueeze(-1)], dim=-1)
        return SelectorBatch(torch.cat(parts, dim=1), per_candidate, mask < 0.5)


def masked_logits(selector: nn.Module, batch: SelectorBatch) -> torch.Tensor:
    """The selector's candidate logits ``[B, k]``, masked candidates at ``MASKED_LOGIT``."""
    return selector(batch.features, batch.candidates).masked_fill(batch.masked, MASKED_LOGIT)


def _rederive_affine(module: SelectorInputs, incompatible_keys: Any) -> None:
    """Load hook (a module-level function, so the module still pickles)."""
    module._derive_affine()


def _gain(span: np.ndarray) -> np.ndarray:
    """``2 / span`` (0 where the span is 0), as ``MinMaxNormalizer`` maps onto [-1, 1]."""
    return np.where(span > 0, 2.0 / np.where(span > 0, span, 1.0), 0.0).astype(np.float32)


class _MLP(nn.Sequential):
    """``nn.Sequential`` that calls its layers' ``forward`` directly: the selector's layers are
    small enough that the per-module hook machinery of ``__call__`` costs a tenth of their
    rollout time. Module hooks on the layers themselves therefore do not fire.

    A selector's MLP (``Linear`` layers with :class:`_Tanh` between them) runs without autograd
    (rollouts, evaluation) as :meth:`_folded_forward`, which gives the same bits with half the
    elementwise passes."""

    def __init__(self, *layers: nn.Module) -> None:
        super().__init__(*layers)
        kinds = [type(layer) for layer in self]
        self._foldable = len(kinds) % 2 == 1 and all(
            kind is (nn.Linear if i % 2 == 0 else _Tanh) for i, kind in enumerate(kinds))
        self._folded: list[tuple[torch.Tensor, torch.Tensor]] = []
        self._folded_key: tuple[tuple[int, int], ...] = ()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._foldable and not torch.is_grad_enabled():
            return self._folded_forward(x)
        for layer in self:
            x = layer.forward(x)
        return x

    def _folded_forward(self, x: torch.Tensor) -> torch.Tensor:
        """``forward`` with the powers of two of ``tanh(z) = 2 σ(2z) − 1`` moved into the
        weights: each hidden layer is ``σ(z') − ½`` of a pre-activation ``z'`` whose weights
        carry the factors (2 for the ``2z``, 2 for the previous layer's ``2·``). Scaling by a
        power of two is exact in binary floating point and commutes with every rounding of a
        matrix product, so the output equals ``forward``'s bit for bit, in two elementwise
        passes per hidden layer instead of four."""
        folded = self._folded_weights()
        shape = x.shape
        x = x.reshape(-1, shape[-1])
        for i, (weight, bias) in enumerate(folded):
            x = torch.addmm(bias, x, weight.t())
            if i < len(folded) - 1:
                x = torch.sigmoid_(x).sub_(0.5)
        return x.reshape(*shape[:-1], x.shape[-1])

    def _folded_weights(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The weights of :meth:`_folded_forward`, rebuilt whenever a parameter changes (an
        optimizer step or a load bumps its version)."""
        linears = list(self._modules.values())[::2]
        # Through _parameters: attribute access to a module's parameters is slow at this rate.
        key = tuple((p._version, p.data_ptr()) for layer in linears
                    for p in layer._parameters.values())
        if key != self._folded_key:
            with torch.no_grad():
                last = len(linears) - 1
                self._folded = [
                    (layer.weight * ((1.0 if i == 0 else 2.0) * (1.0 if i == last else 2.0)),
                     layer.bias * (1.0 if i == last else 2.0))
                    for i, layer in enumerate(linears)]
            self._folded_key = key
        return self._folded


def _sigmoid_tanh(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x)`` as ``2 σ(2x) − 1`` (within 2e-7; see :class:`_Tanh`)."""
    return torch.sigmoid(x * 2.0).mul_(2.0).sub_(1.0)


class _TanhFunction(torch.autograd.Function):
    """:func:`_sigmoid_tanh` with torch's ``tanh`` backward, ``g (1 − y²)``."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        y = _sigmoid_tanh(x)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


class _Tanh(nn.Tanh):
    """``nn.Tanh`` computed as ``2 σ(2x) − 1``: the same function (within 2e-7), at about a
    third of the cost of torch's CPU ``tanh`` (which is not vectorized as its sigmoid is), the
    selector's dearest op at rollout time (``benchmarks/bench_tas.py`` part 1) and a seventh of
    PPO's update. With autograd its backward is torch's own ``tanh`` backward. Only the
    selectors use it: their outputs are logits, which pick one of the base's own candidates, so
    the last-bit difference reaches an action only through a near-tie; a residual's output is
    an action."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() and x.requires_grad:
            return _TanhFunction.apply(x)
        return _sigmoid_tanh(x)


def _mlp(in_dim: int, hidden: Sequence[int], activation: type[nn.Module], out_dim: int,
         logits: bool = False) -> nn.Sequential:
    """An MLP; ``logits``: its output only ranks candidates (a selector), so a Tanh may be
    the faster :class:`_Tanh`."""
    if logits and activation is nn.Tanh:
        activation = _Tanh
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), activation()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return _MLP(*layers)


class CosineSelector(nn.Module):
    """Implicit space-aware selector: ``cos(φ(s, A), ψ(a_i)) / τ``.

    :param layout: observation layout
    :param hidden: hidden widths of ``φ`` and ``ψ``
    :param activation: activation class
    :param embed_dim: size of the query and key embeddings
    :param temperature: τ; cosine scores lie in [-1, 1], so logits in ``[-1/τ, 1/τ]``
    """

    def __init__(self, layout: _Layout, hidden: Sequence[int], activation: type[nn.Module],
                 embed_dim: int = 64, temperature: float = 0.1) -> None:
        super().__init__()
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.temperature = temperature
        self.state_encoder = _mlp(layout.features_dim, hidden, activation, embed_dim,
                                   logits=True)
        self.action_encoder = _mlp(layout.candidate_dim, hidden, activation, embed_dim,
                                   logits=True)

    def forward(self, features: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        query = self.state_encoder(features)
        keys = self.action_encoder(candidates)
        if torch.is_grad_enabled() and keys.requires_grad:
            return _cosine(keys, query) / self.temperature
        return _cosine_inference(keys, query) / self.temperature


def _cosine(keys: torch.Tensor, query: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``F.cosine_similarity(keys, query[:, None], dim=-1)`` (within 3e-7, each norm clamped at
    ``eps`` as there) for keys ``[B, k, d]`` and a query ``[B, d]``, as ``(k_i · q̂) / ‖k_i‖``.
    Torch's version expands the query to the keys' shape first, and its forward and backward
    then cost several more elementwise passes over ``[B, k, d]``: at PPO's minibatch of 2048
    (``[2048, 8, 64]``) about twice the time of this one. Without autograd (rollouts,
    evaluation) the selectors use :func:`_cosine_inference`, torch's arithmetic bit for bit,
    which leaves the shipped selectors' choices as they were recorded."""
    q = query / torch.linalg.vector_norm(query, dim=-1, keepdim=True).clamp_min(eps)
    norms = torch.linalg.vector_norm(keys, dim=-1).clamp_min(eps)
    return (keys * q.unsqueeze(1)).sum(-1) / norms


def _cosine_inference(keys: torch.Tensor, query: torch.Tensor, eps: float = 1e-8
                      ) -> torch.Tensor:
    """``F.cosine_similarity(keys, query[:, None], dim=-1)`` bit for bit, without autograd:
    the same operations in the same order as torch's, except that the query is normalized
    once rather than after its expansion to the keys' shape (torch's takes the norm of, and
    divides, ``k`` copies of it)."""
    key_norms = torch.linalg.vector_norm(keys, dim=-1, keepdim=True).clamp_min_(eps)
    query_norm = torch.linalg.vector_norm(query, dim=-1, keepdim=True).clamp_min_(eps)
    return ((keys / key_norms) * (query / query_norm).unsqueeze(1)).sum(-1)


class ImplicitMLPSelector(nn.Module):
    """One MLP scoring ``[s; A; a_i]`` for each candidate.

    :param layout: observation layout
    :param hidden: hidden widths
    :param activation: activation class
    """

    def __init__(self, layout: _Layout, hidden: Sequence[int],
                 activation: type[nn.Module]) -> None:
        super().__init__()
        self.scorer = _mlp(layout.features_dim + layout.candidate_dim, hidden, activation, 1,
                           logits=True)

    def forward(self, features: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        context = features.unsqueeze(1).expand(-1, candidates.shape[1], -1)
        return self.scorer(torch.cat([context, candidates], dim=-1)).squeeze(-1)


class ExplicitMLPSelector(nn.Module):
    """One MLP from ``[s; A]`` to ``k`` logits.

    :param layout: observation layout
    :param hidden: hidden widths
    :param activation: activation class
    """

    def __init__(self, layout: _Layout, hidden: Sequence[int],
                 activation: type[nn.Module]) -> None:
        super().__init__()
        self.net = _mlp(layout.features_dim, hidden, activation, layout.k, logits=True)

    def forward(self, features: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        return self.net(features)


class _SelectorHooks:
    """The SB3 policy hooks shared by every selector; mixed into ``ActorCriticPolicy`` and
    sb3-contrib's ``MaskableActorCriticPolicy``.

    ``net_arch`` keeps SB3's meaning: ``pi`` sizes the selector's networks, ``vf`` the value
    MLP (on the same flat input). Only :class:`CosineSelector` takes ``selector_kwargs``
    (``embed_dim``, ``temperature``).
    """

    selector_class: ClassVar[type[nn.Module]]
    observation_space: spaces.Space
    action_space: spaces.Space

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        *args: Any,
        candidate_frame: CandidateFrame | None = None,
        selector_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if "features_extractor_class" in kwargs or "features_extractor_kwargs" in kwargs:
            raise TypeError(f"{type(self).__name__} builds its inputs itself; shape them with "
                            "candidate_frame instead of features_extractor_class/_kwargs")
        layout = _Layout.from_space(observation_space)
        if not isinstance(action_space, spaces.Discrete) or action_space.n != layout.k:
            raise TypeError(f"selector policies choose among {layout.k} candidates: the action "
                            f"space must be Discrete({layout.k}), got {action_space}")
        self.layout = layout
        self.candidate_frame = candidate_frame
        # SB3 rescales image observations in predict; the lean predict then defers to it.
        self._has_image_obs = any(is_image_space(sub) for sub in observation_space.spaces.values())
        self.selector_kwargs = dict(selector_kwargs or {})
        super().__init__(  # type: ignore[call-arg]
            observation_space, action_space, lr_schedule, *args,
            features_extractor_class=SelectorInputs,
            features_extractor_kwargs={"candidate_frame": candidate_frame}, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        arch = self.net_arch
        pi, vf = (arch.get("pi", []), arch.get("vf", [])) if isinstance(arch, dict) else (arch,
                                                                                         arch)
        self.selector = self.selector_class(self.layout, pi, self.activation_fn,
                                            **self.selector_kwargs)
        self.value_net = _mlp(self.layout.features_dim, vf, self.activation_fn, 1)
        if self.ortho_init:
            for net, out_gain in ((self.selector, 0.01), (self.value_net, 1.0)):
                net.apply(partial(self.init_weights, gain=np.sqrt(2)))
                # Small output weights start the MLP selectors near uniform, as SB3 does.
                self.init_weights(_last(net), gain=out_gain)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    def _inputs(self, obs: PyTorchObs) -> tuple[SelectorBatch, torch.Tensor]:
        """The selector's inputs and the value net's, from an observation batch (preprocessed
        as SB3's ``extract_features`` does)."""
        obs = preprocess_obs(obs, self.observation_space,  # type: ignore[arg-type]
                             normalize_images=self.normalize_images)  # type: ignore[attr-defined]
        batch = self.pi_features_extractor.inputs(obs)  # type: ignore[attr-defined]
        if self.share_features_extractor:  # type: ignore[attr-defined]
            return batch, batch.features
        return batch, self.vf_features_extractor(obs)  # type: ignore[attr-defined]

    def _logits(self, batch: SelectorBatch) -> torch.Tensor:
        return masked_logits(self.selector, batch)

    def _distribution(self, batch: SelectorBatch,
                      action_masks: np.ndarray | torch.Tensor | None = None) -> Distribution:
        logits = self._logits(batch)
        if isinstance(self.action_dist, CategoricalDistribution):
            # What proba_distribution does, minus torch's argument validation: these logits are
            # finite by construction, and the check costs as much as the selector's forward pass.
            self.action_dist.distribution = Categorical(logits=logits, validate_args=False)
            dist = self.action_dist
        else:
            dist = self.action_dist.proba_distribution(action_logits=logits)
        if action_masks is not None:
            dist.apply_masking(action_masks)
        return dist

    def forward(self, obs: PyTorchObs, deterministic: bool = False,
                action_masks: np.ndarray | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch, vf_features = self._inputs(obs)
        dist = self._distribution(batch, action_masks)
        actions = dist.get_actions(deterministic=deterministic)
        return actions, self.value_net(vf_features), dist.log_prob(actions)

    def evaluate_actions(self, obs: PyTorchObs, actions: torch.Tensor,
                         action_masks: torch.Tensor | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch, vf_features = self._inputs(obs)
        dist = self._distribution(batch, action_masks)
        return self.value_net(vf_features), dist.log_prob(actions), dist.entropy()

    def get_distribution(self, obs: PyTorchObs,
                         action_masks: np.ndarray | None = None) -> Distribution:
        return self._distribution(self._inputs(obs)[0], action_masks)

    def predict_values(self, obs: PyTorchObs) -> torch.Tensor:
        return self.value_net(self._inputs(obs)[1])

    def selector_logits(self, obs: PyTorchObs) -> torch.Tensor:
        """Masked candidate logits ``[B, k]`` (unnormalized)."""
        return self._logits(self._inputs(obs)[0])

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False, **kwargs: Any) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` minus its generic per-call preprocessing (every TAS input is a
        float ``Box``): the selector then costs about its networks alone at rollout time.
        Deterministic actions equal SB3's; sampled ones follow the same distribution from
        another random stream (Gumbel-max). Action masks, or observations SB3 would rescale
        (images), take SB3's own path."""
        if kwargs.get("action_masks") is not None or not isinstance(observation, dict) \
                or self._has_image_obs:
            return super().predict(observation, state, episode_start,  # type: ignore[misc]
                                   deterministic, **kwargs)
        single = np.ndim(observation["mask"]) == 1
        if self.training:  # type: ignore[attr-defined]
            self.set_training_mode(False)  # type: ignore[attr-defined]
        with torch.inference_mode():
            obs = {key: torch.as_tensor(np.asarray(value), dtype=torch.float32)
                   for key, value in observation.items()}
            if single:
                obs = {key: value.unsqueeze(0) for key, value in obs.items()}
            # SB3's preprocessing of float Boxes is a cast to float, done above.
            logits = self._logits(self.pi_features_extractor.inputs(obs))  # type: ignore[attr-defined]
            if deterministic:
                actions = logits.argmax(dim=-1)
            else:
                # Gumbel-max, argmax(logits + G) with G = −log E, E ~ Exp(1): a draw from
                # Categorical(logits) at a third of the cost of building the distribution and
                # sampling it (another random stream). exponential_ never returns 0 (torch makes
                # sure of it, as F.gumbel_softmax relies on it), so no draw is infinite.
                actions = (logits - torch.empty_like(logits).exponential_().log_()).argmax(dim=-1)
        out = actions.numpy()
        return (out.squeeze(axis=0) if single else out), state

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        del data["features_extractor_class"], data["features_extractor_kwargs"]
        data.update(candidate_frame=self.candidate_frame, selector_kwargs=self.selector_kwargs)
        return data


def _last(module: nn.Module) -> nn.Module:
    """The output layer of a selector (its last ``nn.Linear``)."""
    return [m for m in module.modules() if isinstance(m, nn.Linear)][-1]


class TASPolicy(_SelectorHooks, ActorCriticPolicy):
    """Implicit space-aware selector (:class:`CosineSelector`); deterministic = argmax."""

    selector_class = CosineSelector


class ImplicitMLPSelectorPolicy(_SelectorHooks, ActorCriticPolicy):
    """Selector scoring ``[s; A; a_i]`` per candidate (:class:`ImplicitMLPSelector`)."""

    selector_class = ImplicitMLPSelector


class ExplicitMLPSelectorPolicy(_SelectorHooks, ActorCriticPolicy):
    """Selector mapping ``[s; A]`` to ``k`` logits (:class:`ExplicitMLPSelector`)."""

    selector_class = ExplicitMLPSelector


class MaskableTASPolicy(_SelectorHooks, MaskableActorCriticPolicy):
    """:class:`TASPolicy` for sb3-contrib's ``MaskablePPO``."""

    selector_class = CosineSelector


class MaskableImplicitMLPSelectorPolicy(_SelectorHooks, MaskableActorCriticPolicy):
    """:class:`ImplicitMLPSelectorPolicy` for sb3-contrib's ``MaskablePPO``."""

    selector_class = ImplicitMLPSelector


class MaskableExplicitMLPSelectorPolicy(_SelectorHooks, MaskableActorCriticPolicy):
    """:class:`ExplicitMLPSelectorPolicy` for sb3-contrib's ``MaskablePPO``."""

    selector_class = ExplicitMLPSelector


def register_policies() -> None:
    """Make ``"TASPolicy"``, ``"ImplicitMLPSelectorPolicy"`` and ``"ExplicitMLPSelectorPolicy"``
    valid policy names of ``PPO``, ``A2C`` and ``MaskablePPO``."""
    plain = {cls.__name__: cls for cls in (TASPolicy, ImplicitMLPSelectorPolicy,
                                           ExplicitMLPSelectorPolicy)}
    for algo in (PPO, A2C):
        algo.policy_aliases.update(plain)
    MaskablePPO.policy_aliases.update({
        "TASPolicy": MaskableTASPolicy,
        "ImplicitMLPSelectorPolicy": MaskableImplicitMLPSelectorPolicy,
        "ExplicitMLPSelectorPolicy": MaskableExplicitMLPSelectorPolicy,
    })
