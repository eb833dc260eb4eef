"""Frozen action-chunking base policies: the protocol, our architectures and their training."""

from tas_sb3.chunking.base import (
    ChunkingPolicy,
    MinMaxNormalizer,
    as_numpy,
    check_chunk,
    check_chunking_policy,
)

__all__ = ["ChunkingPolicy", "MinMaxNormalizer", "as_numpy", "check_chunk", "check_chunking_policy"]
