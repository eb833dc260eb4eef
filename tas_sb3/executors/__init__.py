"""Ways to run a chunking policy at test time, all behind one :class:`Executor` interface."""

from tas_sb3.executors.base import Executor, ObsHistory
from tas_sb3.executors.vanilla import ClosedLoopExecutor, OpenLoopExecutor

__all__ = ["ClosedLoopExecutor", "Executor", "ObsHistory", "OpenLoopExecutor"]
