"""Temporal Action Selection: the candidate cache, the env wrappers and the selector policies."""

from tas_sb3.tas.cache import CandidateCache, Selection
from tas_sb3.tas.engine import TASEngine
from tas_sb3.tas.policies import (
    CandidateFrame,
    ExplicitMLPSelectorPolicy,
    ImplicitMLPSelectorPolicy,
    MaskableExplicitMLPSelectorPolicy,
    MaskableImplicitMLPSelectorPolicy,
    MaskableTASPolicy,
    TASPolicy,
    register_policies,
)
from tas_sb3.tas.vec import TASVecEnvWrapper
from tas_sb3.tas.wrapper import TASWrapper

__all__ = [
    "CandidateCache",
    "CandidateFrame",
    "ExplicitMLPSelectorPolicy",
    "ImplicitMLPSelectorPolicy",
    "MaskableExplicitMLPSelectorPolicy",
    "MaskableImplicitMLPSelectorPolicy",
    "MaskableTASPolicy",
    "Selection",
    "TASEngine",
    "TASPolicy",
    "TASVecEnvWrapper",
    "TASWrapper",
    "register_policies",
]
