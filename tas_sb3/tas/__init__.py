"""Temporal Action Selection: the candidate cache, the env wrappers, the selector policies and
residual RL on top."""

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
from tas_sb3.tas.residual import (
    ResidualPolicy,
    ResidualSchedule,
    ResidualVecEnvWrapper,
    ResidualWrapper,
    TASResidualPolicy,
    TASResidualVecEnvWrapper,
    register_residual_policies,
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
    "ResidualPolicy",
    "ResidualSchedule",
    "ResidualVecEnvWrapper",
    "ResidualWrapper",
    "Selection",
    "TASEngine",
    "TASPolicy",
    "TASResidualPolicy",
    "TASResidualVecEnvWrapper",
    "TASVecEnvWrapper",
    "TASWrapper",
    "register_policies",
    "register_residual_policies",
]
