"""TASVecEnvWrapper: the same as a DummyVecEnv of TASWrappers, with one base call per step."""

import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

from tas_sb3 import MinMaxNormalizer, TASVecEnvWrapper, TASWrapper
from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy

N, K, L = 3, 4, 6
KWARGS = {"k": K, "coherence_coef": 0.3}


class CountingPolicy(StepStampChunkPolicy):
    """Counts predict_chunk calls and their batch sizes."""

    def __init__(self) -> None:
        super().__init__(horizon=L, obs_horizon=2,
                         action_normalizer=MinMaxNormalizer(np.zeros(2), np.array([9.0, 5.0])))
        self.batches: list[int] = []

    def predict_chunk(self, obs_history):
        self.batches.append(len(obs_history))
        return super().predict_chunk(obs_history)


def make_env() -> TimeLimit:
    # Episodes of 4-9 steps cut at 7: both terminations and truncations, at different times.
    return TimeLimit(ChunkPositionEnv(min_steps=4, max_steps=9, success_hits=1), 7)


def assert_same(a, b) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    else:
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kwargs", [KWARGS, {**KWARGS, "obs_history": True}],
                         ids=["obs", "obs-history"])
def test_vec_equals_single_env_wrappers_across_auto_resets(kwargs):
    base = CountingPolicy()
    vec = TASVecEnvWrapper(DummyVecEnv([make_env] * N), base, **kwargs)
    single = DummyVecEnv([lambda: TASWrapper(make_env(), CountingPolicy(), **kwargs)] * N)
    assert vec.observation_space == single.observation_space
    assert vec.action_space == single.action_space
    vec.seed(7)
    single.seed(7)
    assert_same(vec.reset(), single.reset())
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(40):
        actions = rng.integers(0, K, N)  # masked ones included: both clamp them
        n_calls = len(base.batches)
        obs_v, rew_v, done_v, infos_v = vec.step(actions)
        obs_s, rew_s, done_s, infos_s = single.step(actions)
        assert len(base.batches) == n_calls + 1 and base.batches[-1] == N + done_v.sum()
        assert_same(obs_v, obs_s)
        np.testing.assert_allclose(rew_v, rew_s, rtol=1e-6)
        np.testing.assert_array_equal(done_v, done_s)
        for info_v, info_s in zip(infos_v, infos_s, strict=True):
            assert_same(info_v, info_s)
            if "terminal_observation" in info_v:
                assert vec.observation_space.contains(info_v["terminal_observation"])
                ends["truncated" if info_v["TimeLimit.truncated"] else "terminated"] += 1
        np.testing.assert_array_equal(vec.action_masks(), obs_v["mask"] > 0)
    assert ends["terminated"] > 0 and ends["truncated"] > 0


def test_terminal_observation_has_its_own_candidates():
    env = lambda: ChunkPositionEnv(min_steps=3, max_steps=3)  # noqa: E731
    vec = VecCheckNan(TASVecEnvWrapper(DummyVecEnv([env]), StepStampChunkPolicy(horizon=L), k=K),
                      raise_exception=True)
    vec.reset()
    for _ in range(3):
        obs, _, dones, infos = vec.step(np.array([0]))
    assert dones[0]
    terminal = infos[0]["terminal_observation"]
    # The episode's last observation is t=3: candidates [3 - i, i], and the selection at t=2
    # (index 0) as previous index; the new episode starts over.
    np.testing.assert_array_equal(terminal["candidates"], [[3, 0], [2, 1], [1, 2], [0, 3]])
    np.testing.assert_array_equal(terminal["prev_index"], [1, 0, 0, 0])
    np.testing.assert_array_equal(obs["mask"][0], [1, 0, 0, 0])
    np.testing.assert_array_equal(obs["prev_index"][0], [0, 0, 0, 0])


def test_terminal_observation_keeps_the_episodes_own_history():
    env = lambda: ChunkPositionEnv(min_steps=3, max_steps=3)  # noqa: E731
    vec = TASVecEnvWrapper(DummyVecEnv([env]), StepStampChunkPolicy(horizon=L), k=K,
                           obs_history=True)
    first = vec.reset()["obs"][0]
    for _ in range(3):
        obs, _, dones, infos = vec.step(np.array([0]))
    assert dones[0]
    u = first[1]
    np.testing.assert_array_equal(infos[0]["terminal_observation"]["obs"], [3, u, 2, u])
    u_new = obs["obs"][0, 1]
    np.testing.assert_array_equal(obs["obs"][0], [0, u_new, 0, u_new])


def test_masks_for_maskable_ppo():
    vec = TASVecEnvWrapper(DummyVecEnv([ChunkPositionEnv] * 2), StepStampChunkPolicy(), k=3)
    vec.reset()
    assert vec.has_attr("action_masks")
    masks = vec.env_method("action_masks", indices=[1])
    assert len(masks) == 1 and masks[0].tolist() == [True, False, False]


def test_bad_arguments():
    with pytest.raises(ValueError, match="horizon"):
        TASVecEnvWrapper(DummyVecEnv([ChunkPositionEnv]), StepStampChunkPolicy(horizon=3), k=4)
    venv = TASVecEnvWrapper(DummyVecEnv([ChunkPositionEnv] * 2), StepStampChunkPolicy(horizon=4),
                            k=2)
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        venv.step(np.zeros(2, dtype=np.int64))
