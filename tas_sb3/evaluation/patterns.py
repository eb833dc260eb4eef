"""Selection analytics (paper §V-E, Fig. 6): which candidate TAS executes when, and how it moves
between chunks, over successful rollouts aligned in time by dynamic time warping.

Each successful episode's per-step ``tas_index`` and ``tas_pattern`` (from the evaluation
runner's traces) is mapped onto the time axis of a reference episode — the successful one of
median length — by DTW on a progress signal (PushT: the coverage after each step). At reference
step ``r`` the probability of index ``i`` is the share of all episode steps mapped to ``r`` that
executed ``i``; the same for the SAME/NEWER/OLDER transitions (an episode's first step has no
transition and is left out).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from dtaidistance import dtw

from tas_sb3.tas.cache import NEWER, OLDER, SAME

__all__ = ["SelectionStats", "align", "pattern_counts", "selection_statistics"]

PATTERNS = (("SAME", SAME), ("NEWER", NEWER), ("OLDER", OLDER))


def align(progress: Sequence[float], reference: Sequence[float]) -> np.ndarray:
    """DTW warping path between two progress curves: ``[n_pairs, 2]`` rows of (step of
    ``progress``, step of ``reference``), covering every step of both, monotone."""
    path = dtw.warping_path(np.asarray(progress, dtype=np.double),
                            np.asarray(reference, dtype=np.double), use_c=True)
    return np.asarray(path, dtype=np.int64)


def pattern_counts(patterns: Sequence[int]) -> dict[str, int]:
    """How often each transition occurs in one sequence of pattern codes."""
    codes = np.asarray(patterns)
    return {name: int(np.sum(codes == code)) for name, code in PATTERNS}


@dataclass
class SelectionStats:
    """Aligned and overall selection statistics of a set of successful episodes.

    :param index_prob: ``[R, k]`` P(index i) at each reference step
    :param pattern_prob: ``[R, 3]`` P(SAME, NEWER, OLDER) at each reference step (NaN where no
        transition maps)
    :param index_overall: ``[k]`` over all steps of all episodes (unaligned)
    :param pattern_overall: ``[3]`` over all transitions
    :param n_episodes: successful episodes used
    :param reference_episode: the episode whose time axis the others were warped onto
    """

    index_prob: np.ndarray
    pattern_prob: np.ndarray
    index_overall: np.ndarray
    pattern_overall: np.ndarray
    n_episodes: int
    reference_episode: int

    def save(self, folder: str | Path) -> list[Path]:
        """``selection_aligned.csv`` (per reference step), ``selection_overall.csv`` and
        ``selection_patterns.png`` (a figure like the paper's Fig. 6)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        k = self.index_prob.shape[1]
        aligned = folder / "selection_aligned.csv"
        with aligned.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", *(f"P{i}" for i in range(k)),
                             *(f"P_{name}" for name, _ in PATTERNS)])
            for r, (p, q) in enumerate(zip(self.index_prob, self.pattern_prob, strict=True)):
                writer.writerow([r, *np.round(p, 6), *np.round(q, 6)])
        overall = folder / "selection_overall.csv"
        with overall.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["quantity", "probability"])
            for i, p in enumerate(self.index_overall):
                writer.writerow([f"P{i}", round(float(p), 6)])
            for (name, _), p in zip(PATTERNS, self.pattern_overall, strict=True):
                writer.writerow([name, round(float(p), 6)])
        return [aligned, overall, self.plot(folder / "selection_patterns.png")]

    def plot(self, path: Path) -> Path:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        steps = np.arange(len(self.index_prob))
        k = self.index_prob.shape[1]
        top.stackplot(steps, self.index_prob.T, labels=[f"P{i}" for i in range(k)],
                      colors=plt.cm.viridis(np.linspace(0, 1, k)))
        top.set(ylabel="selection probability", ylim=(0, 1),
                title=f"TAS selections over {self.n_episodes} successful rollouts (DTW-aligned)")
        top.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
        for (name, _), column in zip(PATTERNS, self.pattern_prob.T, strict=True):
            bottom.plot(steps, column, label=name)
        bottom.set(xlabel="aligned step", ylabel="transition probability", ylim=(0, 1))
        bottom.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
        return path


def selection_statistics(episodes: Sequence[dict[str, Any]], k: int,
                         progress_key: str = "coverage") -> SelectionStats:
    """Statistics of the successful ``episodes`` (``episodes.json`` rows with a ``trace``).

    :param episodes: per-episode records; those with ``success`` and a trace holding
        ``tas_index``, ``tas_pattern`` and ``progress_key`` are used
    :param k: number of candidates
    :param progress_key: the trace entry DTW aligns on
    """
    used = [e for e in episodes if e.get("success") and
            {"tas_index", "tas_pattern", progress_key} <= set(e.get("trace", {}))]
    if not used:
        raise ValueError(f"no successful episode with a trace of tas_index, tas_pattern and "
                         f"{progress_key!r}: evaluate a TAS executor first (tas-sb3 analyze)")
    lengths = [len(e["trace"]["tas_index"]) for e in used]
    ref = used[int(np.argsort(lengths)[len(lengths) // 2])]
    ref_progress = ref["trace"][progress_key]
    n_ref = len(ref_progress)
    index_counts = np.zeros((n_ref, k))
    pattern_counts_ = np.zeros((n_ref, len(PATTERNS)))
    all_index, all_pattern = [], []
    for e in used:
        index = np.asarray(e["trace"]["tas_index"], dtype=np.int64)
        pattern = np.asarray(e["trace"]["tas_pattern"], dtype=np.int64)
        path = align(e["trace"][progress_key], ref_progress)
        steps, ref_steps = path[:, 0], path[:, 1]
        np.add.at(index_counts, (ref_steps, index[steps]), 1.0)
        for column, (_, code) in enumerate(PATTERNS):
            np.add.at(pattern_counts_[:, column], ref_steps, (pattern[steps] == code) * 1.0)
        all_index.append(index)
        all_pattern.append(pattern)
    index_prob = index_counts / index_counts.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        pattern_prob = pattern_counts_ / pattern_counts_.sum(axis=1, keepdims=True)
    flat_index = np.concatenate(all_index)
    flat_pattern = np.concatenate(all_pattern)
    transitions = flat_pattern[flat_pattern >= 0]
    return SelectionStats(
        index_prob=index_prob, pattern_prob=pattern_prob,
        index_overall=np.bincount(flat_index, minlength=k) / len(flat_index),
        pattern_overall=np.array([np.mean(transitions == code) for _, code in PATTERNS]),
        n_episodes=len(used), reference_episode=int(ref["episode"]))
