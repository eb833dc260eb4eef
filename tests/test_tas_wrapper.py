"""TASWrapper: the first k+3 steps by hand, history, encode(), checkers and bad arguments."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from tas_sb3 import MinMaxNormalizer, TASWrapper
from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy

K, L, LAMBDA = 4, 6, 0.5
# Normalized units: dim 0 (step stamp) t / 10 - 1, dim 1 (position) 0.4 p - 1.
NORMALIZER = MinMaxNormalizer(np.array([0.0, 0.0]), np.array([20.0, 5.0]))


def norm(a: list[float]) -> np.ndarray:
    return np.array([a[0] / 10 - 1, 0.4 * a[1] - 1], dtype=np.float32)


def make(**kwargs) -> TASWrapper:
    base = StepStampChunkPolicy(horizon=L, action_normalizer=NORMALIZER)
    return TASWrapper(ChunkPositionEnv(success_hits=2, max_steps=20, min_steps=20), base, k=K,
                      **kwargs)


# Candidate i at step t is [t - i, i]. A row: requested index, executed index, executed action
# [stamp, position], successor of the previous selection (None on the first step), pattern.
# A norm diff of [±1, ∓1] costs 0.01 + 0.16 = 0.17 before λ; [4, -4] costs 2.72.
STEPS = [
    (0, 0, [0, 0], None, "NONE"),
    (3, 1, [0, 1], [0, 1], "SAME"),   # 3 is masked at t=1 -> oldest valid, 1
    (1, 1, [1, 1], [0, 2], "NEWER"),  # j=1: SAME=2
    (3, 3, [0, 3], [1, 2], "OLDER"),  # j=1: SAME=2
    (3, 3, [1, 3], [0, 4], "SAME"),   # j=k-1: anything is SAME; the successor is past k-1
    (0, 0, [5, 0], [1, 4], "SAME"),
    (2, 2, [4, 2], [5, 1], "OLDER"),  # j=0: SAME=1
]


def test_first_k_plus_3_steps_by_hand():
    env = make(coherence_coef=LAMBDA)
    assert env.action_space == gym.spaces.Discrete(K)
    obs, _ = env.reset(seed=3)
    u = obs["obs"][1]
    for t, (request, index, action, succ, pattern) in enumerate(STEPS):
        mask = np.arange(K) <= t
        np.testing.assert_array_equal(obs["mask"], mask)
        np.testing.assert_array_equal(env.action_masks(), mask)
        cands = np.array([norm([t - i, i]) if mask[i] else [0, 0] for i in range(K)])
        np.testing.assert_allclose(obs["candidates"], cands, atol=1e-6)
        np.testing.assert_array_equal(obs["obs"], [t, u])
        prev = np.zeros(K)
        if t:
            prev[STEPS[t - 1][1]] = 1
        np.testing.assert_array_equal(obs["prev_index"], prev)

        obs, reward, terminated, truncated, info = env.step(request)
        penalty = 0.0 if succ is None else LAMBDA * np.sum((norm(action) - norm(succ)) ** 2)
        task = float(action[1] == 3)  # ChunkPositionEnv rewards position 3
        assert info["tas_index"] == index
        assert info["tas_pattern"] == pattern
        assert info["tas_coherence_penalty"] == pytest.approx(penalty, abs=1e-6)
        assert reward == pytest.approx(task - penalty, abs=1e-6)
        assert info["is_success"] == (t >= 4)  # the second rewarded step is t=4
        assert not (terminated or truncated)


def test_sparse_reward_pays_once_when_success_begins():
    env = make(sparse_reward=True)
    env.reset(seed=0)
    rewards = [env.step(row[0])[1] for row in STEPS]
    assert rewards == [0, 0, 0, 0, 1, 0, 0]


def test_sparse_reward_needs_is_success():
    class NoSuccess(gym.Wrapper):
        def step(self, action):
            obs, r, te, tr, _ = self.env.step(action)
            return obs, r, te, tr, {}

    env = TASWrapper(NoSuccess(ChunkPositionEnv()), StepStampChunkPolicy(), k=2,
                     sparse_reward=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="is_success"):
        env.step(0)


class RecordingPolicy(StepStampChunkPolicy):
    """Remembers the last history it was given, and encodes it into 1 feature."""

    def predict_chunk(self, obs_history):
        self.history = np.array(obs_history)
        return super().predict_chunk(obs_history)

    def encode(self, obs_history):
        return 2 * np.asarray(obs_history)[:, -1, :1]


def test_history_is_padded_with_the_first_obs_and_encode_replaces_obs():
    base = RecordingPolicy(obs_horizon=3)
    env = TASWrapper(ChunkPositionEnv(), base, k=2, prev_index=False)
    assert env.observation_space["obs"].shape == (1,)
    assert "prev_index" not in env.observation_space.spaces
    obs, _ = env.reset(seed=0)
    u = base.history[0, 0, 1]
    np.testing.assert_array_equal(base.history[0], [[0, u]] * 3)
    obs, *_ = env.step(0)
    obs, *_ = env.step(0)
    np.testing.assert_array_equal(base.history[0], [[0, u], [1, u], [2, u]])
    np.testing.assert_array_equal(obs["obs"], [4.0])


def test_obs_history_stacks_the_bases_observations_newest_first():
    base = StepStampChunkPolicy(obs_horizon=3)
    env = TASWrapper(ChunkPositionEnv(max_steps=20), base, k=2, obs_history=True)
    space = env.observation_space["obs"]
    assert space.shape == (6,)
    np.testing.assert_array_equal(space.high, [20, 1] * 3)
    obs, _ = env.reset(seed=0)
    u = obs["obs"][1]
    seen = [obs["obs"]]
    for _ in range(3):
        seen.append(env.step(0)[0]["obs"])
    # Padded with the first observation; then [t, t-1, t-2], the current one first.
    np.testing.assert_array_equal(seen, [[0, u, 0, u, 0, u], [1, u, 0, u, 0, u],
                                         [2, u, 1, u, 0, u], [3, u, 2, u, 1, u]])
    assert all(space.contains(o) for o in seen)
    with pytest.raises(ValueError, match="encode"):
        TASWrapper(ChunkPositionEnv(), RecordingPolicy(), k=2, obs_history=True)


def test_env_units_without_normalizer():
    env = TASWrapper(ChunkPositionEnv(), StepStampChunkPolicy(horizon=5), k=3,
                     coherence_coef=1.0)
    env.reset(seed=0)
    env.step(0)
    obs, _, _, _, info = env.step(0)  # [1, 0] after [0, 0], whose successor is [0, 1]
    np.testing.assert_array_equal(obs["candidates"], [[2, 0], [1, 1], [0, 2]])
    assert info["tas_coherence_penalty"] == 2.0


# Expected: k x A candidates are not a 1-D vector (the selector policies read them as such),
# candidates are unbounded (a base may predict outside its normalizer's range), and the checked
# env is a wrapper.
@pytest.mark.filterwarnings("ignore:.*unconventional shape", "ignore:.*infinity",
                            "ignore:.*different from the unwrapped")
def test_checkers():
    sb3_check_env(TASWrapper(gym.make("tas_sb3/ChunkPositionToy-v0"), StepStampChunkPolicy(),
                             k=K), warn=True)
    sb3_check_env(make(coherence_coef=0.1), warn=True)
    gym_check_env(make(coherence_coef=0.1), skip_render_check=True)


class DiscreteActions(gym.Env):
    observation_space = gym.spaces.Box(0, 1, (2,))
    action_space = gym.spaces.Discrete(3)


class DictObs(ChunkPositionEnv):
    def __init__(self):
        super().__init__()
        self.observation_space = gym.spaces.Dict({"x": gym.spaces.Box(0, 1, (2,))})


def test_bad_arguments():
    base = StepStampChunkPolicy(horizon=4)
    with pytest.raises(ValueError, match="horizon=4"):
        TASWrapper(ChunkPositionEnv(), base, k=5)
    with pytest.raises(ValueError, match="k must be"):
        TASWrapper(ChunkPositionEnv(), base, k=0)
    wide = ChunkPositionEnv()
    wide.action_space = gym.spaces.Box(0, 1, (3,))
    with pytest.raises(ValueError, match="2-D actions but the env's action space is 3-D"):
        TASWrapper(wide, base, k=2)
    with pytest.raises(TypeError, match="Box"):
        TASWrapper(DiscreteActions(), base, k=2)
    with pytest.raises(TypeError, match="FlattenObservation"):
        TASWrapper(DictObs(), base, k=2)
    with pytest.raises(TypeError, match="lacks"):
        TASWrapper(ChunkPositionEnv(), object(), k=2)
    with pytest.raises(ValueError, match="coherence_coef"):
        TASWrapper(ChunkPositionEnv(), base, k=2, coherence_coef=-1.0)
    env = TASWrapper(ChunkPositionEnv(), base, k=2)
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="indices"):
        env.step(2)
