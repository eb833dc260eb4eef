"""Selection analytics: pattern codes and counts on a hand-made sequence, DTW alignment of
time-stretched episodes whose aligned statistics are known."""

import numpy as np
import pytest

from tas_sb3.evaluation.patterns import align, pattern_counts, selection_statistics
from tas_sb3.tas.cache import NEWER, NO_PATTERN, OLDER, SAME, CandidateCache


def patterns_of(indices, k=8):
    """Pattern codes the candidate cache assigns to a sequence of selections."""
    cache = CandidateCache(1, k, horizon=10, action_dim=1)
    out = []
    for index in indices:
        cache.push(np.zeros((1, 10, 1)))
        out.append(int(cache.select(np.array([index])).pattern[0]))
    return out


def test_pattern_counts_of_a_hand_made_selection_sequence():
    indices = [0, 1, 2, 0, 0, 3, 4, 7, 2]
    # 1 after 0: SAME; 2 after 1: SAME; 0 after 2: NEWER; 0 after 0: NEWER; 3 after 0: OLDER;
    # 4 after 3: SAME; 7 after 4: OLDER; anything after k-1 = 7: SAME.
    codes = patterns_of(indices)
    assert codes == [NO_PATTERN, SAME, SAME, NEWER, NEWER, OLDER, SAME, OLDER, SAME]
    assert pattern_counts(codes) == {"SAME": 4, "NEWER": 2, "OLDER": 2}


def stretched(indices, factor, episode, success=True):
    """An episode that makes the same selections ``factor`` times slower, progress likewise."""
    index = np.repeat(indices, factor).tolist()
    progress = np.repeat(np.linspace(0.0, 1.0, len(indices)), factor).tolist()
    return {"episode": episode, "success": success,
            "trace": {"tas_index": index, "tas_pattern": patterns_of(index, k=4),
                      "coverage": progress}}


def test_dtw_maps_time_stretched_episodes_onto_the_median_one():
    base = [0, 1, 2, 3, 0, 0, 1, 2, 1, 0]
    episodes = [stretched(base, 1, 0), stretched(base, 2, 1), stretched(base, 3, 2),
                stretched([3] * 10, 1, 3, success=False)]       # failures are left out
    stats = selection_statistics(episodes, k=4)
    assert stats.n_episodes == 3 and stats.reference_episode == 1   # median length: 20 steps
    # Every step mapped onto reference step r selected the reference's own index there.
    expected = np.eye(4)[np.repeat(base, 2)]
    np.testing.assert_allclose(stats.index_prob, expected)
    # Overall index frequencies: each episode repeats ``base``, so they are base's own.
    np.testing.assert_allclose(stats.index_overall, np.bincount(base, minlength=4) / len(base))
    # Overall transitions: the counts of the three sequences together.
    total = {"SAME": 0, "NEWER": 0, "OLDER": 0}
    for e in episodes[:3]:
        for name, n in pattern_counts(e["trace"]["tas_pattern"]).items():
            total[name] += n
    n = sum(total.values())
    np.testing.assert_allclose(stats.pattern_overall,
                               [total["SAME"] / n, total["NEWER"] / n, total["OLDER"] / n])


def test_align_is_a_monotone_path_over_both_sequences():
    path = align([0.0, 0.5, 0.5, 1.0], [0.0, 0.5, 1.0])
    assert path[0].tolist() == [0, 0] and path[-1].tolist() == [3, 2]
    assert np.all(np.diff(path, axis=0) >= 0)
    assert {(1, 1), (2, 1)} <= {tuple(p) for p in path.tolist()}


def test_statistics_need_traced_successes():
    with pytest.raises(ValueError, match="tas-sb3 analyze"):
        selection_statistics([{"episode": 0, "success": True}], k=4)


def test_saved_outputs(tmp_path):
    stats = selection_statistics([stretched([0, 1, 2], 2, 0)], k=4)
    paths = stats.save(tmp_path)
    assert [p.name for p in paths] == ["selection_aligned.csv", "selection_overall.csv",
                                       "selection_patterns.png"]
    lines = (tmp_path / "selection_aligned.csv").read_text().splitlines()
    assert lines[0].startswith("step,P0,P1,P2,P3,P_SAME") and len(lines) == 7
