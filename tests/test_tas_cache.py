"""CandidateCache: candidate sets, masks, successors and patterns, worked out by hand."""

import numpy as np
import pytest

from tas_sb3.tas.cache import NEWER, NO_PATTERN, OLDER, SAME, CandidateCache

K, L = 3, 5


def chunk(t: int) -> np.ndarray:
    """The chunk made at step t: position p holds 10 t + p."""
    return (10.0 * t + np.arange(L, dtype=np.float32))[None, :, None]


def test_first_k_plus_3_steps_by_hand():
    cache = CandidateCache(1, K, L, 1)
    cache.reset()
    # (requested index, executed index, candidates, mask, successor or None, pattern)
    # candidate i at step t = position i of the chunk made at t - i = 10 (t - i) + i
    expected = [
        (0, 0, [0, 0, 0], [1, 0, 0], None, NO_PATTERN),
        (2, 1, [10, 1, 0], [1, 1, 0], 1, SAME),       # 2 masked -> oldest valid (1); j=0: SAME=1
        (0, 0, [20, 11, 2], [1, 1, 1], 2, NEWER),     # j=1: SAME=2, 0 < 2
        (2, 2, [30, 21, 12], [1, 1, 1], 21, OLDER),   # j=0: SAME=1, 2 > 1
        (0, 0, [40, 31, 22], [1, 1, 1], 13, SAME),    # j=k-1: anything is SAME; succ past k-1
        (1, 1, [50, 41, 32], [1, 1, 1], 41, SAME),    # j=0: SAME=1
    ]
    for t, (request, index, cands, mask, succ, pattern) in enumerate(expected):
        cache.push(chunk(t))
        np.testing.assert_array_equal(cache.candidates()[0, :, 0], cands)
        np.testing.assert_array_equal(cache.mask()[0], np.array(mask, dtype=bool))
        sel = cache.select(np.array([request]))
        assert sel.index[0] == index
        assert sel.action[0, 0] == cands[index]
        assert sel.pattern[0] == pattern
        assert sel.has_successor[0] == (succ is not None)
        if succ is not None:
            assert sel.successor[0, 0] == succ
        assert cache.prev_index[0] == index
    assert cache.step_counts[0] == K + 3


def test_no_successor_after_the_last_action_of_a_chunk():
    cache = CandidateCache(1, 3, 3, 1)
    for t in range(3):
        cache.push(np.full((1, 3, 1), t, np.float32))
        sel = cache.select(np.array([2]))
    cache.push(np.zeros((1, 3, 1), np.float32))
    sel = cache.select(np.array([0]))
    assert not sel.has_successor[0] and sel.successor[0, 0] == 0 and sel.pattern[0] == SAME


def test_batched_envs_reset_and_push_independently():
    cache = CandidateCache(2, K, L, 1)
    both = np.concatenate([chunk(0), chunk(100)])
    cache.push(both)
    cache.select(np.array([0, 0]))
    cache.push(np.concatenate([chunk(1), chunk(101)]))
    cache.reset(np.array([1]))
    cache.push(chunk(7), np.array([1]))
    np.testing.assert_array_equal(cache.step_counts, [2, 1])
    np.testing.assert_array_equal(cache.candidates()[:, :, 0], [[10, 1, 0], [70, 0, 0]])
    np.testing.assert_array_equal(cache.mask(np.array([1])), [[True, False, False]])
    sel = cache.select(np.array([1, 2]))
    np.testing.assert_array_equal(sel.index, [1, 0])
    np.testing.assert_array_equal(sel.pattern, [SAME, NO_PATTERN])


def test_bad_arguments():
    with pytest.raises(ValueError, match="horizon"):
        CandidateCache(1, 6, 5, 1)
    with pytest.raises(ValueError, match="positive"):
        CandidateCache(0, 2, 5, 1)
    cache = CandidateCache(1, K, L, 1)
    with pytest.raises(RuntimeError, match="push"):
        cache.select(np.array([0]))
    with pytest.raises(ValueError, match="shape"):
        cache.push(np.zeros((1, L + 1, 1)))
    cache.push(chunk(0))
    with pytest.raises(ValueError, match="indices"):
        cache.select(np.array([K]))
