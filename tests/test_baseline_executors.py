"""EMA (ACT's temporal ensemble) and BID, on hand-made chunks and samples whose results are
worked out by hand."""

import math

import numpy as np
import pytest

from tas_sb3.chunking import load_chunking_policy
from tas_sb3.executors import (
    BIDExecutor,
    EMAExecutor,
    bid_scores,
    ensemble_weights,
    make_executor,
)


class StampPolicy:
    """Chunk position ``p`` predicted from newest observation ``[t]`` is ``[t, p]``."""

    obs_horizon, horizon, action_dim, is_stochastic = 2, 4, 2, False

    def predict_chunk(self, obs_history):
        t = np.asarray(obs_history)[:, -1, 0]
        p = np.arange(self.horizon)
        return np.stack(np.broadcast_arrays(t[:, None], p[None]), axis=-1).astype(np.float32)


class ScriptedSampler:
    """A "stochastic" policy that returns pre-written samples: ``samples[call][j]`` is the chunk
    of repeat ``j`` (every env of a call gets the same ones)."""

    obs_horizon, horizon, action_dim, is_stochastic = 1, 4, 1, True

    def __init__(self, samples):
        self.samples = [np.asarray(s, dtype=np.float32) for s in samples]
        self.calls = 0

    def predict_chunk(self, obs_history):
        n = len(self.samples[self.calls])
        batch = len(obs_history) // n
        out = np.tile(self.samples[self.calls], (batch, 1))[..., None]
        self.calls += 1
        return out


