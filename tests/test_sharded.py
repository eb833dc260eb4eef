"""ShardedVecEnv: a few worker processes, each stepping a block of envs, and exactly the
DummyVecEnv of the same envs."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from tas_sb3 import ShardedVecEnv, TASVecEnvWrapper
from tas_sb3.cli import main
from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy

N = 5  # two workers get 2 and 3 envs


def make_env() -> TimeLimit:
    # Episodes of 4-9 steps cut at 7: terminations and truncations, at different times.
    return TimeLimit(ChunkPositionEnv(min_steps=4, max_steps=9, success_hits=1), 7)


class Exploding(ChunkPositionEnv):
    def explode(self):
        raise ValueError("boom")


def assert_same(a, b) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


@pytest.fixture
def sharded():
    venv = ShardedVecEnv([make_env] * N, n_workers=2)
    yield venv
    venv.close()


def test_equals_dummy_vec_env_across_auto_resets_and_reseeding(sharded):
    dummy = DummyVecEnv([make_env] * N)
    assert sharded.shards == [(0, 2), (2, 5)]
    assert sharded.observation_space == dummy.observation_space
    assert sharded.action_space == dummy.action_space
    rng = np.random.default_rng(0)
    dones = 0
    for seed in (7, 8):  # a second seeded reset replays the same way
        sharded.seed(seed)
        dummy.seed(seed)
        assert_same(sharded.reset(), dummy.reset())
        assert_same(sharded.reset_infos, dummy.reset_infos)
        for _ in range(30):
            actions = rng.uniform(0, 9, (N, 2)).astype(np.float32)
            for got, want in zip(sharded.step(actions), dummy.step(actions), strict=True):
                assert_same(got, want)
            assert_same(sharded.reset_infos, dummy.reset_infos)
            dones += int(sum("terminal_observation" in info for info in dummy.buf_infos))
    assert dones > N  # auto-resets happened in both shards


def test_tas_over_sharded_envs_equals_tas_over_dummy_envs(sharded):
    kwargs = {"k": 4, "coherence_coef": 0.3}
    tas = TASVecEnvWrapper(sharded, StepStampChunkPolicy(horizon=6), **kwargs)
    ref = TASVecEnvWrapper(DummyVecEnv([make_env] * N), StepStampChunkPolicy(horizon=6), **kwargs)
    tas.seed(3)
    ref.seed(3)
    assert_same(tas.reset(), ref.reset())
    rng = np.random.default_rng(1)
    for _ in range(25):
        actions = rng.integers(0, 4, N)
        for got, want in zip(tas.step(actions), ref.step(actions), strict=True):
            assert_same(got, want)


def test_attributes_and_methods_reach_the_right_envs(sharded):
    sharded.set_attr("target_position", 5, indices=[1, 3])
    assert sharded.get_attr("target_position") == [3, 5, 3, 5, 3]
    assert sharded.get_attr("target_position", indices=[4, 1, 0]) == [3, 5, 3]
    assert sharded.env_is_wrapped(TimeLimit, indices=[0, 4]) == [True, True]
    assert sharded.env_is_wrapped(gym.wrappers.ClipAction) == [False] * N
    sharded.reset()
    spaces = sharded.env_method("get_wrapper_attr", "observation_space", indices=[2])
    assert spaces == [sharded.observation_space]
    with pytest.raises(IndexError, match="out of range"):
        sharded.get_attr("target_position", indices=[N])


def test_a_failing_env_names_its_worker_and_the_pipes_stay_in_step():
    venv = ShardedVecEnv([Exploding] * 4, n_workers=2)
    try:
        with pytest.raises(RuntimeError, match=r"(?s)worker 0 \(envs \(0, 2\)\).*boom"):
            venv.env_method("explode")
        assert venv.get_attr("target_position") == [3] * 4  # every answer was read
        assert venv.reset().shape == (4, 2)
    finally:
        venv.close()
    venv.close()  # closing twice is harmless


def test_bad_arguments():
    with pytest.raises(ValueError, match="at least one"):
        ShardedVecEnv([])
    with pytest.raises(ValueError, match="n_workers"):
        ShardedVecEnv([make_env], n_workers=0)
    venv = ShardedVecEnv([make_env] * 2, n_workers=8)  # at most one worker per env
    assert venv.shards == [(0, 1), (1, 2)]
    venv.close()


def test_trainer_on_sharded_envs_learns_exactly_what_it_learns_on_dummy_envs(tmp_path):
    toy = ["--env", "tas_sb3/ChunkPositionToy-v0", "--obs-type", "none",
           "--base", "tas_sb3.envs.toy:StepStampChunkPolicy", "--k", "6", "--n-envs", "4",
           "--log-folder", str(tmp_path), "--eval-freq", "0", "--final-eval-episodes", "0",
           "--seed", "2"]
    ppo = ["n_steps:32", "batch_size:64", "n_epochs:2"]
    assert main(["train", *toy, "--name", "dummy", "--n-timesteps", "256",
                 "--hyperparams", *ppo]) == 0
    assert main(["train", *toy, "--name", "sharded", "--n-timesteps", "256",
                 "--hyperparams", "vec_env:sharded", "n_workers:2", *ppo]) == 0
    config = json.loads((tmp_path / "sharded" / "config.json").read_text())
    assert config["vec_env"] == "sharded" and config["n_workers"] == 2
    a, b = (PPO.load(tmp_path / name / "model.zip").policy.state_dict()
            for name in ("dummy", "sharded"))
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    # Speed settings, not the recipe: a run may switch to worker processes when it resumes.
    assert main(["train", *toy, "--name", "dummy", "--n-timesteps", "384", "--resume",
                 "--hyperparams", "vec_env:sharded", "n_workers:2"]) == 0
    assert json.loads((tmp_path / "dummy" / "config.json").read_text())["vec_env"] == "sharded"
    # ... and back: the stored worker count goes with the sharded env.
    assert main(["train", *toy, "--name", "dummy", "--n-timesteps", "512", "--resume",
                 "--hyperparams", "vec_env:dummy"]) == 0
    config = json.loads((tmp_path / "dummy" / "config.json").read_text())
    assert config["vec_env"] == "dummy" and config["n_workers"] is None
    with pytest.raises(ValueError, match="n_workers applies"):
        main(["train", *toy, "--name", "bad", "--hyperparams", "n_workers:2"])
