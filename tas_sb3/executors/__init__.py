"""Ways to run a chunking policy at test time, all behind one :class:`Executor` interface."""

from __future__ import annotations

from typing import Any

from tas_sb3.chunking.base import ChunkingPolicy
from tas_sb3.executors.base import Executor, ObsHistory
from tas_sb3.executors.bid import BIDExecutor, bid_scores
from tas_sb3.executors.ema import EMAExecutor, ensemble_weights
from tas_sb3.executors.tas import TASExecutor
from tas_sb3.executors.vanilla import ClosedLoopExecutor, OpenLoopExecutor

__all__ = ["BASELINE_EXECUTORS", "BIDExecutor", "ClosedLoopExecutor", "EMAExecutor", "Executor",
           "ObsHistory", "OpenLoopExecutor", "TASExecutor", "bid_scores", "ensemble_weights",
           "make_executor"]

BASELINE_EXECUTORS = ("open-loop", "closed-loop", "ema", "bid-o", "bid-c")
"""The paper's baselines by name (Vanilla-O, Vanilla-C, EMA, BID-O, BID-C)."""


def make_executor(name: str, policy: ChunkingPolicy, *, n_action_steps: int = 8,
                  weak_policy: ChunkingPolicy | None = None, ema_m: float = 0.01,
                  ema_replan_every: int = 1, ema_window: int | None = None,
                  bid_samples: int = 20, **bid_kwargs: Any) -> Executor:
    """The baseline executor ``name`` (see :data:`BASELINE_EXECUTORS`) over ``policy``.

    ``n_action_steps`` is what open-loop and BID-O execute per chunk; BID needs
    ``weak_policy`` (an early checkpoint of the same run).
    """
    if name == "open-loop":
        return OpenLoopExecutor(policy, n_action_steps)
    if name == "closed-loop":
        return ClosedLoopExecutor(policy)
    if name == "ema":
        return EMAExecutor(policy, ema_m, ema_replan_every, ema_window)
    if name in ("bid-o", "bid-c"):
        if weak_policy is None:
            raise ValueError(f"{name} needs a weak policy (an early checkpoint of the same run)")
        steps = n_action_steps if name == "bid-o" else 1
        return BIDExecutor(policy, weak_policy, steps, bid_samples, **bid_kwargs)
    raise ValueError(f"unknown executor {name!r}; known: {', '.join(BASELINE_EXECUTORS)}")
