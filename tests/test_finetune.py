"""RL FineTune: the macro-step env, a policy that starts exactly at the base, training end to
end through tas-sb3 train."""

import json

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import tas_sb3  # noqa: F401  (registers FineTunePolicy)
from tas_sb3.chunking import load_chunking_policy
from tas_sb3.cli import main
from tas_sb3.evaluation import evaluate
from tas_sb3.executors import OpenLoopExecutor
from tas_sb3.finetune import ChunkMacroWrapper, FineTuneExecutor
from tas_sb3.tasks import get_task


@pytest.fixture(scope="module")
def base():
    return load_chunking_policy("pusht-keypoints-mlp")


def test_macro_step_executes_the_chunk_prefix(base):
    task = get_task("pusht-keypoints")
    env = ChunkMacroWrapper(task.make_env(), base, n_action_steps=4)
    raw = task.make_env()
    obs, _ = env.reset(seed=5)
    raw_obs, _ = raw.reset(seed=5)
    history = np.repeat(np.asarray(raw_obs, dtype=np.float32)[None, None], 2, axis=1)
    np.testing.assert_allclose(obs, base.obs_normalizer.normalize(history).reshape(-1))
    action = np.linspace(-0.5, 0.5, 8).astype(np.float32)
    obs, reward, terminated, _, info = env.step(action)
    assert not terminated
    assert info["env_steps"] == 4 and reward == 0.0
    expected = base.action_normalizer.unnormalize(action.reshape(4, 2))
    for a in expected:
        raw_obs, *_ = raw.step(a)
    np.testing.assert_allclose(obs[-20:], base.obs_normalizer.normalize(raw_obs), atol=1e-6)


def test_an_untrained_finetune_policy_is_the_base(base):
    task = get_task("pusht-keypoints")
    venv = DummyVecEnv([lambda: ChunkMacroWrapper(task.make_env(), base)] * 2)
    model = PPO("FineTunePolicy", venv, policy_kwargs={"base": "pusht-keypoints-mlp"},
                n_steps=8, batch_size=16, device="cpu")
    a = evaluate(FineTuneExecutor(model, base), task.make_env, 3, base_seed=300000,
                 progress=False).summary()
    b = evaluate(OpenLoopExecutor(base, 8), task.make_env, 3, base_seed=300000,
                 progress=False).summary()
    for key in ("success_rate", "mean_max_coverage", "mean_speed", "mean_length"):
        assert a[key] == b[key], key
    # The actor is the base network, trained: its weights are in PPO's optimizer.
    optimized = {id(p) for group in model.policy.optimizer.param_groups for p in group["params"]}
    assert all(id(p) in optimized for p in model.policy.actor.parameters())


def test_finetune_trains_and_evaluates_through_tas_sb3_train(tmp_path):
    assert main(["train", "--base", "pusht-keypoints-mlp", "--finetune", "--n-envs", "2",
                 "--n-timesteps", "512", "--eval-freq", "0", "--final-eval-episodes", "2",
                 "--log-folder", str(tmp_path), "--name", "ft",
                 "--hyperparams", "n_steps:16", "batch_size:16", "n_epochs:1"]) == 0
    final = json.loads((tmp_path / "ft" / "final_eval.json").read_text())
    assert final["method"] == "finetune" and final["env_steps"] == 512
    assert final["finetune"]["n_episodes"] == 2
    model = PPO.load(tmp_path / "ft" / "model.zip", device="cpu")
    assert model.num_timesteps == 64                       # macro steps of 8 env steps
    before = load_chunking_policy("pusht-keypoints-mlp").state_dict()
    after = model.policy.actor.state_dict()
    assert any(not np.array_equal(before[k].numpy(), after[k].numpy()) for k in before)
