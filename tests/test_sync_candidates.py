"""The synchronous-candidates ablation: k chunks from one observation every k steps, worked
out by hand, and the vec wrapper equal to single-env wrappers in that mode."""

import numpy as np
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.vec_env import DummyVecEnv

from tas_sb3 import MinMaxNormalizer, TASVecEnvWrapper, TASWrapper
from tas_sb3.envs.toy import ChunkPositionEnv

K, L = 4, 6


class SampleStampPolicy:
    """"Stochastic" base: row ``r`` of a batch predicted at step ``t`` holds
    ``[t, 10·(r mod K) + p]`` at position ``p`` — the engine samples K rows per env, so the
    second coordinate names the sample and the position."""

    obs_horizon, horizon, action_dim, is_stochastic = 2, L, 2, True

    def __init__(self) -> None:
        self.action_normalizer = MinMaxNormalizer(np.zeros(2), np.array([20.0, 40.0]))
        self.batches: list[int] = []

    def predict_chunk(self, obs_history):
        obs_history = np.asarray(obs_history)
        self.batches.append(len(obs_history))
        rows = np.arange(len(obs_history))
        chunk = np.empty((len(obs_history), L, 2), dtype=np.float32)
        chunk[:, :, 0] = obs_history[:, -1, :1]
        chunk[:, :, 1] = 10 * (rows % K)[:, None] + np.arange(L)
        return chunk


def test_synchronous_candidates_by_hand():
    base = SampleStampPolicy()
    env = TASWrapper(ChunkPositionEnv(min_steps=20, max_steps=20), base, k=K,
                     synchronous=True)
    obs, _ = env.reset(seed=0)
    norm = base.action_normalizer.unnormalize
    np.testing.assert_array_equal(obs["mask"], np.ones(K))        # all K exist at once
    # Offset 0 of the block made at t = 0: candidate i is sample i at position 0.
    np.testing.assert_allclose(norm(obs["candidates"]), [[0, 10 * i] for i in range(K)],
                               atol=1e-5)
    picks = [2, 3, 0, 2, 1, 2]
    executed, patterns = [], []
    for t, pick in enumerate(picks):
        obs, _, _, _, info = env.step(pick)
        executed.append(info["tas_index"])
        patterns.append(info["tas_pattern"])
        if t + 1 < len(picks):
            j = (t + 1) % K
            block = 4 * ((t + 1) // K)
            # Candidate i at offset j is sample (i - j) mod K of the block, at position j.
            expected = [[block, 10 * ((i - j) % K) + j] for i in range(K)]
            np.testing.assert_allclose(norm(obs["candidates"]), expected, atol=1e-4)
    assert executed == picks
    # 2 -> 3 continues sample (2 - 0) = (3 - 1) = 2: SAME; 3 -> 0 at offset 2 is sample 2
    # again (0 - 2 mod 4): SAME; 0 -> 2 at offset 3 is sample 3: another chunk, OLDER by
    # index; at t = 4 a new block: NEWER; 1 -> 2 within it: SAME.
    assert patterns == ["NONE", "SAME", "SAME", "OLDER", "NEWER", "SAME"]
    # The base was asked only at block starts, K samples each (t = 0 and t = 4).
    assert base.batches == [K, K]


def make_env() -> TimeLimit:
    return TimeLimit(ChunkPositionEnv(min_steps=4, max_steps=9, success_hits=1), 7)


def test_synchronous_vec_equals_single_env_wrappers_across_auto_resets():
    kwargs = {"k": K, "coherence_coef": 0.3, "synchronous": True}
    n = 3
    base = SampleStampPolicy()
    vec = TASVecEnvWrapper(DummyVecEnv([make_env] * n), base, **kwargs)
    single = DummyVecEnv([lambda: TASWrapper(make_env(), SampleStampPolicy(), **kwargs)] * n)
    vec.seed(3)
    single.seed(3)
    obs_v, obs_s = vec.reset(), single.reset()
    rng = np.random.default_rng(1)
    for _ in range(40):
        for key in obs_v:
            np.testing.assert_allclose(obs_v[key], obs_s[key], atol=1e-6)
        actions = rng.integers(0, K, n)
        obs_v, rew_v, done_v, infos_v = vec.step(actions)
        obs_s, rew_s, done_s, infos_s = single.step(actions)
        np.testing.assert_allclose(rew_v, rew_s, rtol=1e-6)
        np.testing.assert_array_equal(done_v, done_s)
        for info_v, info_s in zip(infos_v, infos_s, strict=True):
            assert info_v["tas_index"] == info_s["tas_index"]
            assert info_v["tas_pattern"] == info_s["tas_pattern"]
            if "terminal_observation" in info_v:
                for key in info_v["terminal_observation"]:
                    np.testing.assert_allclose(info_v["terminal_observation"][key],
                                               info_s["terminal_observation"][key], atol=1e-6)
