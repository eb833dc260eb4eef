"""Vectorized rollouts of any executor -> success rate (Wilson CI), coverage, smoothness, logs."""

from tas_sb3.evaluation.runner import EpisodeRecord, EvalResult, evaluate, wilson_interval

__all__ = ["EpisodeRecord", "EvalResult", "evaluate", "wilson_interval"]
