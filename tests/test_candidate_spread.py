"""``benchmarks/candidate_spread.py`` measures how far apart TAS's candidates lie."""

import numpy as np
from conftest import load_benchmark

import tas_sb3
from tas_sb3.evaluation import evaluate


def _script():
    return load_benchmark("candidate_spread")


def test_spread_is_the_mean_distance_of_the_valid_candidates_from_their_mean():
    spread = _script().spread
    # Valid (0, 0) and (2, 0): mean (1, 0), each 1 away; the masked candidate far off is ignored.
    cands = np.array([[0.0, 0.0], [2.0, 0.0], [500.0, 500.0]])
    assert spread(cands, np.array([True, True, False])) == 1.0
    # (0, 0), (3, 0), (0, 3): mean (1, 1), distances √2, √5, √5.
    tri = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    assert np.isclose(spread(tri, np.ones(3, bool)), (np.sqrt(2) + 2 * np.sqrt(5)) / 3)


def test_rollouts_cover_each_first_episode_as_the_evaluation_runner_plays_it():
    """The benchmark's rollouts are the selector's evaluation episodes: same seeds, same
    lengths and outcomes as the runner's TAS executor; one spread per step after the first
    (which has a single candidate)."""
    name, seed = "pusht-keypoints-mlp-tas", 300000
    spreads, success = _script().rollout_spreads(name, episodes=2, seed=seed)
    agent = tas_sb3.load_selector(name)
    result = evaluate(agent.executor(), agent.make_env, 2, n_envs=2, base_seed=seed,
                      progress=False)
    assert [len(s) for s in spreads] == [e.length - 1 for e in result.episodes]
    assert list(success) == [e.success for e in result.episodes]
    assert all(np.all(s >= 0) and np.all(np.isfinite(s)) for s in spreads)