def test_ensemble_weights_favour_the_oldest_prediction_as_act():
    mask = np.array([[True, True, True, False], [True, False, False, False]])
    w = ensemble_weights(mask, m=0.5)
    # Env 0: three valid; ages 0, 1, 2 are ACT indices 2, 1, 0 -> exp(-1), exp(-0.5), 1.
    raw = np.array([math.exp(-1.0), math.exp(-0.5), 1.0])
    np.testing.assert_allclose(w[0], [*raw / raw.sum(), 0.0])
    np.testing.assert_allclose(w[1], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(ensemble_weights(mask, m=0.0)[0], [1 / 3, 1 / 3, 1 / 3, 0])


def test_ema_averages_every_prediction_for_the_current_step():
    executor = EMAExecutor(StampPolicy(), m=0.5)
    executor.reset(2)
    a0 = executor.act(np.array([[0.0], [0.0]]), np.array([True, True]))
    np.testing.assert_allclose(a0, [[0, 0], [0, 0]])      # one chunk: its first action
    executor.act(np.array([[1.0], [1.0]]), np.array([False, False]))
    # Env 1 starts a new episode at step 2: its earlier chunks are forgotten.
    a2 = executor.act(np.array([[2.0], [2.0]]), np.array([False, True]))
    # Env 0 at step 2: candidates (age a) [2 - a, a] for a = 0, 1, 2 with ACT weights.
    raw = np.array([math.exp(-1.0), math.exp(-0.5), 1.0])
    w = raw / raw.sum()
    expected = [sum(w[a] * (2 - a) for a in range(3)), sum(w[a] * a for a in range(3))]
    np.testing.assert_allclose(a2[0], expected, rtol=1e-6)
    np.testing.assert_allclose(a2[1], [2, 0])
    # After l = 4 steps the oldest chunk has no action left for the current step.
    for t in (3, 4):
        a = executor.act(np.array([[t], [t]], dtype=np.float32), np.array([False, False]))
    raw4 = np.exp(-0.5 * np.array([3, 2, 1, 0]))            # ages 0..3 of chunks 4, 3, 2, 1
    w4 = raw4 / raw4.sum()
    np.testing.assert_allclose(a[0], [sum(w4[a_] * (4 - a_) for a_ in range(4)),
                                      sum(w4[a_] * a_ for a_ in range(4))], rtol=1e-6)


def test_ema_with_sparser_predictions_averages_only_the_predicted_chunks():
    executor = EMAExecutor(StampPolicy(), m=0.5, replan_every=2)
    executor.reset(1)
    actions = [executor.act(np.array([[t]], dtype=np.float32), np.array([t == 0]))[0]
               for t in range(4)]
    # Step 1: only the chunk of step 0 exists, at position 1. Step 2: chunks of steps 2 and 0
    # (the older one is ACT's index 0: weight 1; the newer exp(-0.5)).
    np.testing.assert_allclose(actions[1], [0, 1])
    w_new, w_old = math.exp(-0.5), 1.0
    np.testing.assert_allclose(actions[2], [(w_new * 2 + w_old * 0) / (w_new + w_old),
                                            (w_new * 0 + w_old * 2) / (w_new + w_old)])
    # Step 3: the same two chunks at positions 1 and 3.
    np.testing.assert_allclose(actions[3], [(w_new * 2 + w_old * 0) / (w_new + w_old),
                                            (w_new * 1 + w_old * 3) / (w_new + w_old)])
    gaps = ensemble_weights(np.array([[True, False, True, False, True]]), m=1.0)
    raw = np.exp(-np.array([2.0, 1.0, 0.0]))                 # ages 0, 2, 4 -> i = 2, 1, 0
    np.testing.assert_allclose(gaps[0, [0, 2, 4]], raw / raw.sum())


def test_ema_window_averages_only_the_latest_chunks():
    executor = EMAExecutor(StampPolicy(), m=0.5, window=2)
    executor.reset(1)
    actions = [executor.act(np.array([[t]], dtype=np.float32), np.array([t == 0]))[0]
               for t in range(4)]
    # From step 1 on, only the chunks of steps t and t - 1: [t, 0] (age 0, ACT index 1, weight
    # exp(-0.5)) and [t - 1, 1] (age 1, index 0, weight 1); the full-window ensemble above
    # would also average the chunks of steps t - 2 and t - 3.
    w_new, w_old = math.exp(-0.5), 1.0
    for t in (1, 2, 3):
        np.testing.assert_allclose(actions[t], [(w_new * t + w_old * (t - 1)) / (w_new + w_old),
                                                w_old / (w_new + w_old)], rtol=1e-6)
    # A window of one is Vanilla-C: the newest chunk's first action.
    one = EMAExecutor(StampPolicy(), window=1)
    one.reset(1)
    for t in range(3):
        a = one.act(np.array([[t]], dtype=np.float32), np.array([t == 0]))[0]
        np.testing.assert_allclose(a, [t, 0])
    assert make_executor("ema", StampPolicy(), ema_window=2).window == 2


@pytest.mark.parametrize("kwargs, message", [
    (dict(window=5), r"window must be an int in \[1, horizon=4\], got 5"),
    (dict(window=0), r"window must be an int in \[1, horizon=4\], got 0"),
    (dict(window=2.0), r"window must be an int in \[1, horizon=4\], got 2.0"),
    (dict(window=2, replan_every=3), r"replan_every must lie in \[1, window=2\]"),
])
def test_ema_rejects_a_window_it_cannot_fill(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EMAExecutor(StampPolicy(), **kwargs)


def test_bid_terms_on_hand_made_samples():
    # One env, N = 3 strong and 3 weak chunks of 3 one-dimensional steps; K = 3 (keep all).
    strong = np.array([0.0, 1.0, 2.0])[None, :, None, None].repeat(3, axis=2)
    weak = np.array([0.8, 9.0, 10.0])[None, :, None, None].repeat(3, axis=2)
    prior = np.array([[[1.0], [2.0]]])                     # h = 2 unexecuted steps
    s = bid_scores(strong, weak, prior, np.array([True]), decay=0.5, n_keep=3)
    # Coherence with w = [2/3, 1/3]: sample 0 -> 2/3*1 + 1/3*2 = 4/3; 1 -> 0 + 1/3;
    # 2 -> 2/3*1 + 0 = 2/3. Kept in that order: 1, 2, 0.
    np.testing.assert_array_equal(s.kept[0], [1, 2, 0])
    np.testing.assert_allclose(s.coherence[0], [1 / 3, 2 / 3, 4 / 3])
    # K // 2 = 1 nearest neighbour. Positive (nearest other strong): 1 for each. Negative
    # (nearest weak; all three kept): sample 1 -> 0.2, 2 -> 1.2, 0 -> 0.8.
    np.testing.assert_allclose(s.positive[0], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(s.negative[0], [0.2, 1.2, 0.8])
    # Scores 1 -> 1.133, 2 -> 0.467, 0 -> 1.533: contrast overturns the most coherent one.
    np.testing.assert_allclose(s.score[0], [1 / 3 + 0.8, 2 / 3 - 0.2, 4 / 3 + 0.2])
    assert s.choice[0] == 2
    # Without a previous decision coherence is zero and the first K samples are kept.
    s0 = bid_scores(strong, weak, prior, np.array([False]), n_keep=2)
    np.testing.assert_array_equal(s0.kept[0], [0, 1])
    np.testing.assert_allclose(s0.coherence[0], [0, 0])


def test_bid_contrast_prefers_samples_unlike_the_weak_policy():
    # No prior: the strong samples near the weak ones lose to those far from them.
    strong = np.array([[0.0], [0.1], [5.0], [5.1]])[None, :, None, :].repeat(2, axis=2)
    weak = np.array([[0.0], [0.05], [0.1], [0.2]])[None, :, None, :].repeat(2, axis=2)
    s = bid_scores(strong, weak, None, np.array([False]), n_keep=4)
    assert s.choice[0] in (2, 3)


def test_bid_executor_scores_against_the_previous_decision_remainder():
    n = 3
    first = [[0, 0, 0, 0], [5, 6, 7, 8], [9, 9, 9, 9]]     # sample 0..2 of the first decision
    second = [[7, 8, 0, 0], [0, 0, 0, 0], [3, 3, 3, 3]]
    weak = ScriptedSampler([[[50] * 4] * n, [[50] * 4] * n])
    executor = BIDExecutor(ScriptedSampler([first, second]), weak, n_action_steps=2,
                           n_samples=n, n_keep=3)
    executor.reset(1)
    obs = np.zeros((1, 1))
    chosen = [executor.act(obs, np.array([t == 0]))[0, 0] for t in range(4)]
    # First decision: no previous one, contrast alone.
    expected_first = bid_scores(np.array(first, dtype=float)[None, :, :, None],
                                np.full((1, n, 4, 1), 50.0), None, np.array([False]),
                                n_keep=3).choice[0]
    assert chosen[:2] == [first[expected_first][0], first[expected_first][1]]
    # Second decision: prior = unexecuted steps 2, 3 of the first chosen chunk.
    prior = np.array(first[expected_first][2:], dtype=float)[None, :, None]
    expected_second = bid_scores(np.array(second, dtype=float)[None, :, :, None],
                                 np.full((1, n, 4, 1), 50.0), prior, np.array([True]),
                                 n_keep=3).choice[0]
    assert chosen[2:] == [second[expected_second][0], second[expected_second][1]]


def test_bid_refuses_a_deterministic_base():
    with pytest.raises(ValueError, match="deterministic"):
        BIDExecutor(StampPolicy(), StampPolicy())
    mlp = load_chunking_policy("pusht-keypoints-mlp")
    with pytest.raises(ValueError, match="MLP"):
        make_executor("bid-c", mlp, weak_policy=mlp)
    with pytest.raises(ValueError, match="weak policy"):
        make_executor("bid-o", StampPolicy())


def test_bid_refuses_a_weak_policy_of_another_shape():
    strong = ScriptedSampler([])
    weak = ScriptedSampler([])
    weak.horizon = 8
    with pytest.raises(ValueError, match="horizon"):
        BIDExecutor(strong, weak)


def test_make_executor_names():
    assert make_executor("ema", StampPolicy()).name == "ema"
    assert make_executor("open-loop", StampPolicy(), n_action_steps=3).n_action_steps == 3
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("magic", StampPolicy())
