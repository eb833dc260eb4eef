"""Vectorized rollouts of any executor -> success rate (Wilson CI), coverage, smoothness, logs."""

from tas_sb3.evaluation.runner import (
    EpisodeRecord,
    EvalResult,
    environment,
    evaluate,
    wilson_interval,
)

__all__ = ["EpisodeRecord", "EvalResult", "environment", "evaluate", "wilson_interval"]
