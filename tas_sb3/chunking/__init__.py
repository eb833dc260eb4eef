"""Frozen action-chunking base policies: the protocol, our architectures and their training."""

from tas_sb3.chunking.base import (
    ChunkingPolicy,
    MinMaxNormalizer,
    as_numpy,
    check_chunk,
    check_chunking_policy,
    sample_chunks,
)
from tas_sb3.chunking.cvae import CVAEConfig, CVAEPolicy
from tas_sb3.chunking.diffusion import DiffusionConfig, DiffusionPolicy
from tas_sb3.chunking.mlp import MLPConfig, MLPPolicy
from tas_sb3.chunking.policy import (
    ARCHITECTURES,
    ChunkingConfig,
    TorchChunkingPolicy,
    available_checkpoints,
    load_chunking_policy,
)
from tas_sb3.chunking.vqbet import VQBeTConfig, VQBeTPolicy

__all__ = [
    "ARCHITECTURES",
    "CVAEConfig",
    "CVAEPolicy",
    "ChunkingConfig",
    "ChunkingPolicy",
    "DiffusionConfig",
    "DiffusionPolicy",
    "MLPConfig",
    "MLPPolicy",
    "MinMaxNormalizer",
    "TorchChunkingPolicy",
    "VQBeTConfig",
    "VQBeTPolicy",
    "as_numpy",
    "available_checkpoints",
    "check_chunk",
    "check_chunking_policy",
    "load_chunking_policy",
    "sample_chunks",
]
